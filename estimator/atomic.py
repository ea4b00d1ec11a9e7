"""Writing files whole or not at all: an interrupted run leaves no half-written output.

A regular file is written to a temporary ``.NAME.*.part`` beside it and renamed over it on
success. A path that exists and is not a regular file (``/dev/null``, a terminal, a FIFO)
is written through, opened in place: renaming over it would replace a device node by a
regular file. A symbolic link is followed: its target is written and the link kept.
New files get the mode ``0666`` less the umask, as ``open`` would make them; a file that
is replaced keeps its mode.
"""

from __future__ import annotations

import contextlib
import os
import signal
import stat
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import IO


def current_umask() -> int:
    """The process's umask, read without changing it where Linux shows it (another
    thread creating a file meanwhile would otherwise get the mask 0)."""
    with contextlib.suppress(OSError, ValueError):
        with open("/proc/self/status", encoding="ascii") as status:
            for line in status:
                if line.startswith("Umask:"):
                    return int(line.split()[1], 8)
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


@contextlib.contextmanager
def interruptions_deferred() -> Iterator[None]:
    """SIGINT and SIGTERM held back: an interruption between making a temporary file and
    noting its name (or while removing it) would leave it behind. Python runs the handler
    as soon as they are let through again."""
    held = {signal.SIGINT, signal.SIGTERM}
    old = signal.pthread_sigmask(signal.SIG_BLOCK, held)
    try:
        yield
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, old)


@contextlib.contextmanager
def _named(target: Path) -> Iterator[None]:
    """An OSError of the last writes (a full disk shows at the flush) names the file."""
    try:
        yield
    except OSError as err:
        if err.filename is not None:
            raise
        raise OSError(err.errno, err.strerror, str(target)) from err


@contextlib.contextmanager
def atomic_write(path: str | Path, mode: str = "w", encoding: str | None = "utf-8") -> Iterator[IO]:
    """Write to a temporary file beside ``path``; rename it over ``path`` only on success.

    On any exception (an interruption included) the temporary file is removed and
    ``path`` is left as it was. A ``path`` that exists and is not a regular file is
    opened and written in place instead (see the module's docstring).
    """
    target = Path(os.path.realpath(path))
    encoding = None if "b" in mode else encoding
    try:
        existing: os.stat_result | None = os.stat(target)
    except FileNotFoundError:
        existing = None
    if existing is not None and not stat.S_ISREG(existing.st_mode):
        stream = open(target, mode, encoding=encoding)  # closed below, on every path
        try:
            yield stream
        except BaseException:
            with contextlib.suppress(OSError):
                stream.close()
            raise
        with _named(target):
            stream.close()
        return
    target.parent.mkdir(parents=True, exist_ok=True)
    tmp_name = None
    try:
        with interruptions_deferred():
            fd, tmp_name = tempfile.mkstemp(
                prefix=f".{target.name}.", suffix=".part", dir=target.parent
            )
        file_mode = 0o666 & ~current_umask() if existing is None else existing.st_mode
        with os.fdopen(fd, mode, encoding=encoding) as handle:
            os.fchmod(handle.fileno(), stat.S_IMODE(file_mode))  # mkstemp makes 0600
            yield handle
            with _named(target):
                handle.flush()
                os.fsync(handle.fileno())
        os.replace(tmp_name, target)
    except BaseException:
        if tmp_name is not None:
            with interruptions_deferred(), contextlib.suppress(FileNotFoundError):
                os.unlink(tmp_name)
        raise

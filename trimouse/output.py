"""Outputs of the application: checked before any work, written whole or not at all
(:func:`estimator.atomic.atomic_write`).

Every command that writes files calls :func:`check_outputs` first with its inputs and its
outputs, each under the name the user gave it (``--out``, ``LOG``). Refused, with
:class:`InputError` (one line, exit 2):

- an output that is one of the inputs, or another output of the same run (the same file
  by path, symbolic link or hard link): writing it would destroy the other;
- an output that is a directory, a socket or a block device;
- an output whose folder cannot be made (a parent is a file) or written.

An output that exists and is a character device or a FIFO (``/dev/null``, a terminal,
a pipe) is accepted and written through by :func:`estimator.atomic.atomic_write`; two
outputs may share such a stream, since neither replaces the other.
"""

from __future__ import annotations

import os
import stat
from collections.abc import Sequence
from pathlib import Path

from trimouse.estimator.errors import InputError, quoted

Named = tuple[str, "str | Path | None"]  # (the flag or argument as typed, its path)


def _stat(path: Path) -> os.stat_result | None:
    try:
        return os.stat(path)
    except (FileNotFoundError, NotADirectoryError):
        return None
    except OSError as err:
        raise InputError(path, f"cannot be examined ({err.strerror})") from None


def _identity(path: Path, info: os.stat_result | None) -> tuple:
    """One key per file: its inode when it exists, else where its path leads."""
    if info is not None:
        return ("inode", info.st_dev, info.st_ino)
    return ("path", os.path.realpath(path))


def _is_stream(info: os.stat_result | None) -> bool:
    return info is not None and (stat.S_ISCHR(info.st_mode) or stat.S_ISFIFO(info.st_mode))


def _check_kind(flag: str, path: Path, info: os.stat_result | None) -> None:
    if info is None or stat.S_ISREG(info.st_mode) or _is_stream(info):
        return
    if stat.S_ISDIR(info.st_mode):
        kind = "a directory"
    elif stat.S_ISSOCK(info.st_mode):
        kind = "a socket"
    elif stat.S_ISBLK(info.st_mode):
        kind = "a block device"
    else:
        kind = "not a regular file"
    raise InputError(path, f"is {kind}; give a file to write", field=flag)


def _check_folder(flag: str, folder: Path) -> None:
    """``folder`` exists as a writable directory or can be made (its first existing
    ancestor is one)."""
    folder = Path(os.path.realpath(folder))
    for ancestor in (folder, *folder.parents):
        info = _stat(ancestor)
        if info is None:
            continue
        if not stat.S_ISDIR(info.st_mode):
            raise InputError(ancestor, "is not a directory, so no file can be made below it",
                             field=flag)
        if not os.access(ancestor, os.W_OK | os.X_OK):
            raise InputError(ancestor, "is not writable", field=flag)
        return


def check_output_directory(flag: str, path: str | Path) -> None:
    """A directory the command writes its files into: one that is, or can be made."""
    path = Path(path)
    info = _stat(path)
    if info is not None and not stat.S_ISDIR(info.st_mode):
        raise InputError(path, "exists and is not a directory", field=flag)
    _check_folder(flag, path)


def check_outputs(outputs: Sequence[Named], inputs: Sequence[Named] = ()) -> None:
    """Refuse, before any work, outputs that would harm a file (see the module's
    docstring). Entries whose path is None (an option not given) are left out."""
    seen: dict[tuple, str] = {}
    for flag, given in inputs:
        if given is not None:
            path = Path(given)
            seen.setdefault(_identity(path, _stat(path)), f"the input {flag} {quoted(str(path))}")
    for flag, given in outputs:
        if given is None:
            continue
        path = Path(given)
        info = _stat(path)
        _check_kind(flag, path, info)
        if _is_stream(info):
            continue
        key = _identity(path, info)
        if key in seen:
            raise InputError(path, f"is also {seen[key]}; refused, writing it would destroy "
                             "that", field=flag)
        seen[key] = f"the output {flag}"
        if info is not None and not os.access(path, os.W_OK):
            raise InputError(path, "is not writable", field=flag)
        _check_folder(flag, path.parent)

"""Progress bars of the commands (tqdm) on stderr, shown on a terminal only: a command
whose stderr is a file or a pipe prints what it printed before and nothing more."""

from __future__ import annotations

import sys
from pathlib import Path

from tqdm import tqdm

from trimouse.devices.recording import is_recording

_TAIL_BYTES = 4096


def bar(desc: str, *, total: float | None = None, unit: str = "it") -> tqdm:
    """A bar on stderr, disabled when stderr is not a terminal (tqdm's ``disable=None``)."""
    return tqdm(total=total, desc=desc, unit=unit, disable=None, file=sys.stderr, leave=False,
                dynamic_ncols=True)  # fmt: skip


def log_span_s(path: str | Path) -> tuple[float, float] | None:
    """The first and last report time of a reports CSV, from its first and last rows (a
    recording, or a file whose ends do not parse: None, the bar then counts without a
    total). A hint for the bar only: the readers check the file."""
    path = Path(path)
    if is_recording(path):
        return None
    try:
        with open(path, "rb") as handle:
            head = handle.read(_TAIL_BYTES).decode("utf-8", "replace").splitlines()
            handle.seek(0, 2)
            size = handle.tell()
            handle.seek(max(0, size - _TAIL_BYTES))
            tail = handle.read().decode("utf-8", "replace").splitlines()
    except OSError:
        return None
    rows = [line for line in head if line and not line.startswith("#")][1:]  # past the header
    last = [line for line in tail[1:] if line and not line.startswith("#")]  # whole lines
    try:
        return float(rows[0].split(",", 1)[0]), float(last[-1].split(",", 1)[0])
    except (IndexError, ValueError):
        return None


class LogTimeBar:
    """A bar over a replay in the log's seconds: ``advance(t_s)`` with each chunk's last
    frame time."""

    def __init__(self, desc: str, log: str | Path) -> None:
        span = log_span_s(log)
        self._t0 = span[0] if span else None
        total = round(span[1] - span[0], 3) if span else None
        self.bar = bar(desc, total=total, unit="s")
        self._done = 0.0

    def advance(self, t_s: float) -> None:
        if self._t0 is None:
            self._t0 = t_s
        done = round(max(0.0, t_s - self._t0), 3)
        if self.bar.total is not None:
            done = min(done, self.bar.total)
        self.bar.update(done - self._done)
        self._done = done

    def close(self) -> None:
        self.bar.close()

    def __enter__(self) -> LogTimeBar:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

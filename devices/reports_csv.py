"""Reports CSV (docs/formats.md section 1): one row per report of one mouse.

::

    # comment lines start with '#'
    t,sensor,dx,dy[,extra columns ignored]

Read as a stream (constant memory). Every bad row is refused with ``file:line: field:
reason``: a missing column, a row with more or fewer fields than the header, a count that
is not an integer in ASCII decimal digits (``1_0`` and other scripts' digits are refused,
though Python's ``int`` takes them), a sensor outside 1-3, a time that is not an ASCII
decimal number, that is NaN or infinite, beyond +-1e10 s (a Unix time until the year
2286; far beyond it a float cannot tell 0.1 ms apart), that goes backwards or leaps ahead
by more than a day (a wrong clock: the replay would frame every 8 ms of the leap), a count
beyond +-32767. A header with no rows is valid; an empty file (no header) is not.

Extension (compatible: other readers see comments): a sensor's availability changes are
kept as structured comments, read back as :class:`estimator.records.SensorStatus`::

    # status t=12.5 sensor=2 connected=0 dropped=0 reason=ENODEV
"""

from __future__ import annotations

import math
import re
from collections.abc import Iterable, Iterator
from pathlib import Path

from trimouse.devices.source import SourceBase
from trimouse.estimator.atomic import atomic_write
from trimouse.estimator.errors import InputError, open_input, quoted
from trimouse.estimator.records import Report, SensorStatus, SourceItem

REQUIRED_COLUMNS = ("t", "sensor", "dx", "dy")
MAX_COUNT = 32767
MAX_TIME_S = 1e10  # |t|: a Unix time until 2286; a float there still resolves 2 us
_INTEGER = re.compile(r"[+-]?[0-9]+", re.ASCII)
# Python's float syntax without its underscores, its words and other scripts' digits
_DECIMAL = re.compile(r"[+-]?([0-9]+\.?[0-9]*|\.[0-9]+)([eE][+-]?[0-9]+)?", re.ASCII)
_NOT_FINITE = re.compile(r"[+-]?(nan|inf|infinity)", re.ASCII | re.IGNORECASE)
def _parse_int(text: str, path: Path, line: int, field: str) -> int:
    stripped = text.strip()
    if not _INTEGER.fullmatch(stripped):
        raise InputError(
            path, f"not an integer count: {quoted(stripped)}", line=line, field=field
        )
    value = int(stripped)
    if abs(value) > MAX_COUNT:
        raise InputError(path, f"count {value} beyond +-{MAX_COUNT}", line=line, field=field)
    return value


def parse_time(text: str, path: Path, line: int) -> float:
    """A report's or status's time: an ASCII decimal number within +-:data:`MAX_TIME_S`."""
    stripped = text.strip()
    if _NOT_FINITE.fullmatch(stripped):
        raise InputError(path, f"time must be finite, got {stripped}", line=line, field="t")
    if not _DECIMAL.fullmatch(stripped):
        raise InputError(path, f"not a number: {quoted(stripped)}", line=line, field="t")
    t = float(stripped)
    if not abs(t) <= MAX_TIME_S:
        raise InputError(
            path,
            f"time {stripped} beyond +-{MAX_TIME_S:g} s (not a clock's reading)",
            line=line,
            field="t",
        )
    return t


STATUS_PREFIX = "# status "


def status_comment(status: SensorStatus) -> str:
    reason = status.reason.replace(" ", "_") or "-"
    return (
        f"{STATUS_PREFIX}t={status.t_s!r} sensor={status.sensor} "
        f"connected={int(status.connected)} dropped={status.dropped} reason={reason}\n"
    )


MAX_LEAP_S = 86400.0  # a day without a single report or status: a wrong clock


def _refuse_leap(t: float, last_t: float, path: Path, line_number: int) -> None:
    if t - last_t > MAX_LEAP_S and last_t != -math.inf:
        raise InputError(
            path,
            f"time leaps {t - last_t:.6g} s ahead ({t!r} after {last_t!r}): more than a day",
            line=line_number,
            field="t",
        )


def _parse_status(line: str, path: Path, line_number: int) -> SensorStatus:
    fields = dict(part.split("=", 1) for part in line[len(STATUS_PREFIX) :].split() if "=" in part)
    t_text = fields.get("t", "")
    dropped_text = fields.get("dropped", "0")
    if (
        not _DECIMAL.fullmatch(t_text)
        or not abs(float(t_text)) <= MAX_TIME_S
        or fields.get("sensor") not in ("1", "2", "3")
        or "connected" not in fields
        or not _INTEGER.fullmatch(dropped_text)
    ):
        raise InputError(
            path, f"bad status comment {quoted(line)}", line=line_number, field="status"
        )
    t, sensor, dropped = float(t_text), int(fields["sensor"]), int(dropped_text)
    connected = fields["connected"] == "1"
    reason = fields.get("reason", "-")
    return SensorStatus(t, sensor, connected, dropped, "" if reason == "-" else reason)


class RowParser:
    """The rows of a reports CSV, validated one by one, resumable: :meth:`parse` takes the
    file's lines from any line on (its state, the header's columns and the last time, is
    kept), so a reader of whole chunks (devices.reports_csv_columns) hands a chunk it
    cannot take in one go to the same rules, and refuses it with the same message."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self.columns: dict[str, int] | None = None
        self.width = 0  # the fields a row needs to hold every required column
        self.fields = 0  # the header's fields: every row has as many
        self.last_t = -math.inf

    def finish(self) -> None:
        """At the file's end: a file without a header is refused."""
        if self.columns is None:
            raise InputError(
                self.path, "empty file: no header 't,sensor,dx,dy'", line=1, field="header"
            )

    def parse(self, lines: Iterable[str], first_line: int) -> Iterator[SourceItem]:
        """The items of ``lines``, the first of which is the file's line ``first_line``."""
        path = self.path
        line_number = first_line - 1
        try:
            for line_number, raw in enumerate(lines, start=first_line):
                line = raw.strip()
                if not line:
                    continue
                if line.startswith("#"):
                    if line.startswith(STATUS_PREFIX) and self.columns is not None:
                        yield self._status(line, line_number)
                    continue
                if self.columns is None:
                    self._header(line, line_number)
                    continue
                yield self._report(line.split(","), line_number)
        except UnicodeDecodeError:
            raise InputError(path, "not a text file", line=line_number + 1) from None

    def _status(self, line: str, line_number: int) -> SensorStatus:
        status = _parse_status(line, self.path, line_number)
        if status.t_s < self.last_t:
            raise InputError(self.path, "time goes backwards", line=line_number, field="t")
        _refuse_leap(status.t_s, self.last_t, self.path, line_number)
        self.last_t = status.t_s
        return status

    def _header(self, line: str, line_number: int) -> None:
        names = [c.strip() for c in line.split(",")]
        missing = [c for c in REQUIRED_COLUMNS if c not in names]
        if missing:
            raise InputError(
                self.path,
                f"header lacks column(s) {', '.join(missing)} (found: {quoted(line)})",
                line=line_number,
                field="header",
            )
        self.columns = {name: names.index(name) for name in REQUIRED_COLUMNS}
        self.width = max(self.columns.values()) + 1
        self.fields = len(names)

    def _report(self, cells: list[str], line_number: int) -> Report:
        path, columns = self.path, self.columns
        assert columns is not None
        if len(cells) < self.width:
            present = len(cells)
            lacking = [n for n, i in columns.items() if i >= present]
            raise InputError(
                path,
                f"row has {present} column(s), missing {', '.join(lacking)}",
                line=line_number,
                field=lacking[0],
            )
        if len(cells) != self.fields:
            raise InputError(
                path,
                f"row has {len(cells)} fields, the header {self.fields}",
                line=line_number,
                field="row",
            )
        t = parse_time(cells[columns["t"]], path, line_number)
        if t < self.last_t:
            raise InputError(
                path,
                f"time goes backwards ({t!r} after {self.last_t!r})",
                line=line_number,
                field="t",
            )
        _refuse_leap(t, self.last_t, path, line_number)
        self.last_t = t
        sensor_text = cells[columns["sensor"]].strip()
        if sensor_text not in ("1", "2", "3"):
            raise InputError(
                path,
                f"sensor must be 1, 2 or 3, got {quoted(sensor_text)}",
                line=line_number,
                field="sensor",
            )
        dx = _parse_int(cells[columns["dx"]], path, line_number, "dx")
        dy = _parse_int(cells[columns["dy"]], path, line_number, "dy")
        return Report(t, int(sensor_text), dx, dy)


class ReportsCsvSource(SourceBase):
    """A reports CSV file as a :class:`devices.source.ReportSource` (streamed, validated)."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self._handle = None

    def __iter__(self) -> Iterator[SourceItem]:
        path = self.path
        handle = open_input(path, "r", encoding="utf-8", newline="")
        self._handle = handle
        try:
            yield from self._rows(handle, path)
        finally:
            self.close()

    @staticmethod
    def _rows(handle: Iterable[str], path: Path) -> Iterator[SourceItem]:
        parser = RowParser(path)
        yield from parser.parse(handle, 1)
        parser.finish()

    def close(self) -> None:
        if self._handle is not None:
            self._handle.close()
            self._handle = None


def write_reports_csv(path: str | Path, items: Iterable[SourceItem], *, comment: str = "") -> int:
    """Write reports (and status changes as structured comments) atomically; returns rows."""
    rows = 0
    with atomic_write(path) as handle:
        for line in comment.splitlines():
            handle.write(f"# {line}\n")
        handle.write("t,sensor,dx,dy\n")
        for item in items:
            if isinstance(item, Report):
                handle.write(f"{item.t_s!r},{item.sensor},{item.dx},{item.dy}\n")
                rows += 1
            elif isinstance(item, SensorStatus):
                handle.write(status_comment(item))
    return rows

"""A reports CSV read as columns, chunk by chunk, by numpy's C reader (``np.loadtxt``, no
Python object per row): the replay's batch path (devices.columnar_framer).

The rules are the streaming reader's (devices.reports_csv.RowParser), to the message. A
chunk of whole lines in the plain form (only digits, signs, points, exponents, commas;
every row as wide as the header; the sensor a single digit) goes to numpy with the types
fixed (float times, integer counts and sensors), and is then validated on whole columns
(times finite, within +-1e10 s, non-decreasing, no leap over a day; sensors 1, 2 or 3; counts within
+-32767). A chunk in any other form, or that numpy refuses or that fails a check, goes
line by line to the streaming rules from its first line on: they refuse its first bad row
with the same ``file:line: field: reason`` as the streaming reader, or take it as that
reader does. Status comments (``# status ...``) split a chunk and are read by the same
rules.

Why numpy's reader: it costs nothing to import, where a polars reader (Rust, about 2.5x
faster on the rows: 0.25 s against 0.6 s for the 1.25 M rows of a 600 s log of three
1 kHz mice) adds 0.4 s and 35 MB to every command's start, and so a sixth of the 200 MB
that a replay of an hour may take (``benchmarks/speed.py``).
"""

from __future__ import annotations

import io
import itertools
import math
import os
from collections.abc import Iterator
from pathlib import Path

import numpy as np
from trimouse.devices.columnar_framer import ItemColumns
from trimouse.devices.reports_csv import (
    MAX_COUNT,
    MAX_LEAP_S,
    MAX_TIME_S,
    STATUS_PREFIX,
    ReportsCsvSource,
    RowParser,
)
from trimouse.estimator.errors import InputError, open_input

CHUNK_BYTES = 1 << 20  # ~40,000 rows
_STATUS_BYTES = STATUS_PREFIX.encode()
_PLAIN_BYTES = b"0123456789,.-eE\n"  # the plain form of a report line
_NEWLINE, _COMMA = ord("\n"), ord(",")
_ROW = np.dtype([("t", np.float64), ("sensor", np.int64), ("dx", np.int64), ("dy", np.int64)])


def read_columns(path: str | Path, chunk_bytes: int = CHUNK_BYTES) -> Iterator[ItemColumns]:
    """The file's reports and status changes as :class:`ItemColumns`, one chunk at a time
    (memory flat in the file's length); refuses bad input as the streaming reader does."""
    path = Path(path)
    handle = open_input(path)
    try:
        yield from _Reader(path, handle, chunk_bytes).chunks()
    finally:
        handle.close()


class _Reader:
    def __init__(self, path: Path, handle, chunk_bytes: int) -> None:
        self.path = path
        self.handle = handle
        self.chunk_bytes = int(chunk_bytes)
        self.rows = RowParser(path)
        self.line = 1  # while the header is read: the line number of the next line
        self.offset = 0  # the file's byte offset of the next chunk
        self.known = (0, 1)  # a byte offset and the line number it starts

    def chunks(self) -> Iterator[ItemColumns]:
        if not self._header():
            yield from _streamed(self.path)
            return
        if self.rows.columns is None:
            self.rows.finish()  # raises: no header
        rest = b""
        while True:
            block = self.handle.read(self.chunk_bytes)
            if not block:
                if rest:
                    yield self._block(rest + b"\n")
                return
            block = rest + block
            cut = block.rfind(b"\n") + 1
            rest = block[cut:]
            if cut:
                yield self._block(block[:cut])

    def _header(self) -> bool:
        """The lines up to the header, by the streaming rules (comments, blank lines);
        False if a lone CR ends a line there (the streaming reader takes such a file)."""
        for raw in self.handle:
            if b"\r" in raw.rstrip(b"\r\n"):
                return False
            self.offset += len(raw)
            items = list(self.rows.parse([self._decode(raw, self.line)], self.line))
            self.line += 1
            assert not items  # nothing but comments before the header
            if self.rows.columns is not None:
                break
        self.known = (self.offset, self.line)
        return True

    def _decode(self, raw: bytes, line: int) -> str:
        try:
            return raw.decode("utf-8")
        except UnicodeDecodeError:
            raise InputError(self.path, "not a text file", line=line) from None

    def _block(self, block: bytes) -> ItemColumns:
        """Whole lines from the file's offset ``self.offset`` on: their items as columns."""
        base = self.offset
        self.offset += len(block)
        if b"\r" in block and block.count(b"\r") != block.count(b"\r\n"):
            return self._by_rows(block, base)  # a lone CR ends a line there too
        parts, start = [], 0
        at = block.find(_STATUS_BYTES)
        while at >= 0:
            line_start = block.rfind(b"\n", 0, at) + 1
            if block[line_start:at].strip():  # not at a line's start: data
                at = block.find(_STATUS_BYTES, at + 1)
                continue
            end = block.find(b"\n", at) + 1 or len(block)
            parts.append(self._data(block[start:line_start], base + start))
            parts.append(self._by_rows(block[line_start:end], base + line_start))
            start = end
            at = block.find(_STATUS_BYTES, end)
        parts.append(self._data(block[start:], base + start))
        return parts[0] if len(parts) == 1 else _concat(parts)

    def _line_of(self, offset: int) -> int:
        """The file's line number at byte ``offset`` (a line's start), counted only when a
        message may need it: lines end as in a file opened with newline=""."""
        known_offset, known_line = self.known
        if offset > known_offset:
            data = os.pread(self.handle.fileno(), offset - known_offset, known_offset)
            known_line += data.count(b"\n") + data.count(b"\r") - data.count(b"\r\n")
            self.known = (offset, known_line)
        return known_line

    def _data(self, block: bytes, base: int) -> ItemColumns:
        """Lines of reports (and plain comments): numpy's reader, else the rows' rules."""
        if not block or block.isspace():
            return _empty()
        parsed = self._parse(block)
        if parsed is None:
            return self._by_rows(block, base)
        t, sensor, dx, dy = parsed
        last = self.rows.last_t
        with np.errstate(invalid="ignore"):  # inf - inf: refused below all the same
            steps = np.diff(t, prepend=last if last != -math.inf else t[0])
        ok = (
            np.isfinite(t).all()
            and np.abs(t).max() <= MAX_TIME_S
            and steps.min() >= 0.0
            and steps.max() <= MAX_LEAP_S
            and sensor.min() >= 1
            and sensor.max() <= 3
            and np.abs(dx).max() <= MAX_COUNT
            and np.abs(dy).max() <= MAX_COUNT
        )
        if not ok:
            return self._by_rows(block, base)
        self.rows.last_t = float(t[-1])
        return ItemColumns.reports(t, sensor, dx.astype(float), dy.astype(float))

    def _parse(self, block: bytes) -> tuple[np.ndarray, ...] | None:
        """(t, sensor, dx, dy) of a block of whole report lines in the plain form (digits,
        signs, points and exponents only; every row as wide as the header; the sensor one
        digit), or None: anything else is for the rows' rules to take or refuse."""
        if b"\r" in block:  # CR LF line ends (a lone CR went to the rows' rules already)
            block = block.replace(b"\r\n", b"\n")
        if block.translate(None, _PLAIN_BYTES):
            return None  # spaces, '+', comments, letters (nan, inf), other scripts
        columns = self.rows.columns
        assert columns is not None
        width = self.rows.fields  # every row as wide as the header
        raw = np.frombuffer(block, dtype=np.uint8)
        ends = np.flatnonzero(raw == _NEWLINE)
        commas = np.flatnonzero(raw == _COMMA)
        rows = len(ends)
        if not rows or ends[-1] != len(raw) - 1 or len(commas) != rows * (width - 1):
            return None
        if width > 1:
            commas = commas.reshape(rows, width - 1)
            starts = np.concatenate(([0], ends[:-1] + 1))
            # each line holds its own width - 1 commas
            if not ((commas[:, 0] > starts).all() and (commas[:, -1] < ends).all()):
                return None
            if not (commas[1:, 0] > ends[:-1]).all():
                return None
            bounds = np.column_stack((starts - 1, commas, ends))
            c = columns["sensor"]
            if not (bounds[:, c + 1] - bounds[:, c] == 2).all():
                return None  # "01", "1.0": the streaming rules' exact text
        try:
            table = np.loadtxt(
                io.BytesIO(block),
                delimiter=",",
                dtype=_ROW,
                usecols=tuple(columns[c] for c in ("t", "sensor", "dx", "dy")),
                ndmin=1,
            )
        except ValueError:  # an empty field, "1-2", a count that is no integer, ...
            return None
        return table["t"], table["sensor"], table["dx"], table["dy"]

    def _by_rows(self, block: bytes, base: int) -> ItemColumns:
        first = self._line_of(base)
        lines = [self._decode(raw, first + k) for k, raw in enumerate(block.splitlines(True))]
        # split as a file opened with newline="" is (the streaming reader's), not as str is
        items = list(self.rows.parse(io.StringIO("".join(lines), newline=""), first))
        if not items:
            return _empty()
        return ItemColumns.from_items(items)


def _streamed(path: Path, rows: int = 65536) -> Iterator[ItemColumns]:
    items = iter(ReportsCsvSource(path))
    while chunk := list(itertools.islice(items, rows)):
        yield ItemColumns.from_items(chunk)


def _empty() -> ItemColumns:
    z = np.zeros(0)
    return ItemColumns.reports(z, z.astype(np.int64), z, z)


def _concat(parts: list[ItemColumns]) -> ItemColumns:
    return ItemColumns(
        *(
            np.concatenate([getattr(p, f) for p in parts])
            for f in ("kind", "t_s", "sensor", "a", "b")
        )
    )

"""A reports CSV read as columns, chunk by chunk, by polars' CSV parser (Rust, no Python
object per row): the replay's batch path (devices.columnar_framer).

The rules are the streaming reader's (devices.reports_csv.RowParser), to the message: a
chunk of whole lines goes to polars with the types fixed (float times, integer counts,
the sensor as text, no quoting), and is then validated with numpy on whole columns (times
finite, non-decreasing, no leap over a day; sensors "1", "2" or "3"; counts within
+-32767). A chunk that polars cannot take whole, or that fails a check, goes line by
line to the streaming rules from its first line on: they refuse its first bad row with
the same ``file:line: field: reason`` as the streaming reader, or, where polars was only
stricter (spaces around a number, a digit of another script), take it as that reader
does. Status comments (``# status ...``) split a chunk and are read by the same rules.

Why polars: on the 600 s log of three 1 kHz mice (1.25 M rows, 32 MB), one core, read and
checked in 0.25 s; numpy's ``loadtxt`` needs 0.56 s for the same file whole, and has no way
to keep a comment's place among the rows (``benchmarks/speed.py``).
"""

from __future__ import annotations

import io
import itertools
import math
import os
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import polars as pl
from trimouse.devices.columnar_framer import ItemColumns
from trimouse.devices.reports_csv import (
    MAX_COUNT,
    MAX_LEAP_S,
    STATUS_PREFIX,
    ReportsCsvSource,
    RowParser,
)
from trimouse.estimator.errors import InputError

CHUNK_BYTES = 2 << 20  # ~80,000 rows: the read's speed is flat from 1 MiB on (measured up to 4)
_STATUS_BYTES = STATUS_PREFIX.encode()
# the sensor as its exact text: "01" or "+1" is no sensor (the streaming rules say so)
_SENSOR_TEXT = pl.Enum(["1", "2", "3"])


def read_columns(path: str | Path, chunk_bytes: int = CHUNK_BYTES) -> Iterator[ItemColumns]:
    """The file's reports and status changes as :class:`ItemColumns`, one chunk at a time
    (memory flat in the file's length); refuses bad input as the streaming reader does."""
    path = Path(path)
    try:
        handle = open(path, "rb")  # noqa: SIM115 - closed in the finally below
    except FileNotFoundError:
        raise InputError(path, "no such file") from None
    except OSError as err:
        raise InputError(path, f"cannot read ({err.strerror})") from None
    try:
        yield from _Reader(path, handle, chunk_bytes).chunks()
    finally:
        handle.close()


class _Reader:
    def __init__(self, path: Path, handle, chunk_bytes: int) -> None:  # noqa: ANN001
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
        """Lines of reports (and plain comments): polars and numpy, else the rows' rules."""
        if not block or block.isspace():
            return _empty()
        columns = self.rows.columns
        assert columns is not None
        try:
            frame = pl.read_csv(
                block,
                has_header=False,
                columns=[columns[c] for c in ("t", "sensor", "dx", "dy")],
                new_columns=["t", "sensor", "dx", "dy"],
                schema_overrides={
                    "t": pl.Float64,
                    "sensor": _SENSOR_TEXT,
                    "dx": pl.Int64,
                    "dy": pl.Int64,
                },
                comment_prefix="#",
                quote_char=None,
                infer_schema=False,
                truncate_ragged_lines=False,
            )
        except Exception:  # noqa: BLE001 - any row polars refuses: the rows' rules decide
            return self._by_rows(block, base)
        if frame.null_count().sum_horizontal().item():
            return self._by_rows(block, base)
        sensor = frame["sensor"].to_physical().to_numpy().astype(np.int64) + 1
        t = frame["t"].to_numpy()
        dx = frame["dx"].to_numpy()
        dy = frame["dy"].to_numpy()
        last = self.rows.last_t
        if not len(t):
            return _empty()
        with np.errstate(invalid="ignore"):  # inf - inf: refused below all the same
            steps = np.diff(t, prepend=last if last != -math.inf else t[0])
        ok = (
            np.isfinite(t).all()
            and steps.min() >= 0.0
            and steps.max() <= MAX_LEAP_S
            and sensor.min() >= 1
            and np.abs(dx).max() <= MAX_COUNT
            and np.abs(dy).max() <= MAX_COUNT
        )
        if not ok:
            return self._by_rows(block, base)
        self.rows.last_t = float(t[-1])
        return ItemColumns.reports(t, sensor, dx.astype(float), dy.astype(float))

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

"""Any report source as chunks of columns, and those framed: the batch path's front end
(the replay, the calibrator, the benchmarks). A reports CSV is read by polars
(devices.reports_csv_columns); any other source's items are gathered chunk by chunk (a
recording is decoded by its streaming reader)."""

from __future__ import annotations

import itertools
from collections.abc import Iterable, Iterator

from trimouse.devices.columnar_framer import ColumnarFramer, ItemColumns
from trimouse.devices.reports_csv import ReportsCsvSource
from trimouse.devices.reports_csv_columns import read_columns
from trimouse.devices.source import ReportSource
from trimouse.estimator.records import FrameBatch, SourceItem

ITEMS_PER_CHUNK = 65536


def source_columns(source: ReportSource | Iterable[SourceItem]) -> Iterator[ItemColumns]:
    """``source``'s items as columns, chunk by chunk (memory flat in its length)."""
    if isinstance(source, ReportsCsvSource):
        yield from read_columns(source.path)
        return
    items = iter(source)
    while chunk := list(itertools.islice(items, ITEMS_PER_CHUNK)):
        yield ItemColumns.from_items(chunk)


def frame_batches(
    source: ReportSource | Iterable[SourceItem],
    frame_period_s: float,
    report_interval_s: Iterable[float | None] | None = None,
    framer: ColumnarFramer | None = None,
) -> Iterator[FrameBatch]:
    """``source``'s frames, chunk by chunk (the streaming framer's frames, to the bit);
    empty chunks left out. ``framer``: one the caller keeps (for its totals)."""
    framer = framer or ColumnarFramer(frame_period_s, report_interval_s)
    for columns in source_columns(source):
        frames = framer.push(columns)
        if len(frames):
            yield frames
    frames = framer.finish()
    if len(frames):
        yield frames

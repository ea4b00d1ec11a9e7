"""The report-source interface that every source of mouse data implements.

Live evdev mice, native recordings, reports CSV files, the serial microcontroller link and
the simulator all yield the same items (:class:`estimator.records.Report` and
:class:`estimator.records.SensorStatus`) in non-decreasing time order, so the framer and
everything after it cannot tell them apart (Stone Soup's readers yield detections the
same way).
"""

from __future__ import annotations

from collections.abc import Iterable, Iterator
from typing import Protocol, runtime_checkable

from trimouse.estimator.records import SourceItem


@runtime_checkable
class ReportSource(Protocol):
    """An iterable of reports and status changes, time-ordered, closable.

    ``report_interval_s`` gives, per sensor (index ``sensor - 1``), the report interval the
    source knows for that mouse (set in configuration, or known from the hardware), or
    ``None`` when it must be measured from the data (the framer does that).
    Sources are context managers; ``close()`` releases what they hold (files, grabbed
    devices) and is safe to call twice.

    A live source may also yield :class:`estimator.records.Watermark` items (and then sets
    ``provides_watermarks = True``): the consumer then advances time by them alone, never by
    its own clock, so a report still in a queue is never too late for its frame.
    """

    report_interval_s: tuple[float | None, float | None, float | None]

    def __iter__(self) -> Iterator[SourceItem]: ...

    def close(self) -> None: ...

    def __enter__(self) -> ReportSource: ...

    def __exit__(self, *exc: object) -> None: ...


class SourceBase:
    """Convenience base: context management and the default (unknown) report intervals."""

    report_interval_s: tuple[float | None, float | None, float | None] = (None, None, None)
    provides_watermarks: bool = False

    def __iter__(self) -> Iterator[SourceItem]:  # pragma: no cover - abstract
        raise NotImplementedError

    def close(self) -> None:
        return None

    def __enter__(self) -> SourceBase:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class ListSource(SourceBase):
    """Items already in memory (time-ordered) as a source: for replaying edited or
    simulated streams through ``trimouse.pipeline.replay_steps``."""

    def __init__(self, items: Iterable[SourceItem]) -> None:
        self.items = list(items)

    def __iter__(self) -> Iterator[SourceItem]:
        return iter(self.items)

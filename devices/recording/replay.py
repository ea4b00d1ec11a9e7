"""Replaying a native recording as a report source.

:class:`RecordingSource` feeds the raw events through the same
:class:`~devices.evdev_accumulator.EventAccumulator` and
:class:`~devices.evdev_accumulator.TimeMerger` as the live reader, with the recorded
watermarks, so it yields the same reports. It streams record by record (constant memory).
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

from trimouse.devices.evdev_accumulator import EventAccumulator, SensorStats, TimeMerger
from trimouse.devices.recording.format import GAP_KINDS, RECORDED_EVENT, is_recording
from trimouse.devices.recording.reader import RawBatch, RecordingReader
from trimouse.devices.source import SourceBase
from trimouse.estimator.errors import InputError
from trimouse.estimator.records import SensorStatus, SourceItem


class RecordingSource(SourceBase):
    """A recording as a :class:`devices.source.ReportSource`: the same reports and status
    items the live reader yielded, rebuilt from the raw events."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        if not is_recording(self.path):
            if not self.path.exists():
                raise InputError(self.path, "no such file")
            raise InputError(self.path, "not a trimouse recording (no MCAP magic)")
        self.reader = RecordingReader(self.path)
        self.stats: dict[int, SensorStats] = {}
        self.gaps: list[tuple[int, float, float | None]] = []  # (sensor, from, to)

    @property
    def truncated(self) -> bool:
        return self.reader.truncated

    @property
    def mapping(self) -> dict[int, str]:
        return self.reader.mapping

    def __iter__(self) -> Iterator[SourceItem]:
        stats = self.stats
        merger = TimeMerger(stats)
        accs: dict[int, EventAccumulator] = {}
        open_gaps: dict[int, float] = {}
        current: float | None = None

        def acc(sensor: int) -> EventAccumulator:
            if sensor not in accs:
                stats.setdefault(sensor, SensorStats())
                accs[sensor] = EventAccumulator(sensor, stats[sensor], RECORDED_EVENT)
            return accs[sensor]

        got: list[SourceItem] = []
        for entry in self.reader:
            if isinstance(entry, RawBatch):
                watermark = entry.watermark_s
            else:
                body = entry.body
                kind = body.get("kind")
                if kind == "attached":
                    acc(int(body["sensor"])).reset()
                    continue
                if kind not in GAP_KINDS:
                    continue
                watermark = float(body["watermark_s"])
            if current is not None and watermark != current:
                yield from merger.release(current)
            current = watermark
            if isinstance(entry, RawBatch):
                acc(entry.sensor).feed(entry.events, got)
                if got:
                    merger.push(got)
                    got.clear()
            else:
                merger.push((self._gap_change(body, kind, acc, open_gaps),))
        yield from merger.flush()
        for sensor, since in open_gaps.items():
            self.gaps.append((sensor, since, None))

    def _gap_change(self, body: dict[str, Any], kind: str,
                    acc: Callable[[int], EventAccumulator],
                    open_gaps: dict[int, float]) -> SensorStatus:
        """The status item of a recorded gap change (``kind`` in :data:`GAP_KINDS`); opens
        or closes the sensor's gap and counts it."""
        sensor = int(body["sensor"])
        item = SensorStatus(
            float(body["t_s"]),
            sensor,
            bool(body["connected"]),
            int(body.get("dropped", 0)),
            str(body.get("reason", "")),
        )
        a = acc(sensor)
        if kind == "detached":
            a.reset()
            a.stats.disconnects += 1
            open_gaps[sensor] = item.t_s
        elif kind == "missing":
            open_gaps[sensor] = item.t_s
        else:
            a.stats.reconnects += 1
            self.gaps.append((sensor, open_gaps.pop(sensor, float("nan")), item.t_s))
        return item

"""The simulated robot as a live source: its reports played in real time, and its mice as
the evdev reader gives real ones (``trimouse live --simulate``, and when no mouse is there).
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable
from dataclasses import replace

from trimouse.devices.evdev_accumulator import (
    EV_REL,
    EV_SYN,
    EVENT_STRUCT,
    REL_X,
    REL_Y,
    SYN_REPORT,
    EventAccumulator,
    SensorStats,
)
from trimouse.devices.source import SourceBase
from trimouse.estimator.records import N_SENSORS, Report, SensorStatus, SourceItem, Watermark


class PacedSource(SourceBase):
    """Plays a finite list of items in real time (the simulated robot when no mice exist).

    Like a live reader it yields a :class:`Watermark` at least every ``tick_s`` of its time,
    also while every mouse is silent.
    """

    provides_watermarks = True

    def __init__(
        self,
        items: list[SourceItem],
        speed: float = 1.0,
        tick_s: float = 0.02,
        latency_s: float = 0.0,
    ) -> None:
        """``latency_s``: how long after its timestamp an item reaches the consumer (USB,
        the reader's reordering), as on a real system; watermarks lag by as much."""
        self.tick_s = tick_s
        self.latency_s = latency_s
        self.items = items
        self.speed = speed
        self._stop = threading.Event()
        self._t0_items = items[0].t_s if items else 0.0
        self._t0_wall: float | None = None

    def clock(self) -> float:
        if self._t0_wall is None:
            return self._t0_items
        return self._t0_items + (time.monotonic() - self._t0_wall) * self.speed

    def __iter__(self):
        self._t0_wall = time.monotonic()
        for item in self.items:
            while True:
                due_s = (item.t_s + self.latency_s - self._t0_items) / self.speed
                delay = due_s - (time.monotonic() - self._t0_wall)
                if delay <= 0:
                    break
                if self._stop.wait(min(delay, self.tick_s / self.speed)):
                    return
                seen_up_to = self.clock() - self.latency_s
                if seen_up_to < item.t_s:
                    yield Watermark(seen_up_to)
            if self._stop.is_set():
                return
            yield item

    def stop(self) -> None:
        self._stop.set()

    def close(self) -> None:
        self._stop.set()


class SimulatedMice(SourceBase):
    """The simulated robot's mice as the evdev reader gives real ones: each report of a
    :class:`PacedSource` becomes its mouse's ``input_event`` records (REL_X, REL_Y,
    SYN_REPORT, stamped to the microsecond), read back by the reader's own
    :class:`EventAccumulator`, and handed to the recorder ``tap`` as raw events, as the
    reader does. So the simulated robot records through the same recorder, and its
    recording replays to the very reports the live estimate used."""

    provides_watermarks = True

    def __init__(self, paced: PacedSource, tap: object | None = None) -> None:
        self.paced = paced
        self.tap = tap
        self.stats = {sensor: SensorStats() for sensor in range(1, N_SENSORS + 1)}
        self._accumulators = {
            sensor: EventAccumulator(sensor, stats) for sensor, stats in self.stats.items()
        }

    def clock(self) -> float:
        return self.paced.clock()

    def __iter__(self):
        tap = self.tap
        if tap is not None:
            mapping = {s: f"simulated mouse {s}" for s in self.stats}
            tap.start(mapping, reorder_s=0.0, clock_name="simulated")  # type: ignore[attr-defined]
        out: list[SourceItem] = []
        try:
            for item in self.paced:
                if isinstance(item, Report):
                    data = _input_events(item)
                    self._accumulators[item.sensor].feed(data, out)
                    if tap is not None:
                        t_s = out[-1].t_s
                        tap.events(item.sensor, data, round(t_s * 1e9), t_s)  # type: ignore[attr-defined]
                        tap.tick(time.monotonic())  # type: ignore[attr-defined]
                    yield from out
                    out.clear()
                    continue
                # the other items on the reports' microsecond clock, so time stays ordered
                if isinstance(item, Watermark):
                    item = Watermark(_microseconds(item.t_s, math.floor))
                    if tap is not None:  # the reader's loop round while the mice are silent
                        tap.tick(time.monotonic())  # type: ignore[attr-defined]
                elif isinstance(item, SensorStatus):
                    item = replace(item, t_s=_microseconds(item.t_s, round))
                    if tap is not None:
                        kind = "reattached" if item.connected else "detached"
                        tap.status(item, item.t_s, kind, None)  # type: ignore[attr-defined]
                yield item
        finally:
            if tap is not None:
                tap.finish(self.stats)  # type: ignore[attr-defined]

    def stop(self) -> None:
        self.paced.stop()

    def close(self) -> None:
        self.paced.close()
        if self.tap is not None:  # the file whole, whether or not the reader got to its end
            self.tap.finish(self.stats)  # type: ignore[attr-defined]


def _microseconds(t_s: float, to_integer: Callable[[float], int]) -> float:
    """``t_s`` on the microsecond grid, as EventAccumulator computes an event's time."""
    sec, usec = divmod(to_integer(t_s * 1e6), 1_000_000)
    return sec + usec * 1e-6


def _input_events(report: Report) -> bytes:
    """A report as the kernel gives it: REL_X, REL_Y, SYN_REPORT at its time (in us)."""
    sec, usec = divmod(round(report.t_s * 1e6), 1_000_000)
    pack = EVENT_STRUCT.pack
    return (
        pack(sec, usec, EV_REL, REL_X, report.dx)
        + pack(sec, usec, EV_REL, REL_Y, report.dy)
        + pack(sec, usec, EV_SYN, SYN_REPORT, 0)
    )

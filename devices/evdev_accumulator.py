"""From raw evdev event bytes to reports, and from several mice to one time order.

Pure (no I/O), shared by the live reader and the replay of a recording. Replaying needs no
python-evdev (it installs on Linux only), so the few codes of the Linux input ABI that the
parser filters on are written here; tests/devices/test_evdev_reader.py checks them against
``evdev.ecodes``.

- **One report per SYN_REPORT** (:class:`EventAccumulator`): REL_X / REL_Y are summed until
  ``SYN_REPORT``; on ``SYN_DROPPED`` (the kernel's client buffer overflowed) everything up to
  the next ``SYN_REPORT`` is discarded and the loss is counted and reported as a
  :class:`~estimator.records.SensorStatus` with ``dropped=1``.
- **Time order across mice** (:class:`TimeMerger`): items are held in a small heap and
  released up to a watermark; an item older than one already released (not seen in
  practice) is released with the last released time and counted in ``stats[sensor].late``.

Counts are raw, as the mouse gives them (REL_Y grows towards the user); nothing is flipped.
"""

from __future__ import annotations

import heapq
import struct
import time
from collections.abc import Iterable, Mapping
from dataclasses import dataclass

from trimouse.estimator.records import Report, SensorStatus, SourceItem

# linux/input-event-codes.h (equal to evdev.ecodes: tested)
EV_SYN = 0x00
EV_REL = 0x02
SYN_REPORT = 0
SYN_DROPPED = 3
REL_X = 0x00
REL_Y = 0x01

#: The clock of the event timestamps: the reader sets it on every fd (``EVIOCSCLOCKID``) so
#: that they share :func:`time.monotonic`'s clock; a recording names it in its metadata.
CLOCK_MONOTONIC: int = time.CLOCK_MONOTONIC

#: struct input_event as the kernel writes it on 64-bit Linux: timeval (sec, usec) + u16 type
#: + u16 code + s32 value. On a 32-bit userland the native layout is used instead.
EVENT_STRUCT = struct.Struct("@llHHi")
EVENT_SIZE = EVENT_STRUCT.size


@dataclass(slots=True)
class SensorStats:
    reports: int = 0
    syn_dropped: int = 0
    discarded_dx: int = 0  # counts thrown away after SYN_DROPPED or at an unplug
    discarded_dy: int = 0
    disconnects: int = 0
    reconnects: int = 0
    late: int = 0
    sum_dx: int = 0
    sum_dy: int = 0


class EventAccumulator:
    """Turns one device's raw evdev events into reports: one :class:`Report` per SYN_REPORT
    with REL_X / REL_Y summed (a SYN_REPORT without relative motion gives none); after a
    SYN_DROPPED everything up to and including the next SYN_REPORT is discarded and one
    ``SensorStatus(connected=True, dropped=1)`` is emitted.

    It parses the bytes of a read, not python-evdev's ``InputEvent`` objects: the recorder
    stores these very bytes, and an object per event costs more (see the reader's loop).
    """

    __slots__ = ("sensor", "stats", "_dx", "_dy", "_moved", "_dropping", "_unpack")

    def __init__(
        self,
        sensor: int,
        stats: SensorStats | None = None,
        event_struct: struct.Struct = EVENT_STRUCT,
    ) -> None:
        self.sensor = sensor
        self.stats = stats if stats is not None else SensorStats()
        self._dx = 0
        self._dy = 0
        self._moved = False
        self._dropping = False
        self._unpack = event_struct.iter_unpack

    def feed(self, data: bytes, out: list[SourceItem]) -> None:
        """Parse ``data`` (whole input_event structs) and append the items to ``out``."""
        dx, dy, moved, dropping = self._dx, self._dy, self._moved, self._dropping
        sensor = self.sensor
        stats = self.stats
        for sec, usec, typ, code, value in self._unpack(data):
            if typ == EV_REL:
                if code == REL_X:
                    dx += value
                    moved = True
                elif code == REL_Y:
                    dy += value
                    moved = True
            elif typ == EV_SYN:
                if code == SYN_REPORT:
                    if dropping:
                        stats.discarded_dx += dx
                        stats.discarded_dy += dy
                        dropping = False
                    elif moved:
                        out.append(Report(sec + usec * 1e-6, sensor, dx, dy))
                        stats.reports += 1
                        stats.sum_dx += dx
                        stats.sum_dy += dy
                    dx = dy = 0
                    moved = False
                elif code == SYN_DROPPED:
                    stats.syn_dropped += 1
                    stats.discarded_dx += dx
                    stats.discarded_dy += dy
                    dx = dy = 0
                    moved = False
                    dropping = True
                    out.append(
                        SensorStatus(
                            sec + usec * 1e-6,
                            sensor,
                            True,
                            1,
                            "SYN_DROPPED: kernel buffer overflowed, counts lost",
                        )
                    )
        self._dx, self._dy, self._moved, self._dropping = dx, dy, moved, dropping

    def reset(self) -> None:
        """Forget a partial report (the device went away mid-report)."""
        self.stats.discarded_dx += self._dx
        self.stats.discarded_dy += self._dy
        self._dx = self._dy = 0
        self._moved = False
        self._dropping = False


class TimeMerger:
    """Releases items of several mice in time order.

    ``push`` items in any order; ``release(watermark_s)`` returns, sorted by (t, sensor,
    arrival), those at or before the watermark; ``flush()`` the rest.
    """

    __slots__ = ("_heap", "_seq", "last_t", "stats")

    def __init__(self, stats: Mapping[int, SensorStats] | None = None) -> None:
        self._heap: list[tuple[float, int, int, SourceItem]] = []
        self._seq = 0
        self.last_t = float("-inf")
        self.stats = stats

    def push(self, items: Iterable[SourceItem]) -> None:
        heap = self._heap
        for item in items:
            self._seq += 1
            heapq.heappush(heap, (item.t_s, item.sensor, self._seq, item))

    def __len__(self) -> int:
        return len(self._heap)

    def earliest(self) -> float | None:
        return self._heap[0][0] if self._heap else None

    def release(self, watermark_s: float) -> list[SourceItem]:
        heap = self._heap
        out: list[SourceItem] = []
        while heap and heap[0][0] <= watermark_s:
            out.append(self._emit(heapq.heappop(heap)[3]))
        return out

    def flush(self) -> list[SourceItem]:
        return self.release(float("inf"))

    def _emit(self, item: SourceItem) -> SourceItem:
        if item.t_s < self.last_t:  # arrived after a later item had been released
            if self.stats is not None and item.sensor in self.stats:
                self.stats[item.sensor].late += 1
            if isinstance(item, Report):
                item = Report(self.last_t, item.sensor, item.dx, item.dy)
            else:
                item = SensorStatus(
                    self.last_t, item.sensor, item.connected, item.dropped, item.reason
                )
        self.last_t = item.t_s
        return item

r"""The framer: asynchronous mouse reports -> fixed-period frames (docs/time.md).

Three mice are three clocks. A report of mouse i at time t carries the motion of its own
poll window, not of an instant, so the framer

1. measures each mouse's report interval :math:`T_i` online (the typical smallest gap
   between consecutive reports, a low percentile of recent gaps, so that a slowly moving
   mouse that skips polls does not inflate it), unless it is given;
2. gives each report the window :math:`(t_{prev}, t]` when the previous report of the same
   mouse came within :math:`1.5\,T_i` (the mouse reported at every poll), else
   :math:`(t - T_i, t]` (it was silent: silence means zero motion only poll by poll);
3. spreads the report's integer counts over the frames its window overlaps, in
   proportion to the overlap, so the sum of counts over frames equals the sum over
   reports exactly (the last share gets the remainder; up to float rounding, ~1e-12);
4. emits frame k, covering :math:`(t_0 + kT_f,\ t_0 + (k+1)T_f]`, once no later report can
   still reach it: when every mouse, connected, has reported at or after its end (each
   one's next window starts at its last report), or else when the stream's time (its
   latest report, status or :class:`estimator.records.Watermark`) has passed its end by
   :math:`1.5\max_i T_i + T_f` (a silent mouse's next window reaches back at most
   :math:`1.5\,T_i`).

Timing tolerance: where a mouse's reports are spread over their window, the frame's
counts equal the true motion of the frame to within the motion of one report interval's
worth of acceleration change at each frame edge, plus one count of quantisation, and
the sub-poll position of the true motion inside the window (uniform spreading within a
poll window of length :math:`T_i`). For the default frame period (>= the slowest mouse's
interval) this is at most about one report's counts per frame edge; the tests state the
bound they check.

Disconnection (:class:`estimator.records.SensorStatus` with ``connected`` False) marks the
sensor absent (``present`` False) in every frame not yet emitted from its last report on
(the mouse gave nothing after it, and that silence is not zero motion) until it
reconnects, the frame of the reconnection included; a frame's presence follows the
frame's own time, however late the frame is emitted (a replay emits a rest's frames only
when the next item comes, a live pipeline on its timer: they agree); reports
known lost (``dropped`` > 0, evdev's SYN_DROPPED) mark the sensor absent over the window
the loss covers, since the frame's counts are then incomplete.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Iterator

import numpy as np
from trimouse.estimator.records import N_SENSORS, Frame, Report, SensorStatus, SourceItem, Watermark

DEFAULT_INTERVAL_S = 0.008  # until measured: the slowest common USB mouse (125 Hz, xHCI)
_MIN_GAPS = 4  # gaps needed before the measured interval replaces the default
_GAP_HISTORY = 32
_GAP_PERCENTILE = 20.0
_MAX_GAP_S = 0.1  # longer gaps are pauses, not poll intervals
_RECOMPUTE_EVERY = 16


def checked_period(frame_period_s: float) -> float:
    """A frame period, or ValueError (shared by the streaming and columnar framers)."""
    if not (frame_period_s > 0.0 and math.isfinite(frame_period_s)):
        raise ValueError(f"frame period must be positive, got {frame_period_s}")
    return float(frame_period_s)


def known_intervals(report_interval_s: Iterable[float | None] | None) -> list[float | None]:
    """Per sensor the given report interval, or None (measured)."""
    return list(report_interval_s) if report_interval_s is not None else [None] * N_SENSORS


class IntervalMeter:
    """Measures a mouse's report interval: a low percentile of its recent report gaps."""

    def __init__(self, known_s: float | None = None, default_s: float = DEFAULT_INTERVAL_S):
        self.known_s = known_s if known_s else None
        self.value_s = self.known_s or default_s
        self._gaps: list[float] = []
        self._since_recompute = 0
        self.measured = self.known_s is not None

    def add_gap(self, gap_s: float) -> None:
        if self.known_s is not None or not (0.0 < gap_s < _MAX_GAP_S):
            return
        gaps = self._gaps
        gaps.append(gap_s)
        if len(gaps) > _GAP_HISTORY:
            del gaps[0]
        self._since_recompute += 1
        if len(gaps) >= _MIN_GAPS and (
            not self.measured or self._since_recompute >= _RECOMPUTE_EVERY
        ):
            self.value_s = float(np.percentile(gaps, _GAP_PERCENTILE))
            self.measured = True
            self._since_recompute = 0


class Framer:
    """Turns a time-ordered stream of reports and status changes into fixed-period frames.

    Parameters
    ----------
    frame_period_s:
        Frame length :math:`T_f`; at least the slowest mouse's report interval is advised.
    report_interval_s:
        Per sensor (index sensor-1) the known report interval, or None/0 to measure it.
    t0_s:
        Origin of the frame grid; default: aligned below the first item's window.
    """

    def __init__(
        self,
        frame_period_s: float,
        report_interval_s: Iterable[float | None] | None = None,
        t0_s: float | None = None,
    ) -> None:
        self.frame_period_s = checked_period(frame_period_s)
        known = known_intervals(report_interval_s)
        self.meters = [IntervalMeter(k) for k in known]
        self.t0_s = t0_s
        self._last_report_t: list[float | None] = [None] * N_SENSORS
        self._connected = [True] * N_SENSORS
        # per sensor, its absences not yet behind the emitted frames: [from, to or None].
        # A frame's presence is decided by its own time, not by the state when it is emitted:
        # a replay emits the frames of a rest only when the next item (a reconnect, say)
        # comes, a live pipeline on its timer before it.
        self._absences: list[list[list]] = [[] for _ in range(N_SENSORS)]
        # frame index -> [counts (6 floats), n_reports (3 ints), present (3 bools)]
        self._pending: dict[int, list] = {}
        self._next_k: int | None = None  # the next frame to emit
        self._now_s = -math.inf
        self._intervals = self._interval_array()  # shared by the frames until it changes
        self.report_counts = [0, 0, 0]
        self.count_totals = [[0, 0], [0, 0], [0, 0]]  # integer sums of every report, per sensor
        self.dropped = [0, 0, 0]

    # -- the public stream interface -------------------------------------------------
    def frames(self, items: Iterable[SourceItem]) -> Iterator[Frame]:
        """All frames of a finite stream, the last ones flushed at its end."""
        last_t = None
        for item in items:
            yield from self.push(item)
            last_t = item.t_s
        if last_t is not None:
            yield from self.flush(last_t, final=True)

    @property
    def now_s(self) -> float:
        """Time of the latest item taken."""
        return self._now_s

    @property
    def report_intervals_s(self) -> tuple[float, float, float]:
        return tuple(m.value_s for m in self.meters)  # type: ignore[return-value]

    def push(self, item: SourceItem) -> Iterator[Frame]:
        """Take one item; yield the frames that can no longer change."""
        t = item.t_s
        if t < self._now_s:
            raise ValueError(f"items must be time-ordered: {t} after {self._now_s}")
        self._now_s = t
        if self._next_k is None and isinstance(item, Watermark):
            return iter(())  # time passing before any data: no frames yet
        if self.t0_s is None:
            lead = max(m.value_s for m in self.meters)
            self.t0_s = math.floor((t - lead) / self.frame_period_s) * self.frame_period_s
        if self._next_k is None:
            self._next_k = self._index(t - max(m.value_s for m in self.meters))
        if isinstance(item, Report):
            self._add_report(item)
        elif isinstance(item, SensorStatus):
            self._add_status(item)
        # a Watermark only advances time
        return self.flush(t)

    def flush(self, now_s: float, *, final: bool = False) -> Iterator[Frame]:
        """Yield the frames complete at ``now_s`` (all frames up to ``now_s`` if final).

        A live pipeline calls this on its timer so frames keep coming while every mouse is
        silent (a standing robot).
        """
        if self._next_k is None or self.t0_s is None:
            return
        if final:
            horizon = now_s
        else:
            lag = 1.5 * max(m.value_s for m in self.meters) + self.frame_period_s
            horizon = max(now_s - lag, self._heard_up_to())
        while self._frame_end(self._next_k) <= horizon + 1e-12 or (
            final and self._frame_start(self._next_k) < now_s
        ):
            yield self._emit(self._next_k)
            self._next_k += 1

    # -- internals -------------------------------------------------------------------
    def _heard_up_to(self) -> float:
        """The time every mouse has reported up to, when all are connected and have
        reported: the next report of each covers a window from its last report on, so no
        frame ending by then can change (-inf otherwise: the time rule decides)."""
        last = self._last_report_t
        if not all(self._connected) or None in last:
            return -math.inf
        return min(last)  # type: ignore[type-var]

    def _interval_array(self) -> np.ndarray:
        out = np.array([m.value_s for m in self.meters])
        out.flags.writeable = False
        return out

    def _index(self, t: float) -> int:
        """Index of the frame (start, end] containing t."""
        return math.ceil((t - self.t0_s) / self.frame_period_s) - 1

    def _frame_start(self, k: int) -> float:
        return self.t0_s + k * self.frame_period_s

    def _frame_end(self, k: int) -> float:
        return self.t0_s + (k + 1) * self.frame_period_s

    def _present(self, k: int) -> list[bool]:
        """Per sensor: connected over all of frame k (no absence overlaps it)."""
        start, end = self._frame_start(k), self._frame_end(k)
        return [
            not any(a[0] < end and (a[1] is None or a[1] > start) for a in absences)
            for absences in self._absences
        ]

    def _slot(self, k: int) -> list:
        slot = self._pending.get(k)
        if slot is None:
            slot = [[0.0] * 6, [0, 0, 0], self._present(k)]
            self._pending[k] = slot
        return slot

    def _reconnect(self, i: int, t: float) -> None:
        self._connected[i] = True
        absences = self._absences[i]
        if absences and absences[-1][1] is None:
            absences[-1][1] = t

    def _add_report(self, report: Report) -> None:
        i = report.sensor - 1
        meter = self.meters[i]
        t = report.t_s
        previous = self._last_report_t[i]
        if previous is not None:
            before = meter.value_s
            meter.add_gap(t - previous)
            if meter.value_s != before:
                self._intervals = self._interval_array()
        interval = meter.value_s
        start = previous if previous is not None and t - previous < 1.5 * interval else t - interval
        self._last_report_t[i] = t
        self.report_counts[i] += 1
        self.count_totals[i][0] += report.dx
        self.count_totals[i][1] += report.dy
        if not self._connected[i]:  # a report implies the mouse is back, over its window
            self._reconnect(i, start)
        first_k = max(self._index(start) if t > start else self._index(t), self._next_k)
        last_k = self._index(t)
        if last_k < self._next_k:
            # The window lies entirely in frames already emitted (a late report beyond the
            # lag): put it in the oldest open frame so no count is ever lost.
            first_k = last_k = self._next_k
        if first_k == last_k:
            slot = self._slot(last_k)
            slot[0][2 * i] += report.dx
            slot[0][2 * i + 1] += report.dy
            slot[1][i] += 1
            return
        # Spread over the frames the window (start, t] overlaps (clipped to open frames).
        window_start = max(start, self._frame_start(first_k))
        length = t - window_start
        given_x = given_y = 0.0
        for k in range(first_k, last_k + 1):
            slot = self._slot(k)
            if k == last_k:
                share_x, share_y = report.dx - given_x, report.dy - given_y
            else:
                overlap = min(self._frame_end(k), t) - max(self._frame_start(k), window_start)
                fraction = overlap / length if length > 0.0 else 0.0
                share_x, share_y = report.dx * fraction, report.dy * fraction
                given_x += share_x
                given_y += share_y
            slot[0][2 * i] += share_x
            slot[0][2 * i + 1] += share_y
            slot[1][i] += 1

    def _add_status(self, status: SensorStatus) -> None:
        i = status.sensor - 1
        t = status.t_s
        if status.dropped:
            self.dropped[i] += status.dropped
            interval = self.meters[i].value_s
            for k in range(max(self._index(t - interval), self._next_k), self._index(t) + 1):
                self._slot(k)[2][i] = False
        if not status.connected:
            # gone since its last report, not since the news of it: in between it gave
            # nothing (measured on the rig: ENODEV 85 ms after the last report), and that
            # silence is not zero motion; frames already emitted stay as they were
            last = self._last_report_t[i]
            since = t if last is None else min(last, t)
            if self._connected[i]:
                self._absences[i].append([since, None])
            self._connected[i] = False
            self._last_report_t[i] = None
            for k, slot in self._pending.items():  # those made later ask _present
                if self._frame_end(k) > since:
                    slot[2][i] = False
        elif status.connected and not self._connected[i]:
            self._reconnect(i, t)
            self._last_report_t[i] = None

    def _emit(self, k: int) -> Frame:
        slot = self._pending.pop(k, None)
        if slot is None:
            counts = np.zeros((N_SENSORS, 2))
            n_reports = np.zeros(N_SENSORS, dtype=np.int64)
            present = np.array(self._present(k), dtype=bool)
        else:
            counts = np.array(slot[0]).reshape(N_SENSORS, 2)
            n_reports = np.array(slot[1], dtype=np.int64)
            present = np.array(slot[2], dtype=bool)
        start = self._frame_start(k)
        for absences in self._absences:  # those ended before this frame are done with
            while absences and absences[0][1] is not None and absences[0][1] <= start:
                del absences[0]
        return Frame(
            t_start_s=self._frame_start(k),
            t_end_s=self._frame_end(k),
            counts=counts,
            present=present,
            n_reports=n_reports,
            report_interval_s=self._intervals,
        )


def frames_from_items(
    items: Iterable[SourceItem],
    frame_period_s: float,
    report_interval_s: Iterable[float | None] | None = None,
) -> Iterator[Frame]:
    """Convenience: frame a finite stream."""
    return Framer(frame_period_s, report_interval_s).frames(items)

"""The live pipeline: reader -> framer -> estimator -> outputs, with the recording in parallel.

Threads and why:
- the reader thread only moves items from the source into a queue (the source's own loop
  must stay lean: under load a slow reader overflows the kernel's per-client buffer);
- the recorder, when there is one, is fed by the source itself (raw events, before any
  processing), so nothing is lost even if the estimator falls behind; the main thread adds
  each frame's estimate to it;
- the main thread frames, estimates and writes outputs; it flushes frames on a timer so a
  standing robot (silent mice) still gets frames and poses.

The source's clock is CLOCK_MONOTONIC for evdev (set per fd with EVIOCSCLOCKID), which is
``time.monotonic()`` here; a source with another clock (a paced simulation) says so with a
``clock()`` method.
"""

from __future__ import annotations

import json
import math
import queue
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import IO

import numpy as np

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
from trimouse.devices.source import ReportSource, SourceBase
from trimouse.devices.tum import tum_line
from trimouse.estimator.atomic import atomic_write
from trimouse.estimator.ekf import EkfOdometry
from trimouse.estimator.methods import Decision, Gate, Method, StepResult, make_estimator
from trimouse.estimator.params import RobotParams
from trimouse.estimator.records import N_SENSORS, Frame, Report, SensorStatus, SourceItem, Watermark
from trimouse.estimator.state import S
from trimouse.pipeline import make_framer

_END = object()
# For sources without watermarks: how long a report may take from its kernel timestamp to
# the framer (the reader's reordering, the queue) before its frame is closed without it.
CLOCK_FLUSH_MARGIN_S = 0.05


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


def _twist(estimator: object) -> tuple[np.ndarray, np.ndarray] | None:
    """The EKF's body twist (v_x mm/s, v_y mm/s, omega rad/s) and its covariance; None for
    a method without one."""
    if not isinstance(estimator, EkfOdometry):
        return None
    return estimator.x[S.twist].copy(), estimator.P[S.twist, S.twist].copy()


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


@dataclass
class LiveStatus:
    """What the status line shows; also the run's summary."""

    reports: list[int] = field(default_factory=lambda: [0, 0, 0])
    frames: int = 0
    isolations: list[int] = field(default_factory=lambda: [0, 0, 0])
    coasts: int = 0
    dropped: list[int] = field(default_factory=lambda: [0, 0, 0])
    connected: list[bool] = field(default_factory=lambda: [True, True, True])
    events: list[str] = field(default_factory=list)
    last: StepResult | None = None


def pose_json(step: StepResult) -> str:
    pose = step.pose
    row = {
        "t": round(pose.t_s, 6),
        "x_mm": round(pose.x_mm, 3),
        "y_mm": round(pose.y_mm, 3),
        "phi_deg": round(math.degrees(pose.phi_rad), 4),
    }
    if pose.covariance is not None:
        cov = np.asarray(pose.covariance)
        row["cov"] = [float(f"{v:.6g}") for v in cov[np.triu_indices(3)]]
    if step.gate is not None:
        row["gate"] = step.gate.decision.value
        if step.gate.sensor:
            row["sensor"] = step.gate.sensor
    # a NaN or infinite value as null: json.dumps would write NaN, which is no JSON
    row = {k: _finite_or_none(v) for k, v in row.items()}
    return json.dumps(row)


def _finite_or_none(value: object) -> object:
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, list):
        return [_finite_or_none(v) for v in value]
    return value


class LivePipeline:
    """Runs a source through the framer and an estimator until the source ends or stop()."""

    def __init__(
        self,
        source: ReportSource,
        params: RobotParams,
        *,
        method: Method = Method.EKF,
        gate: Gate | None = None,
        self_calibration: bool = True,
        pose_out: IO[str] | None = None,
        pose_rate_hz: float = 10.0,
        status_out: IO[str] | None = None,
        status_interval_s: float = 1.0,
        on_step: Callable[[StepResult], None] | None = None,
        recorders: Sequence[object] = (),
    ) -> None:
        """``recorders`` take each frame's estimate, ``estimate(frame, step, twist)`` with
        ``twist`` the EKF's (twist, its covariance) or None: the recording
        (:class:`devices.recording.RecordingWriter`), a ROS 2 bag
        (:class:`trimouse.ros_bag.BagWriter`)."""
        self.source = source
        self.params = params
        self.method, self.gate, self.self_calibration = method, gate, self_calibration
        self.pose_out = pose_out
        self.pose_period_s = 1.0 / pose_rate_hz if pose_rate_hz > 0 else math.inf
        self.status_out = status_out
        self.status_interval_s = status_interval_s
        self.on_step = on_step
        self.recorders = tuple(recorders)
        self.status = LiveStatus()
        self._queue: queue.Queue = queue.Queue()
        self._stop = threading.Event()
        self._reader_error: BaseException | None = None
        self.framer = make_framer(params, source)
        self._clock = getattr(source, "clock", time.monotonic)
        self._watermarks = bool(getattr(source, "provides_watermarks", False))
        self._warm = False

    def warm_up(self) -> None:
        """Build an estimator and run it on one frame, once: its first import (scipy) takes
        seconds on a small computer (measured on the QEMU rig: ~25 s), and numba loads (or
        compiles) its kernels on their first call (on the rig, the first 4 s of motion
        queued behind it). Call it before the mice are opened, so that no report waits for
        it; :meth:`run` does it otherwise."""
        if self._warm:
            return
        period = self.params.estimator.frame_period_s
        make_estimator(
            self.method, self.params, gate=self.gate, self_calibration=self.self_calibration
        ).update(Frame(0.0, period, np.zeros((N_SENSORS, 2)), np.ones(N_SENSORS, bool)))
        self._warm = True

    def stop(self) -> None:
        """Ask the pipeline to end (safe from a signal handler or another thread)."""
        self._stop.set()
        stopper = getattr(self.source, "stop", None)
        if stopper is not None:
            stopper()

    def _read(self) -> None:
        try:
            for item in self.source:
                self._queue.put(item)
                if self._stop.is_set():
                    break
        except BaseException as err:  # handed to the main thread, which re-raises it
            self._reader_error = err
        finally:
            self._queue.put(_END)

    def run(self, out_tum: str | Path | None = None, duration_s: float | None = None) -> LiveStatus:
        """Run to the end; the TUM file (if any) is written whole when the run ends."""
        if out_tum is None:
            return self._run(None, duration_s)
        with atomic_write(out_tum) as tum:
            return self._run(tum, duration_s)

    def _run(self, tum: IO[str] | None, duration_s: float | None) -> LiveStatus:
        reader = threading.Thread(target=self._read, name="trimouse-reader", daemon=True)
        estimator = None
        next_pose = -math.inf
        next_status = time.monotonic() + self.status_interval_s
        cpu0, wall0 = time.process_time(), time.monotonic()
        started = time.monotonic()
        timeout = self.params.estimator.frame_period_s
        reader.start()
        try:
            self.warm_up()  # if the caller did not, while the reader already queues
            ended = False
            while not ended and not self._stop.is_set():
                if duration_s is not None and time.monotonic() - started >= duration_s:
                    break
                try:
                    item = self._queue.get(timeout=timeout)
                except queue.Empty:
                    # A source with watermarks moves time itself (in order with its reports);
                    # for one without, the clock, less a margin for reports still in transit.
                    frames = (
                        []
                        if self._watermarks
                        else list(self.framer.flush(self._clock() - CLOCK_FLUSH_MARGIN_S))
                    )
                else:
                    if item is _END:
                        ended = True
                        frames = list(self.framer.flush(self.framer.now_s, final=True))
                    else:
                        self._note(item)
                        frames = list(self.framer.push(item))
                for frame in frames:
                    if estimator is None:
                        estimator = make_estimator(
                            self.method,
                            self.params,
                            gate=self.gate,
                            self_calibration=self.self_calibration,
                            start_time_s=frame.t_start_s,
                        )
                    step = estimator.update(frame)
                    self._account(step)
                    if self.recorders:
                        twist = _twist(estimator)
                        for recorder in self.recorders:
                            recorder.estimate(frame, step, twist)  # type: ignore[attr-defined]
                    if tum is not None:
                        tum.write(tum_line(step.pose))
                    if self.pose_out is not None and step.pose.t_s >= next_pose:
                        self.pose_out.write(pose_json(step) + "\n")
                        self.pose_out.flush()
                        next_pose = step.pose.t_s + self.pose_period_s
                    if self.on_step is not None:
                        self.on_step(step)
                now = time.monotonic()
                if self.status_out is not None and now >= next_status:
                    cpu = (time.process_time() - cpu0) / max(now - wall0, 1e-9)
                    self.status_out.write(self.status_line(now - wall0, cpu) + "\n")
                    self.status_out.flush()
                    next_status = now + self.status_interval_s
            if self._reader_error is not None:
                raise self._reader_error
        finally:
            self.stop()
            reader.join(timeout=2.0)
        return self.status

    def _note(self, item: SourceItem) -> None:
        status = self.status
        if isinstance(item, Report):
            status.reports[item.sensor - 1] += 1
        elif isinstance(item, SensorStatus):
            i = item.sensor - 1
            status.dropped[i] += item.dropped
            if status.connected[i] != item.connected:
                status.connected[i] = item.connected
                word = "back" if item.connected else "lost"
                others = sum(status.connected)
                note = f"sensor {item.sensor} {word} at t={item.t_s:.3f} s"
                if not item.connected:
                    note += f" ({item.reason or 'disconnected'}); estimating on {others} mice"
                status.events.append(note)
                if self.status_out is not None:
                    self.status_out.write(f"trimouse live: {note}\n")
                    self.status_out.flush()

    def _account(self, step: StepResult) -> None:
        status = self.status
        status.frames += 1
        status.last = step
        if step.gate is not None:
            if step.gate.decision is Decision.ISOLATE and step.gate.sensor:
                status.isolations[step.gate.sensor - 1] += 1
            elif step.gate.decision is Decision.COAST:
                status.coasts += 1

    def status_line(self, elapsed_s: float, cpu_fraction: float) -> str:
        s = self.status
        rates = "/".join(f"{n / max(elapsed_s, 1e-9):.0f}" for n in s.reports)
        mice = "".join(str(i + 1) if c else "-" for i, c in enumerate(s.connected))
        pose = s.last.pose if s.last else None
        where = (
            f"x {pose.x_mm:8.1f} y {pose.y_mm:8.1f} mm phi {math.degrees(pose.phi_rad):7.2f} deg"
            if pose
            else "no pose yet"
        )
        return (
            f"[{elapsed_s:7.1f} s] mice {mice} reports/s {rates} drops {sum(s.dropped)} "
            f"isolated {'/'.join(map(str, s.isolations))} coast {s.coasts} "
            f"cpu {100 * cpu_fraction:4.1f}% | {where}"
        )

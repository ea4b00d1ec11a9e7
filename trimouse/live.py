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
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO

import numpy as np

from trimouse.devices.source import ReportSource
from trimouse.devices.tum import tum_line
from trimouse.estimator.atomic import atomic_write
from trimouse.estimator.ekf import EkfOdometry
from trimouse.estimator.factory import make_estimator
from trimouse.estimator.kinematics import Geometry, predicted_counts
from trimouse.estimator.method_types import Decision, Gate, Method, StepResult
from trimouse.estimator.params import RobotParams
from trimouse.estimator.records import (
    N_SENSORS,
    POSE_COV_UPPER,
    Frame,
    Report,
    SensorStatus,
    SourceItem,
)
from trimouse.estimator.state import S
from trimouse.pipeline import make_framer

_END = object()
# For sources without watermarks: how long a report may take from its kernel timestamp to
# the framer (the reader's reordering, the queue) before its frame is closed without it.
CLOCK_FLUSH_MARGIN_S = 0.05
# After a stop, how long the reader may take to end (a select round, its last release)
# before what it has queued is estimated without waiting for more.
READER_END_S = 2.0


def _twist(estimator: object) -> tuple[np.ndarray, np.ndarray] | None:
    """The EKF's body twist (v_x mm/s, v_y mm/s, omega rad/s) and its covariance; None for
    a method without one."""
    if not isinstance(estimator, EkfOdometry):
        return None
    return estimator.x[S.twist].copy(), estimator.P[S.twist, S.twist].copy()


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
        row["cov"] = [float(f"{v:.6g}") for v in cov[POSE_COV_UPPER]]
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
        """Build an estimator and run it through :func:`warm_up_estimator`, once: its first
        import (scipy) takes seconds on a small computer (measured on the QEMU rig: ~25 s),
        and numba loads (or compiles) its kernels on their first call (on the rig, the
        first 4 s of motion queued behind it). Call it before the mice are opened, so that
        no report waits for it; :meth:`run` does it otherwise."""
        if self._warm:
            return
        warm_up_estimator(self.params, self.method, self.gate, self.self_calibration)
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
        # the recording stays open until the last drained frame is estimated (see _drain)
        holding = [r for r in self.recorders if hasattr(r, "hold")]
        for recorder in holding:
            recorder.hold()  # type: ignore[attr-defined]
        reader.start()
        try:
            self.warm_up()  # if the caller did not, while the reader already queues
            ended = False
            while not ended and not self._stop.is_set():
                if duration_s is not None and time.monotonic() - started >= duration_s:
                    break
                frames, ended = self._next_frames(timeout)
                estimator, next_pose = self._estimate(frames, estimator, tum, next_pose)
                next_status = self._write_status(next_status, cpu0, wall0)
            if not ended:
                estimator, next_pose = self._drain(reader, estimator, tum, next_pose)
            if self._reader_error is not None:
                raise self._reader_error
        finally:
            self.stop()
            reader.join(timeout=READER_END_S)
            for recorder in holding:
                recorder.release()  # type: ignore[attr-defined]
        return self.status

    def _estimate(self, frames: list[Frame], estimator: object | None, tum: IO[str] | None,
                  next_pose: float) -> tuple[object | None, float]:  # fmt: skip
        """Each frame through the estimator (built on the first) and out; returns the
        estimator and when the next pose line is due."""
        for frame in frames:
            if estimator is None:
                estimator = make_estimator(
                    self.method,
                    self.params,
                    gate=self.gate,
                    self_calibration=self.self_calibration,
                    start_time_s=frame.t_start_s,
                )
            step = estimator.update(frame)  # type: ignore[attr-defined]
            next_pose = self._publish(frame, step, estimator, tum, next_pose)
        return estimator, next_pose

    def _drain(self, reader: threading.Thread, estimator: object | None, tum: IO[str] | None,
               next_pose: float) -> tuple[object | None, float]:  # fmt: skip
        """After a stop (a signal, the duration): what the reader has read, which the
        recording holds, estimated to its end and the framer's last frames with it, as a
        replay of the recording ends; the reader is given ``READER_END_S`` to end."""
        self.stop()
        reader.join(timeout=READER_END_S)
        while True:
            try:
                item = self._queue.get_nowait()
            except queue.Empty:  # the reader did not end in time: what came, and the end
                item = _END
            frames, ended = self._frames_of(item)
            estimator, next_pose = self._estimate(frames, estimator, tum, next_pose)
            if ended:
                return estimator, next_pose

    def _next_frames(self, timeout: float) -> tuple[list[Frame], bool]:
        """The frames the next queued item closes, or that the clock closes when none
        comes within ``timeout``; and whether the source has ended."""
        try:
            item = self._queue.get(timeout=timeout)
        except queue.Empty:
            # A source with watermarks moves time itself (in order with its reports);
            # for one without, the clock, less a margin for reports still in transit.
            if self._watermarks:
                return [], False
            return list(self.framer.flush(self._clock() - CLOCK_FLUSH_MARGIN_S)), False
        return self._frames_of(item)

    def _frames_of(self, item: object) -> tuple[list[Frame], bool]:
        """The frames a queued item closes (all that are left, for the end), and whether it
        was the end."""
        if item is _END:
            return list(self.framer.flush(self.framer.now_s, final=True)), True
        self._note(item)
        return list(self.framer.push(item)), False

    def _publish(self, frame: Frame, step: StepResult, estimator: object,
                 tum: IO[str] | None, next_pose: float) -> float:  # fmt: skip
        """One step to the status, the recorders, the TUM file, the pose stream (at its
        rate: returns when the next pose is due) and ``on_step``."""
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
        return next_pose

    def _write_status(self, next_status: float, cpu0: float, wall0: float) -> float:
        """The status line when it is due; returns when the next one is."""
        now = time.monotonic()
        if self.status_out is not None and now >= next_status:
            cpu = (time.process_time() - cpu0) / max(now - wall0, 1e-9)
            self.status_out.write(self.status_line(now - wall0, cpu) + "\n")
            self.status_out.flush()
            next_status = now + self.status_interval_s
        return next_status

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


def warm_up_estimator(params: RobotParams, method: Method, gate: Gate | None,
                      self_calibration: bool = True) -> None:  # fmt: skip
    """Every kernel a drive calls, loaded or compiled: an estimator of ``method`` through a
    frame at rest, a second of a straight run (the step detector closes its first chunk
    after half a second) and a spurious reading of sensor 1 (the gate's alarm path, a
    kernel of its own). The estimator is dropped."""
    period = params.estimator.frame_period_s
    estimator = make_estimator(method, params, gate=gate, self_calibration=self_calibration)
    present = np.ones(N_SENSORS, bool)
    estimator.update(Frame(0.0, period, np.zeros((N_SENSORS, 2)), present))
    counts = predicted_counts(
        Geometry.from_params(params), np.array([200.0, 0.0, 0.0]), period
    ).reshape(N_SENSORS, 2)
    steps = int(round(1.0 / period)) + 2
    for k in range(1, steps):
        estimator.update(Frame(k * period, (k + 1) * period, counts, present))
    bad = counts.copy()
    bad[0] += (400.0, -400.0)
    estimator.update(Frame(steps * period, (steps + 1) * period, bad, present))

r"""The plausibility screen: counts no sensor under this robot can have made.

A sensor's own displacement in a frame is its counts times its resolutions,
:math:`|d_i| = |(c_{x,i} r_{x,i},\ c_{y,i} r_{y,i})|` mm (the resolutions' lengths need
neither the sensor's orientation nor the sign of its y axis). When it exceeds
``max_sensor_speed_mm_s`` times the frame's interval, the sensor read what the robot
cannot do (an ADNS-3080 tracks up to about 1 m/s; a glitching link or a corrupt file gives
thousands of m/s), and every method takes the frame without it: the screen marks the
sensor absent with zero counts, which each method already meets as an unplugged sensor
(the EKF updates with the others; the thesis method rebuilds it from the other two; lsq
solves with four counts). When no sensor is left, the frame is coasted: the EKF predicts
only, the thesis method and lsq hold the pose. A sensor speed bounds the turn rate as
well: a robot spinning on the spot at :math:`\omega` moves a sensor on radius
:math:`R_a` at :math:`\omega R_a`.

The test is :func:`screen_rows`, one function for the per-frame path (one row) and the
batch path (a chunk of rows), compiled with numba where it is installed: both paths take
the same decision to the bit. :class:`PlausibilityScreen` applies it, rewrites the
frames, marks the frames' gate records (:attr:`Decision.IMPLAUSIBLE`, ``detail``:
``implausible`` the sensors left out, ``gate_decision`` what the gate decided on the
others) and counts.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import replace
from typing import NamedTuple

import numpy as np
from trimouse.estimator.method_types import Decision, GateRecord, StepResult
from trimouse.estimator.params import RobotParams
from trimouse.estimator.records import N_SENSORS, Frame, FrameBatch
from trimouse.estimator.step_batch import StepBatch


def _screen_rows(
    counts: np.ndarray,
    dt_s: np.ndarray,
    mm_per_count: np.ndarray,
    max_speed_mm_s: float,
    bad: np.ndarray,
) -> int:
    """Mark ``bad[j, i]`` where sensor i's displacement in frame j exceeds the limit.

    ``counts`` (N, 6) raw counts, sensor by sensor (x, y); ``dt_s`` (N,) the frames'
    intervals; ``mm_per_count`` (6,) the resolutions in the same order; ``bad`` (N, 3)
    bool, written. Returns the number of frames with a sensor marked.
    """
    frames_marked = 0
    for j in range(counts.shape[0]):
        limit_mm = max_speed_mm_s * dt_s[j]
        limit2 = limit_mm * limit_mm
        marked = False
        for i in range(N_SENSORS):
            dx = counts[j, 2 * i] * mm_per_count[2 * i]
            dy = counts[j, 2 * i + 1] * mm_per_count[2 * i + 1]
            # not (d <= limit): counts that are not finite are implausible too
            over = not (dx * dx + dy * dy <= limit2)
            bad[j, i] = over
            marked = marked or over
        if marked:
            frames_marked += 1
    return frames_marked


try:  # compiled, so that the batch path screens a chunk in one call
    from numba import njit

    screen_rows = njit(cache=True, nogil=True)(_screen_rows)
except ImportError:  # pragma: no cover - numba missing: the same function, interpreted
    screen_rows = _screen_rows


class Screened(NamedTuple):
    """A frame's sensors found implausible (``bad`` (3,) bool) and the frame without them."""

    frame: Frame
    bad: np.ndarray


class PlausibilityScreen:
    """Applies :func:`screen_rows` to frames and counts what it left out.

    ``frames``: frames with a sensor left out; ``by_sensor`` (3,): per sensor;
    ``coasted``: frames with no plausible sensor left.
    """

    def __init__(self, params: RobotParams) -> None:
        self.max_speed_mm_s = float(params.estimator.max_sensor_speed_mm_s)
        self._mm_per_count = np.ascontiguousarray(params.resolutions_mm(), dtype=float).reshape(
            2 * N_SENSORS
        )
        self.frames = 0
        self.by_sensor = np.zeros(N_SENSORS, dtype=np.int64)
        self.coasted = 0
        self._dt1 = np.zeros(1)
        self._bad1 = np.zeros((1, N_SENSORS), dtype=bool)

    # ------------------------------------------------------------------ per frame
    def frame(self, frame: Frame) -> Screened | None:
        """The frame without its implausible sensors, or None when every sensor is
        plausible (the frame is then used as it is)."""
        counts = np.asarray(frame.counts, dtype=float).reshape(1, 2 * N_SENSORS)
        if not np.count_nonzero(counts):  # standing: nothing to screen (most frames, live)
            return None
        self._dt1[0] = frame.t_end_s - frame.t_start_s
        if not screen_rows(counts, self._dt1, self._mm_per_count, self.max_speed_mm_s, self._bad1):
            return None
        bad = self._bad1[0].copy()
        present = np.asarray(frame.present, dtype=bool)
        drop = self._dropped(bad[None, :], present[None, :])[0]
        kept = np.where(np.repeat(drop, 2), 0.0, counts[0]).reshape(N_SENSORS, 2)
        return Screened(replace(frame, counts=kept, present=present & ~drop), bad)

    def update(self, frame: Frame, update: Callable[[Frame], StepResult]) -> StepResult:
        """``update`` (an estimator's own frame step) on ``frame`` screened, its record
        marked when a sensor was left out: what every method's ``update`` does."""
        screened = self.frame(frame)
        if screened is None:
            return update(frame)
        return self.mark(update(screened.frame), screened.bad)

    def mark(self, step: StepResult, bad: np.ndarray) -> StepResult:
        """``step`` with its gate record saying which sensors were implausible."""
        rec = step.gate
        if rec is None:
            return step
        sensors = [i + 1 for i in range(N_SENSORS) if bad[i]]
        detail = dict(rec.detail)
        detail["implausible"] = sensors
        detail["gate_decision"] = rec.decision.value
        marked = GateRecord(
            rec.t_s,
            rec.gate,
            rec.statistic,
            rec.threshold,
            Decision.IMPLAUSIBLE,
            sensors[0] if len(sensors) == 1 else None,
            detail,
        )
        return step._replace(gate=marked)

    # ------------------------------------------------------------------ batches
    def batch(self, frames: FrameBatch) -> tuple[FrameBatch, np.ndarray | None]:
        """The frames without their implausible sensors, and the (N, 3) mask of those
        (None, and the frames unchanged, when there are none)."""
        n = len(frames)
        counts = np.ascontiguousarray(frames.counts, dtype=float)
        dt = np.ascontiguousarray(frames.t_end_s - frames.t_start_s, dtype=float)
        bad = np.zeros((n, N_SENSORS), dtype=bool)
        if not screen_rows(counts, dt, self._mm_per_count, self.max_speed_mm_s, bad):
            return frames, None
        present = np.asarray(frames.present, dtype=bool)
        drop = self._dropped(bad, present)
        kept = np.where(np.repeat(drop, 2, axis=1), 0.0, counts)
        return replace(frames, counts=kept, present=present & ~drop), bad

    def mark_batch(self, steps: StepBatch, bad: np.ndarray | None) -> None:
        """Mark the rows of ``steps`` whose frames had implausible sensors, in place."""
        if bad is None or steps.gate is None:
            return
        for j in np.flatnonzero(bad.any(axis=1)).tolist():
            steps.set_row(j, self.mark(steps.step(j), bad[j]))

    def _dropped(self, bad: np.ndarray, present: np.ndarray) -> np.ndarray:
        """The sensors (N, 3) the frames are taken without, counted: the implausible ones,
        and in a frame that keeps fewer than two sensors, every sensor (the frame is
        coasted). No parity relation checks a lone sensor, and one that passed the limit
        beside two that did not is seldom clean: a report that was part corrupt reads
        a fraction of the corruption."""
        rows = bad.any(axis=1)
        coast = rows & (np.count_nonzero(present & ~bad, axis=1) < 2)
        self.frames += int(np.count_nonzero(rows))
        self.by_sensor += bad.sum(axis=0)
        self.coasted += int(np.count_nonzero(coast))
        return bad | (coast[:, None] & present)

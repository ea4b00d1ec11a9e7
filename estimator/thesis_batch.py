"""The thesis method's batch path: a :class:`estimator.records.FrameBatch` in compiled
calls (estimator._thesis_kernel), the frames it leaves (an absent sensor, a fault the
distance test must name) finished by :meth:`ThesisOdometry.update`. Every row is what
``update`` gives for its frame."""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np
from trimouse.estimator.method_types import Decision, Gate
from trimouse.estimator.records import N_SENSORS, FrameBatch
from trimouse.estimator.step_batch import DECISION_CODE, StepBatch, run_frame_by_frame

try:
    from trimouse.estimator import _thesis_kernel as _tk
except ImportError:  # pragma: no cover - numba missing
    _tk = None

if TYPE_CHECKING:
    from trimouse.estimator.thesis import ThesisOdometry


def update_batch(odo: ThesisOdometry, frames: FrameBatch, gate_name: str) -> StepBatch:
    """``frames`` through ``odo`` (module docstring)."""
    if _tk is None:
        return run_frame_by_frame(odo._update, frames)
    n = len(frames)
    gated = odo.gate is Gate.DISTANCE
    out = StepBatch.empty(n, gate_name if gated else None, has_cov=False)
    out.distance_change_mm = np.full((n, N_SENSORS), math.nan) if gated else None
    changes = out.distance_change_mm if gated else np.zeros((n, N_SENSORS))
    geo = np.array(
        [
            [
                odo._px[i], odo._py[i], odo._delta[i], odo._cos_a[i], odo._sin_a[i],
                odo._rx[i], odo._ry[i], odo._ysign[i], odo.distances_mm[i],
            ]
            for i in range(N_SENSORS)
        ]
    )  # fmt: skip
    counts = np.ascontiguousarray(frames.counts, dtype=float)
    present = np.ascontiguousarray(frames.present, dtype=bool)
    t_end = np.ascontiguousarray(frames.t_end_s, dtype=float)
    body_axes = odo.resolution_axes.value == "body"
    pose = np.empty(4)
    out.threshold[:] = odo.distance_tolerance_mm
    j = 0
    while j < n:
        pose[:] = (odo._x_mm, odo._y_mm, odo._varphi_rad, odo._t_s)
        j, event = _tk.run_frames(
            j, n, t_end, counts, present, geo, body_axes, gated, odo.distance_tolerance_mm,
            pose, DECISION_CODE[Decision.IDLE], DECISION_CODE[Decision.ACCEPT],
            out.t_s, out.pose, out.statistic, changes, out.decision,
        )  # fmt: skip
        odo._x_mm, odo._y_mm, odo._varphi_rad, odo._t_s = (float(v) for v in pose)
        if event == _tk.EV_DONE:
            break
        out.set_row(j, odo._update(frames.frame(j)))
        rec = out.records.get(j)
        if gated and rec is not None:
            changes[j] = rec.detail.get("distance_change_mm", (math.nan,) * N_SENSORS)
        j += 1
    return out

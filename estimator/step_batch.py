"""What a batch of frames gave, as columns: the replay's batch path.

An estimator with an ``update_batch(frames)`` method (the EKF, the thesis method) steps
through a :class:`estimator.records.FrameBatch` in compiled calls and fills a
:class:`StepBatch`; :func:`run_batch` falls back to ``update`` frame by frame for any
other. Row j is what ``update(frames.frame(j))`` returns, to the last bit where the
compiled code does the same arithmetic (``tests/test_columnar.py``): the poses, their
covariance, the gate's statistic, threshold, decision and sensor; the rows whose gate
record says more than those (a Python frame's details) keep that record whole.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from dataclasses import dataclass, field

import numpy as np
from trimouse.estimator.method_types import Decision, FrameEstimator, GateRecord, StepResult
from trimouse.estimator.records import Frame, FrameBatch, PoseSample

DECISIONS = tuple(Decision)
# what a moving row's record details (StepBatch.accept_detail)
ACCEPT_NIS, ACCEPT_PLAIN = "nis", "plain"
DECISION_CODE = {d: i for i, d in enumerate(DECISIONS)}
NO_SENSOR = 0
# the decisions of a moving frame: their rows' records detail the NIS (with accept_detail
# ACCEPT_NIS), or, accepted, the distance gate's changes or nothing
MEASURED = (Decision.ACCEPT, Decision.ISOLATE, Decision.COAST)


@dataclass
class StepBatch:
    """Rows of step results. ``pose`` (N, 3) x_mm, y_mm, phi_rad; ``cov`` (N, 3, 3), NaN
    where the method gives none;
    gate columns (when ``gate`` names one): ``statistic``, ``threshold``, ``decision``
    (codes into :data:`DECISIONS`), ``sensor`` (0 for none); ``nis`` (NaN where none);
    ``health_ok``; ``calibration`` (N, 9) where ``has_calibration``; ``records``: row ->
    the full GateRecord where it holds details beyond these columns; ``twist`` (N, 3) the
    body twist v_x mm/s, v_y mm/s, omega rad/s after each frame and ``twist_cov`` (N, 3, 3)
    its covariance, None where the method estimates no twist (the EKF does)."""

    t_s: np.ndarray
    pose: np.ndarray
    cov: np.ndarray
    gate: str | None
    statistic: np.ndarray
    threshold: np.ndarray
    decision: np.ndarray
    sensor: np.ndarray
    nis: np.ndarray
    health_ok: np.ndarray
    calibration: np.ndarray
    has_calibration: np.ndarray
    records: dict[int, GateRecord] = field(default_factory=dict)
    distance_change_mm: np.ndarray | None = None  # (N, 3): the distance gate's detail
    accept_detail: str = ACCEPT_NIS  # a moving row's detail: its NIS (the EKF's) or none
    twist: np.ndarray | None = None
    twist_cov: np.ndarray | None = None

    @classmethod
    def empty(cls, n: int, gate: str | None, has_cov: bool = True) -> StepBatch:
        return cls(
            np.zeros(n),
            np.zeros((n, 3)),
            np.zeros((n, 3, 3)) if has_cov else np.full((n, 3, 3), np.nan),
            gate,
            np.zeros(n),
            np.zeros(n),
            np.zeros(n, dtype=np.int8),
            np.zeros(n, dtype=np.int8),
            np.full(n, np.nan),
            np.ones(n, dtype=bool),
            np.zeros((n, 9)),
            np.zeros(n, dtype=bool),
        )

    def __len__(self) -> int:
        return int(self.t_s.shape[0])

    def set_row(self, j: int, step: StepResult) -> None:
        """Row ``j`` from a per-frame result."""
        pose = step.pose
        self.t_s[j] = pose.t_s
        self.pose[j] = (pose.x_mm, pose.y_mm, pose.phi_rad)
        if pose.covariance is not None:
            self.cov[j] = pose.covariance
        else:
            self.cov[j] = np.nan
        rec = step.gate
        if rec is not None:
            self.statistic[j] = rec.statistic
            self.threshold[j] = rec.threshold
            self.decision[j] = DECISION_CODE[rec.decision]
            self.sensor[j] = rec.sensor or NO_SENSOR
            nis = rec.detail.get("nis") if rec.detail else None
            self.nis[j] = np.nan if nis is None else float(nis)  # type: ignore[arg-type]
            self.health_ok[j] = not (rec.detail and rec.detail.get("health") == "fail")
            self.records[j] = rec
        if step.calibration is not None:
            self.calibration[j] = step.calibration
            self.has_calibration[j] = True

    def record(self, j: int) -> GateRecord | None:
        """Row ``j``'s gate record, as the per-frame path gives it."""
        if self.gate is None:
            return None
        rec = self.records.get(j)
        if rec is not None:
            return rec
        decision = DECISIONS[self.decision[j]]
        detail: dict = {}
        if decision is Decision.ACCEPT and self.distance_change_mm is not None:
            detail["distance_change_mm"] = self.distance_change_mm[j].tolist()
        elif decision in MEASURED and self.accept_detail == ACCEPT_NIS:
            detail["nis"] = float(self.nis[j])
            if not self.health_ok[j]:
                detail["health"] = "fail"
        sensor = int(self.sensor[j]) or None
        return GateRecord(
            float(self.t_s[j]),
            self.gate,
            float(self.statistic[j]),
            float(self.threshold[j]),
            decision,
            sensor,
            detail if detail else GateRecord._field_defaults["detail"],
        )

    def step(self, j: int) -> StepResult:
        """Row ``j`` as the per-frame path's :class:`StepResult`."""
        cov = None if np.isnan(self.cov[j, 0, 0]) else self.cov[j].copy()  # NaN: none known
        x, y, phi = self.pose[j]
        pose = PoseSample(float(self.t_s[j]), float(x), float(y), float(phi), cov)
        calib = self.calibration[j].copy() if self.has_calibration[j] else None
        return StepResult(pose, self.record(j), calib)

    def steps(self) -> Iterator[StepResult]:
        for j in range(len(self)):
            yield self.step(j)


def run_batch(estimator: FrameEstimator, frames: FrameBatch) -> StepBatch:
    """``frames`` through ``estimator``: its compiled batch path where it has one."""
    batch = getattr(estimator, "update_batch", None)
    if batch is not None:
        return batch(frames)
    return run_frame_by_frame(estimator.update, frames)


def run_frame_by_frame(update: Callable[[Frame], StepResult], frames: FrameBatch) -> StepBatch:
    """``frames`` through ``update``, one Frame object each (no compiled path)."""
    n = len(frames)
    steps = [update(frames.frame(j)) for j in range(n)]
    gate = next((s.gate.gate for s in steps if s.gate is not None), None)
    out = StepBatch.empty(n, gate)
    for j, step in enumerate(steps):
        out.set_row(j, step)
    return out

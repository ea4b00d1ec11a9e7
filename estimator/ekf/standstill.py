"""The EKF standing still: all-zero frames at a negligible twist hold the pose.

After ``standstill_frames`` all-zero frames in a row, with the twist predicting less than
``standstill_counts`` on every axis, the robot is standing: its twist mean is set to zero,
pose and covariance are held, and each further all-zero frame costs a comparison (a
zero-velocity assumption: counts that stay exactly zero mean no motion). The count
residual's covariance is reset to an unknown sub-count phase (1/12 per axis, as at the
start): the stop's zero-count frames pinned it far below what the mice's hidden
remainders allow, and the first count after the rest then raised false alarms.
"""

from __future__ import annotations

import numpy as np
from trimouse.estimator.config import EstimatorConfig
from trimouse.estimator.ekf.model import MeasurementModel
from trimouse.estimator.gate import DistanceGate, ParityGate
from trimouse.estimator.method_types import Decision, GateRecord, StepResult
from trimouse.estimator.noise import PHASE_UNKNOWN_COUNT2
from trimouse.estimator.records import Frame, PoseSample
from trimouse.estimator.state import S

_new_tuple = tuple.__new__
_NO_DETAIL = GateRecord._field_defaults["detail"]


class Standstill:
    """The standstill's part of :class:`estimator.ekf.EkfOdometry` (a mixin)."""

    config: EstimatorConfig
    x: np.ndarray
    P: np.ndarray
    self_calibration: bool
    ripple: bool
    _model: MeasurementModel
    _gate: ParityGate | DistanceGate | None
    _rho_idx: np.ndarray

    def _init_standstill(self) -> None:
        self._zero_run = 0
        self._standing = False
        self._held_pose: tuple | None = None

    def _twist_negligible(self, dt: float) -> bool:
        k, psi = self._model.calibration(self.x, self.self_calibration, self.ripple)
        zhat = self._model.twist_matrix(k, psi) @ self.x[S.twist] * dt
        return bool(np.abs(zhat).max() < self.config.standstill_counts)

    def _forget_phase(self, rows: np.ndarray | None = None) -> None:
        """The sub-count phase of these residual rows (all by default) becomes unknown:
        variance 1/12, uncorrelated; the mean is the caller's."""
        rr = self._rho_idx if rows is None else rows
        self.P[rr, :] = 0.0
        self.P[:, rr] = 0.0
        self.P[rr, rr] = PHASE_UNKNOWN_COUNT2

    def _idle_result(self, frame: Frame) -> StepResult:
        # Standing, the pose and its covariance are held: build them once per standstill
        # (the covariance read-only, since every frame's sample shares it). The tuples are
        # made with tuple.__new__: a NamedTuple's own __new__ costs twice as much, and a
        # standing frame is nothing but this overhead.
        held = self._held_pose
        if held is None:
            cov = self.P[S.pose, S.pose].copy()
            cov.flags.writeable = False
            held = self._held_pose = (float(self.x[0]), float(self.x[1]), float(self.x[2]), cov)
        t = frame.t_end_s
        gate = self._gate
        rec = (
            None
            if gate is None
            else _new_tuple(GateRecord, (t, gate.name, 0.0, 0.0, Decision.IDLE, None, _NO_DETAIL))
        )
        return _new_tuple(StepResult, (_new_tuple(PoseSample, (t, *held)), rec, None))

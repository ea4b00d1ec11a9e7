r"""Exact per-frame weighted least squares: the simple peer method (no motion prior).

Per frame, with the twist Jacobian :math:`H_v` (6, 3) of :mod:`estimator.kinematics`
and the count variances :math:`W^{-1} = \mathrm{diag}(\sigma^2)` of :mod:`estimator.noise`
(evaluated on the measured counts, there being no prediction),

.. math::  \hat u = (H_v^\top W H_v)^{-1} H_v^\top W z,\qquad
           \mathrm{cov}(\hat u) = (H_v^\top W H_v)^{-1}

is the displacement :math:`u = (v_x, v_y, \omega)T`, and the pose moves by
:math:`\exp(\hat u)`; its covariance is propagated with the same Jacobians as the EKF's.
The parity gate (the same object as the EKF's, with :math:`\Sigma = R`) leaves a sensor
out (4 counts, 3 unknowns) or coasts: the previous frame's displacement is repeated.
"""

from __future__ import annotations

import math

import numpy as np

from estimator import se2
from estimator.ekf import exp_jacobian
from estimator.gate import DistanceGate, ParityGate
from estimator.kinematics import Geometry, twist_jacobian
from estimator.methods import Decision, Gate, GateRecord, StepResult
from estimator.noise import CountNoise
from estimator.params import RobotParams
from estimator.records import N_SENSORS, Frame, PoseSample


class LeastSquaresOdometry:
    """Per-frame weighted least squares twist, SE(2) pose (see the module docstring)."""

    def __init__(
        self, params: RobotParams, *, gate: Gate = Gate.PARITY, start_time_s: float = 0.0
    ) -> None:
        g = Geometry.from_params(params)
        self._g = g
        self._hv = twist_jacobian(g)
        self._noise = CountNoise(params.estimator)
        self._gate: ParityGate | DistanceGate | None
        if gate is Gate.PARITY:
            self._gate = ParityGate(g.positions_mm, params.estimator)
        elif gate is Gate.DISTANCE:
            self._gate = DistanceGate(g.positions_mm, params.estimator)
        else:
            self._gate = None
        self._b = (
            self._gate.matrix(g.counts_per_mm, g.orientations_rad, g.y_signs)
            if self._gate is not None
            else None
        )
        self.pose = np.zeros(3)
        self.P = np.zeros((3, 3))
        self.t_s = start_time_s
        self._last_u = np.zeros(3)
        self._last_cov = np.zeros((3, 3))

    def update(self, frame: Frame) -> StepResult:
        z = np.asarray(frame.counts, dtype=float).reshape(2 * N_SENSORS)
        dt = frame.t_end_s - frame.t_start_s
        self.t_s = frame.t_end_s
        present = np.asarray(frame.present, dtype=bool)
        rec = None
        if not z.any():
            if self._gate is not None:
                rec = GateRecord(frame.t_end_s, self._gate.name, 0.0, 0.0, Decision.IDLE)
            self._last_u = np.zeros(3)
            self._last_cov = np.zeros((3, 3))
            return StepResult(self._sample(frame.t_end_s), rec)
        var = self._noise.variance(z, z, None, dt)
        use = present
        outcome = None
        if self._gate is not None:
            outcome = self._gate.test(self._b, z, np.diag(var), present)
            use = outcome.use
        rows = np.repeat(use, 2)
        if rows.sum() >= 4:
            h = self._hv[rows]
            w = 1.0 / var[rows]
            info = h.T @ (h * w[:, None])
            cov = np.linalg.inv(info)
            u = cov @ (h.T @ (w * z[rows]))
            self._last_u, self._last_cov = u, cov
        else:  # coast: repeat the last displacement, with its covariance
            u, cov = self._last_u, self._last_cov
        self._move(u, cov)
        if outcome is not None:
            rec = outcome.record(frame.t_end_s, self._gate.name)  # type: ignore[union-attr]
        return StepResult(self._sample(frame.t_end_s), rec)

    def _move(self, u: np.ndarray, cov: np.ndarray) -> None:
        inc = se2.exp(u)
        phi = float(self.pose[2])
        c, s = math.cos(phi), math.sin(phi)
        dx, dy = float(inc[0]), float(inc[1])
        fp = np.array([[1.0, 0.0, -s * dx - c * dy], [0.0, 1.0, c * dx - s * dy], [0.0, 0.0, 1.0]])
        rot = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
        fu = rot @ exp_jacobian(u)
        self.P = fp @ self.P @ fp.T + fu @ cov @ fu.T
        self.pose = se2.compose(self.pose, inc)

    def _sample(self, t_s: float) -> PoseSample:
        return PoseSample(
            t_s, float(self.pose[0]), float(self.pose[1]), float(self.pose[2]), self.P.copy()
        )

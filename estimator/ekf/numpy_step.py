"""The EKF's frame on numpy: the counts' prediction, the pose step, an extra measurement.

Steps 1b and 4 of a frame (:mod:`estimator.ekf.filter`); the process noise is
:mod:`estimator.ekf.motion_prior`'s, steps 2-3 :mod:`estimator.ekf.gate_update`'s. The
filterpy backend takes the same steps through its own predictions
(:mod:`estimator.ekf.filterpy_reference`).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from trimouse.estimator import se2
from trimouse.estimator.config import EstimatorConfig
from trimouse.estimator.ekf.model import MeasurementModel
from trimouse.estimator.method_types import StepResult
from trimouse.estimator.noise import CountNoise
from trimouse.estimator.records import N_SENSORS, Frame
from trimouse.estimator.state import S


class NumpyStep:
    """The numpy path's part of :class:`estimator.ekf.EkfOdometry` (a mixin)."""

    n: int
    x: np.ndarray
    P: np.ndarray
    self_calibration: bool
    ripple: bool
    config: EstimatorConfig
    _model: MeasurementModel
    _noise: CountNoise
    _lin_twist: np.ndarray
    _kf: Any
    _rho_idx: np.ndarray
    _r_buf: np.ndarray
    _prev_zhat_rate: np.ndarray | None

    def _step(self, frame: Frame, z: np.ndarray, dt: float, predicted: bool = False) -> StepResult:
        """A frame on the numpy (or filterpy) path; ``predicted``: the kernel did step 1."""
        model = self._model
        if not predicted:
            self._process_noise(dt)
        k, psi = model.calibration(self.x, self.self_calibration, self.ripple)
        hv = model.twist_matrix(k, psi)
        if predicted:
            r = self._r_buf.copy()
        else:
            r = self._integrate_counts(z, dt, k, hv, frame.report_interval_s)
        return self._gate_update(frame, z, dt, k, psi, hv, r)

    def _linearisation_counts(self, hv: np.ndarray, dt: float, zhat: np.ndarray) -> np.ndarray:
        """The counts predicted at the calibration Jacobian's linearisation point: the twist
        smoothed over ``calib_linearisation_s`` with its trend (``_lin_twist``: level, then
        trend per second; this frame's prior included), so that it does not lag a steady
        acceleration; or the frame's own prediction ``zhat`` when that is 0."""
        lin = self._lin_twist
        tau = self.config.calib_linearisation_s
        if tau <= 0.0 or dt <= 0.0:
            lin[:3] = self.x[S.twist]
            lin[3:] = 0.0
            return zhat
        lam = math.exp(-dt / tau)
        prev = lin[:3].copy()
        level = lam * (prev + lin[3:] * dt) + (1.0 - lam) * self.x[S.twist]
        lin[3:] = lam * lin[3:] + (1.0 - lam) * (level - prev) / dt
        lin[:3] = level
        return hv @ lin[:3] * dt

    def _integrate_counts(
        self,
        z: np.ndarray,
        dt: float,
        k: np.ndarray,
        hv: np.ndarray,
        interval_s: np.ndarray | None,
    ) -> np.ndarray:
        """Step 1b: the count residual integrates the frame's predicted counts, rho += H_v v
        T, with their process noise; returns the counts' (edge) variance R."""
        model = self._model
        x = self.x
        zhat_rate = hv @ x[S.twist]
        zhat = zhat_rate * dt
        g = np.zeros((2 * N_SENSORS, S.motion.stop - S.motion.start))
        g[:, : S.twist.stop - S.twist.start] = hv * dt
        zlin = self._linearisation_counts(hv, dt, zhat)
        if self.self_calibration:
            g[:, S.calib.start - S.motion.start : S.calib.stop - S.motion.start] = (
                model.calib_jacobian(zlin, k)
            )
        if self.ripple:
            g[:, S.ripple.start - S.motion.start :] = model.ripple_jacobian(zhat)
        dz = None
        if self._prev_zhat_rate is not None:
            dz = (zhat_rate - self._prev_zhat_rate) * dt
        q_rho = self._noise.process_variance(zhat)
        r = self._noise.quantisation_variance(zhat, z, dt, interval_s, dz, q_rho)
        if self._kf is None:
            p = self.P
            m, rr_ = S.motion, S.residual
            p[rr_] += g @ p[m]
            p[:, rr_] += p[:, m] @ g.T
            p[self._rho_idx, self._rho_idx] += q_rho
            x[rr_] += zhat
        else:
            self._integrate_counts_filterpy(g, q_rho, zhat)
        return r

    def _joseph(self, h: np.ndarray, r: np.ndarray, y: np.ndarray, s: np.ndarray) -> None:
        k = self.P @ h.T @ np.linalg.inv(s)
        self.x = self.x + k @ y
        a = np.eye(self.n) - k @ h
        p = a @ self.P @ a.T + k @ r @ k.T
        self.P = 0.5 * (p + p.T)

    def _propagate_pose(self, dt: float) -> None:
        """Step 4: pose (+)= exp(u), u = twist T e^{-(a_mean + h_mean)}, with P <- F P F^T.

        The counts see the robot's motion at the common scale of the resolutions (their
        mean log ratio, which the given parameters fix no better than they are known) and
        of the floor's ripple (its mean over the sensors); neither can be told from the
        speed, so the twist state is the motion at that scale and the pose takes it off
        here: the common scale enters the pose, and its covariance, but no count.
        """
        new_pose, fp, ft, fc = self._pose_step(dt)
        if self._kf is None:
            p = self.P
            g = fp @ p[S.pose] + ft @ p[S.twist] + fc @ p
            p[S.pose] = g
            col = p[:, S.pose] @ fp.T + p[:, S.twist] @ ft.T + p @ fc.T
            p[:, S.pose] = col
            self.P = 0.5 * (p + p.T)
            self.x[S.pose] = new_pose
        else:
            self._predict_pose_filterpy(new_pose, fp, ft, fc)

    def _pose_step(self, dt: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(the new pose (3,), d pose / d pose, d pose / d twist (3, 3), d pose / d state
        (3, S.dim) through the common scale and the ripple)."""
        x = self.x
        common = float(x[S.scale])
        if self.ripple:
            common += float(np.mean(x[S.ripple]))
        scale = math.exp(-common)
        u = x[S.twist] * (dt * scale)
        inc = se2.exp(u)
        phi = float(x[S.heading])
        c, s = math.cos(phi), math.sin(phi)
        dx, dy = float(inc[0]), float(inc[1])
        fp, fu = se2.compose_jacobians(phi, inc, u)
        ft = fu * (dt * scale)
        dscale = -(fu @ u)  # d pose / d(common log scale)
        fc = np.zeros((3, self.n))  # d pose / d(scale, ripple)
        fc[:, S.scale] = dscale
        if self.ripple:
            fc[:, S.ripple] = dscale[:, None] / N_SENSORS
        new_pose = np.array([x[0] + c * dx - s * dy, x[1] + s * dx + c * dy, phi + float(inc[2])])
        return new_pose, fp, ft, fc

"""The EKF's measurement model: the counts a state predicts, and their Jacobians."""

from __future__ import annotations

import numpy as np
from trimouse.estimator.kinematics import Geometry, twist_matrix
from trimouse.estimator.params import RobotParams
from trimouse.estimator.records import N_SENSORS
from trimouse.estimator.state import S

_N_CALIB = S.dim_calib


class MeasurementModel:
    """The measurement model for one configuration: pure functions of the state."""

    def __init__(self, params: RobotParams) -> None:
        g = Geometry.from_params(params)
        self.positions = g.positions_mm
        self.k0 = g.counts_per_mm
        self.psi0 = g.orientations_rad
        self.signs = g.y_signs
        # A_i = [I | J p_i] rows for the twist; J p = (-p_y, p_x)
        self.jp = np.stack([-self.positions[:, 1], self.positions[:, 0]], axis=1)
        self.mean_radius_mm = float(np.mean(np.hypot(*self.positions.T)))

    def calibration(
        self, x: np.ndarray, self_cal: bool, ripple: bool = False
    ) -> tuple[np.ndarray, np.ndarray]:
        """(counts_per_mm (3, 2), orientations_rad (3,)) at the state: the calibration
        states when ``self_cal``, times the floor ripple's scale when ``ripple``."""
        if not self_cal and not ripple:
            return self.k0, self.psi0
        c = x[S.calib].reshape(N_SENSORS, 3) if self_cal else np.zeros((N_SENSORS, 3))
        log_k = c[:, :2]
        if ripple:  # about its mean: a common scale is the speed's (_propagate_pose)
            h = x[S.ripple]
            log_k = log_k + (h - h.mean())[:, None]
        return self.k0 * np.exp(log_k), self.psi0 + c[:, 2]

    def sensor_travel_mm(self, twist: np.ndarray, dt: float) -> np.ndarray:
        """Each sensor point's travel over a frame at ``twist`` (3,), mm: |v + omega J p| T."""
        u = twist[:2][None, :] + twist[2] * self.jp
        return np.hypot(u[:, 0], u[:, 1]) * dt

    @staticmethod
    def ripple_jacobian(zhat: np.ndarray) -> np.ndarray:
        """dz/dh (6, 3): the ripple about its mean scales both axes of its sensor,
        dz_i/dh_j = z_i (delta_ij - 1/3)."""
        hr = np.repeat(zhat[:, None] * (-1.0 / N_SENSORS), N_SENSORS, axis=1)
        for i in range(N_SENSORS):
            hr[2 * i : 2 * i + 2, i] += zhat[2 * i : 2 * i + 2]
        return hr

    def twist_matrix(self, k: np.ndarray, psi: np.ndarray) -> np.ndarray:
        """H_v (6, 3) for counts per mm ``k`` and orientations ``psi``."""
        return twist_matrix(k, psi, self.signs, self.jp)

    def calib_jacobian(self, zhat: np.ndarray, k: np.ndarray) -> np.ndarray:
        """dz/d(a_x, a_y, b per sensor), shape (6, 9), from the predicted counts."""
        hc = np.zeros((2 * N_SENSORS, _N_CALIB))
        zx = zhat[0::2]
        zy = zhat[1::2]
        rows_x = np.arange(0, 6, 2)
        cols = np.arange(0, 9, 3)
        hc[rows_x, cols] = zx
        hc[rows_x + 1, cols + 1] = zy
        ratio = k[:, 0] / k[:, 1]
        hc[rows_x, cols + 2] = self.signs * ratio * zy
        hc[rows_x + 1, cols + 2] = -self.signs * zx / ratio
        return hc

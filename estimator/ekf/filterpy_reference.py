"""The EKF on filterpy: the reference the fast paths are tested against.

``backend="filterpy"`` runs the same filter on filterpy's
:class:`~filterpy.kalman.ExtendedKalmanFilter` predictions and the full-matrix Joseph
product with the same gain, and is the reference the fast paths are tested against (1e-9).
"""

from __future__ import annotations

from typing import Any

import numpy as np
from trimouse.estimator.records import N_SENSORS
from trimouse.estimator.state import S


class FilterpyReference:
    """The filterpy backend's part of :class:`estimator.ekf.EkfOdometry` (a mixin); its
    ``_kf`` is the filterpy filter, None on the other backends."""

    n: int
    x: np.ndarray
    P: np.ndarray
    _kf: Any
    _tw_idx: np.ndarray
    _rho_idx: np.ndarray
    _rip_idx: np.ndarray

    def _process_noise_filterpy(
        self,
        qtw: np.ndarray,
        qc: np.ndarray | None,
        decay: np.ndarray | None,
        q_rip: np.ndarray | None,
    ) -> None:
        n = self.n
        f = np.eye(n)
        q = np.zeros((n, n))
        q[self._tw_idx, self._tw_idx] = qtw
        if qc is not None:
            q[S.calib, S.calib] = qc
        if decay is not None:
            f[self._rip_idx, self._rip_idx] = decay
            q[self._rip_idx, self._rip_idx] = q_rip
        kf = self._kf
        kf.x, kf.P = self.x, self.P
        kf.F, kf.Q, kf.fx = f, q, None
        kf.predict()
        self.x, self.P = kf.x, kf.P

    def _integrate_counts_filterpy(
        self, g: np.ndarray, q_rho: np.ndarray, zhat: np.ndarray
    ) -> None:
        n = self.n
        f = np.eye(n)
        f[S.residual, S.motion] = g
        q = np.zeros((n, n))
        q[self._rho_idx, self._rho_idx] = q_rho
        kf = self._kf
        kf.x, kf.P = self.x, self.P
        kf.F, kf.Q = f, q
        kf.fx = lambda xx: _shift(xx, S.residual, zhat)
        kf.predict()
        self.x, self.P = kf.x, kf.P

    def _predict_pose_filterpy(
        self, new_pose: np.ndarray, fp: np.ndarray, ft: np.ndarray, fc: np.ndarray
    ) -> None:
        """The pose step with F = d(pose, twist, scale, ripple) as filterpy's prediction."""
        f = np.eye(self.n)
        f[S.pose, S.pose] = fp
        f[S.pose, S.twist] = ft
        f[S.pose, S.calib.start :] += fc[:, S.calib.start :]
        kf = self._kf
        kf.x, kf.P = self.x, self.P
        kf.F = f
        kf.Q = np.zeros((self.n, self.n))
        kf.fx = lambda xx: _with_pose(xx, new_pose)
        kf.predict()
        self.x = kf.x
        self.P = 0.5 * (kf.P + kf.P.T)

    def _joseph_full(self, kg: np.ndarray, idx: np.ndarray, rr: np.ndarray) -> np.ndarray:
        """The full Joseph product (I - KH) P (I - KH)^T + K R K^T, H selecting ``idx``."""
        hsel = np.zeros((idx.size, self.n))
        hsel[np.arange(idx.size), idx] = 1.0
        a = np.eye(self.n) - kg @ hsel
        pj = a @ self.P @ a.T + (kg * rr) @ kg.T
        return pj


def _shift(x: np.ndarray, part: slice, delta: np.ndarray) -> np.ndarray:
    out = x.copy()
    out[part] += delta
    return out


def _with_pose(x: np.ndarray, pose: np.ndarray) -> np.ndarray:
    out = x.copy()
    out[S.pose] = pose
    return out


def make_filterpy(n: int) -> Any:  # filterpy is wrapped, never exposed
    from filterpy.kalman import ExtendedKalmanFilter

    class _Ekf(ExtendedKalmanFilter):
        fx = None

        def predict_x(self, u: object = 0) -> None:
            if self.fx is None:
                self.x = self.F @ self.x
            else:
                self.x = self.fx(self.x)

    kf = _Ekf(dim_x=n, dim_z=2 * N_SENSORS)
    return kf

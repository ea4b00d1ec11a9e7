"""The EKF's health check: the state finite, the covariance positive definite.

Every update checks x and P for NaN/inf and P's diagonal for positivity, and every
``pd_check_every_frames`` updates a Cholesky factorisation; failures are counted in
:attr:`EkfOdometry.health_failures` and flagged in the frame's record
(``detail["health"]``), never repaired.
"""

from __future__ import annotations

import math

import numpy as np
from trimouse.estimator.config import EstimatorConfig
from trimouse.estimator.ekf.linalg import cholesky


class Health:
    """The health check's part of :class:`estimator.ekf.EkfOdometry` (a mixin)."""

    config: EstimatorConfig
    x: np.ndarray
    P: np.ndarray
    updates: int
    health_failures: int
    _reduce: np.ndarray

    def _health(self, cheap_ok: bool | None = None) -> bool:
        """The health check; ``cheap_ok``: its finite/diagonal part, already computed."""
        p = self.P
        if cheap_ok is None:
            ok = (
                math.isfinite(float(self.x.sum()) + float(p.sum()))
                and float(p.diagonal().min()) >= 0
            )
        else:
            ok = cheap_ok
        if ok and self.updates % self.config.pd_check_every_frames == 0:
            try:
                # PD up to the exactly-zero rows (pose at the start): add nothing, test the
                # strictly positive part.
                pr = self._reduce @ p @ self._reduce.T
                d = pr.diagonal() > 0.0
                cholesky(pr if d.all() else pr[np.ix_(d, d)])
            except np.linalg.LinAlgError:
                ok = False
        if not ok:
            self.health_failures += 1
        return ok

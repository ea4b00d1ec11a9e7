"""numba kernels every batch path shares: a frame's motion test and its output row."""

from __future__ import annotations

from trimouse.estimator._jit import CACHE, njit
from trimouse.estimator._kernel_layout import N_AXES, N_POSE


@njit(cache=CACHE)
def has_motion(z):
    """Any of a frame's six counts nonzero (the batch kernels' standing test)."""
    for i in range(N_AXES):
        if z[i] != 0.0:
            return True
    return False


@njit(cache=CACHE)
def pose_row(j, t, x, p, start, o_t, o_pose, o_cov):
    """Row ``j`` of a batch's output: the time, the pose (x_mm, y_mm, phi_rad) at
    ``x[start:]`` and its covariance from ``p[start:, start:]``."""
    o_t[j] = t
    for a in range(N_POSE):
        o_pose[j, a] = x[start + a]
        for b in range(N_POSE):
            o_cov[j, a, b] = p[start + a, start + b]

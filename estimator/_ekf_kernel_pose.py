"""numba kernel of the EKF's pose propagation (``EkfOdometry._propagate_pose``): the pose
moves on by the posterior twist over the frame, scaled by the common log scale and the
floor ripple's mean, and the covariance with it."""

from __future__ import annotations

import math

import numpy as np
from trimouse.estimator._ekf_kernel_model import ripple_mean
from trimouse.estimator._jit import CACHE, njit
from trimouse.estimator._kernel_layout import (
    HEADING,
    N_POSE,
    N_RIPPLE,
    OMEGA,
    POSE,
    RIPPLE,
    SCALE,
    TWIST,
    VX,
    VY,
    X,
    Y,
)
from trimouse.estimator._se2_kernels import se2_step

# The pose, the twist and the ripple (one per sensor) have three entries each: the rows'
# and columns' sums run over the three together, in the numpy path's order.


@njit(cache=CACHE)
def _carry_rows(p, fp, ft, ds, fr):
    """P[pose, :] = fp P[pose, :] + ft P[twist, :] + ds (P[scale, :] + fr sum P[ripple, :])."""
    n = p.shape[0]
    g = np.empty((N_POSE, n))
    for i in range(N_POSE):
        for j in range(n):
            v = ds[i] * p[SCALE, j]
            for k in range(N_POSE):
                v += (
                    fp[i, k] * p[POSE + k, j]
                    + ft[i, k] * p[TWIST + k, j]
                    + ds[i] * fr * p[RIPPLE + k, j]
                )
            g[i, j] = v
    for i in range(N_POSE):
        for j in range(n):
            p[POSE + i, j] = g[i, j]


@njit(cache=CACHE)
def _carry_columns(p, fp, ft, ds, fr, symmetric_rest):
    """P[:, pose] likewise from the right (with the new rows), then P symmetrised: only
    its pose rows and columns when the rest is symmetric already (``symmetric_rest``:
    the frame's update wrote every other entry as the mean of itself and its mirror, so
    the full symmetrisation would give the same matrix)."""
    n = p.shape[0]
    col = np.empty((n, N_POSE))
    for i in range(n):
        for j in range(N_POSE):
            v = p[i, SCALE] * ds[j]
            for k in range(N_POSE):
                v += (
                    p[i, POSE + k] * fp[j, k]
                    + p[i, TWIST + k] * ft[j, k]
                    + fr * p[i, RIPPLE + k] * ds[j]
                )
            col[i, j] = v
    for i in range(n):
        for j in range(N_POSE):
            p[i, POSE + j] = col[i, j]
    if symmetric_rest:
        for i in range(POSE, POSE + N_POSE):
            for j in range(n):  # a pair of two pose entries twice: the mean is kept then
                v = 0.5 * (p[i, j] + p[j, i])
                p[i, j] = v
                p[j, i] = v
        return
    for i in range(n):
        for j in range(i + 1, n):
            v = 0.5 * (p[i, j] + p[j, i])
            p[i, j] = v
            p[j, i] = v


@njit(cache=CACHE)
def propagate_pose(x, p, dt, rip_on, symmetric_rest):
    """Pose <- pose (+) exp(twist dt e^{-(g + h_mean)}), P <- F P F^T, symmetrised
    (``symmetric_rest``: see :func:`_carry_columns`)."""
    common = x[SCALE]
    if rip_on:
        common += ripple_mean(x)
    scale = math.exp(-common)
    ux, uy, th = x[VX] * dt * scale, x[VY] * dt * scale, x[OMEGA] * dt * scale
    phi = x[HEADING]
    fp = np.empty((N_POSE, N_POSE))
    fu = np.empty((N_POSE, N_POSE))  # d pose / d u
    dx, dy, c, s = se2_step(ux, uy, th, phi, fp, fu)
    ft = np.empty((N_POSE, N_POSE))  # d pose / d twist
    ds = np.zeros(N_POSE)  # d pose / d(common log scale)
    for i in range(N_POSE):
        for j in range(N_POSE):
            ft[i, j] = fu[i, j] * (dt * scale)
        ds[i] = -(fu[i, 0] * ux + fu[i, 1] * uy + fu[i, 2] * th)
    fr = 1.0 / N_RIPPLE if rip_on else 0.0  # per ripple state
    nx = x[X] + c * dx - s * dy
    ny = x[Y] + s * dx + c * dy
    _carry_rows(p, fp, ft, ds, fr)
    _carry_columns(p, fp, ft, ds, fr, symmetric_rest)
    x[X] = nx
    x[Y] = ny
    x[HEADING] = phi + th

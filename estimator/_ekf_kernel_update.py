"""numba kernels of the EKF's update on a moving frame (see :mod:`estimator._ekf_kernels`):
the innovation and its covariance, the parity relations and their moments, the gain
(the calibration's and the ripple's rows from the parity relations alone) and the Joseph
update with all six rows, the numpy path's arithmetic (``EkfOdometry._update``) up to
summation order."""

from __future__ import annotations

import math

import numpy as np
from trimouse.estimator._jit import CACHE, njit
from trimouse.estimator._kernel_layout import N_AXES, N_RESIDUAL, RESIDUAL, is_calib, is_ripple
from trimouse.estimator.records import N_SENSORS

N_RELATIONS = N_SENSORS  # parity relation j: the pair of sensors without sensor j


@njit(cache=CACHE)
def innovation_into(x, p, z, r, y, sm):
    """y = z - rho (the counts against the predicted residual) and S = P[rho, rho] + R."""
    for i in range(N_AXES):
        y[i] = z[i] - x[RESIDUAL + i]
        for j in range(N_AXES):
            sm[i, j] = p[RESIDUAL + i, RESIDUAL + j]
        sm[i, i] += r[i]


@njit(cache=CACHE)
def parity_matrix_into(k, psi, signs, dirs, b):
    """B (3, 6) into ``b`` (zeroed), estimator.gate.parity_matrix: relation j compares the
    two other sensors' counts, in mm in the body frame, along their pair's direction
    ``dirs[j]``."""
    for i in range(N_SENSORS):
        c, s = math.cos(psi[i]), math.sin(psi[i])
        ix = 1.0 / k[i, 0]
        iy = signs[i] / k[i, 1]
        m00, m01, m10, m11 = c * ix, -s * iy, s * ix, c * iy
        for j in range(N_RELATIONS):
            if i == j:
                continue
            # relation j is the pair (1, 2), (0, 2), (0, 1): its first sensor +, second -
            sg = 1.0 if i == (1 if j == 0 else 0) else -1.0
            b[j, 2 * i] = sg * (dirs[j, 0] * m00 + dirs[j, 1] * m10)
            b[j, 2 * i + 1] = sg * (dirs[j, 0] * m01 + dirs[j, 1] * m11)


@njit(cache=CACHE)
def parity_moments_into(b, y, sm, rr, cc):
    """The parity residuals r = B y into ``rr`` (zeroed) and their covariance B S B^T
    into ``cc``."""
    bs = np.zeros((N_RELATIONS, N_AXES))
    for j in range(N_RELATIONS):
        for i in range(N_AXES):
            rr[j] += b[j, i] * y[i]
            v = 0.0
            for l in range(N_AXES):
                v += b[j, l] * sm[l, i]
            bs[j, i] = v
    for j in range(N_RELATIONS):
        for i in range(N_RELATIONS):
            v = 0.0
            for l in range(N_AXES):
                v += bs[j, l] * b[i, l]
            cc[j, i] = v


@njit(cache=CACHE)
def innovation_and_parity(x, p, z, r, k, psi, signs, dirs):
    """(y, S, B, B y, B S B^T): the innovation and its covariance (:func:`innovation_into`),
    the parity matrix at the calibration ``k``, ``psi`` (:func:`parity_matrix_into`) and
    the parity relations' residuals with their covariance (:func:`parity_moments_into`)."""
    y = np.empty(N_AXES)
    sm = np.empty((N_AXES, N_AXES))
    innovation_into(x, p, z, r, y, sm)
    b = np.zeros((N_RELATIONS, N_AXES))
    parity_matrix_into(k, psi, signs, dirs, b)
    rr = np.zeros(N_RELATIONS)
    cc = np.zeros((N_RELATIONS, N_RELATIONS))
    parity_moments_into(b, y, sm, rr, cc)
    return y, sm, b, rr, cc


@njit(cache=CACHE)
def leave_one_out_ratios_into(rr, cc, threshold1, ratios):
    """Each relation's test ratio r_j^2 / (C_jj threshold1) (estimator.gate.ParityGate)."""
    for j in range(N_RELATIONS):
        ratios[j] = rr[j] * rr[j] / (cc[j, j] * threshold1)


@njit(cache=CACHE)
def gain_into(p, si, b, ci, self_cal, rip_on, kg):
    """K (n, 6) = P[:, rho] S^-1 into ``kg``; the calibration's and the ripple's rows from
    the parity relations alone, K_c = P[c, rho] B^T (B S B^T)^-1 B
    (EkfOdometry._calibration_gain)."""
    n = p.shape[0]
    for i in range(n):
        for j in range(N_AXES):
            v = 0.0
            for l in range(N_RESIDUAL):
                v += p[i, RESIDUAL + l] * si[l, j]
            kg[i, j] = v
    cb = np.empty(N_RELATIONS)
    cw = np.empty(N_RELATIONS)
    for i in range(n):
        if not ((self_cal and is_calib(i)) or (rip_on and is_ripple(i))):
            continue
        for j in range(N_RELATIONS):
            v = 0.0
            for l in range(N_RESIDUAL):
                v += p[i, RESIDUAL + l] * b[j, l]
            cb[j] = v
        for j in range(N_RELATIONS):  # (cb C^-1)_j, once for the row's six entries
            w = 0.0
            for m in range(N_RELATIONS):
                w += cb[m] * ci[m, j]
            cw[j] = w
        for l in range(N_AXES):
            v = 0.0
            for j in range(N_RELATIONS):
                v += cw[j] * b[j, l]
            kg[i, l] = v


@njit(cache=CACHE, inline="always")
def _symmetric_add(p, i, j, v):
    """P[i, j] = P[j, i] = (P[i, j] + P[j, i] + v) / 2."""
    w = 0.5 * (p[i, j] + p[j, i] + v)
    p[i, j] = w
    p[j, i] = w


@njit(cache=CACHE)
def joseph_update(x, p, kg, sm, y):
    """x += K y and the Joseph form P - K P_rho^T - P_rho K^T + K S K^T, written as
    P + (B K^T + K B^T) / 2 with B = K S - 2 P_rho (each entry from its own two, in place,
    symmetric): the thin form of the numpy path. Four entries at a time, each its own sum
    over the six counts in order: four independent sums in flight. An update with fewer
    counts passes their gain's other columns as zeros."""
    n = x.shape[0]
    bm = np.empty((n, N_AXES))
    for i in range(n):
        for j in range(N_AXES):
            v = 0.0
            for l in range(N_AXES):
                v += kg[i, l] * sm[l, j]
            bm[i, j] = v - 2.0 * p[i, RESIDUAL + j]
    dx = np.empty(n)
    for i in range(n):
        v = 0.0
        for l in range(N_AXES):
            v += kg[i, l] * y[l]
        dx[i] = v
    for i in range(n):
        j = i
        while j + 3 < n:
            v0 = v1 = v2 = v3 = 0.0
            for l in range(N_AXES):
                b_il, k_il = bm[i, l], kg[i, l]
                v0 += b_il * kg[j, l] + k_il * bm[j, l]
                v1 += b_il * kg[j + 1, l] + k_il * bm[j + 1, l]
                v2 += b_il * kg[j + 2, l] + k_il * bm[j + 2, l]
                v3 += b_il * kg[j + 3, l] + k_il * bm[j + 3, l]
            _symmetric_add(p, i, j, v0)
            _symmetric_add(p, i, j + 1, v1)
            _symmetric_add(p, i, j + 2, v2)
            _symmetric_add(p, i, j + 3, v3)
            j += 4
        while j < n:
            v = 0.0
            for l in range(N_AXES):
                v += bm[i, l] * kg[j, l] + kg[i, l] * bm[j, l]
            _symmetric_add(p, i, j, v)
            j += 1
    for i in range(n):
        x[i] += dx[i]

"""numba kernels of the EKF's process model on a moving frame (see
:mod:`estimator._ekf_kernels`): the floor ripple's decay, the process noise, the count
Jacobian G, the count noise and the count residual's prediction, each the numpy path's
arithmetic (``EkfOdometry._predict``) operation for operation up to summation order."""

from __future__ import annotations

import math

import numpy as np
from trimouse.estimator._jit import CACHE, njit
from trimouse.estimator._kernel_layout import (
    CALIB,
    MOTION,
    N_AXES,
    N_CALIB,
    N_MOTION,
    N_RESIDUAL,
    N_RIPPLE,
    N_TWIST,
    OMEGA,
    RESIDUAL,
    RIPPLE,
    TWIST,
    VX,
    VY,
    is_residual,
    misalign_index,
    res_index,
)
from trimouse.estimator.noise import INTERPOLATED as _INTERPOLATED
from trimouse.estimator.noise import PHASE_TURNS_PER_VARIANCE as _PHASE_TURNS
from trimouse.estimator.noise import PHASE_UNKNOWN_COUNT2 as _PHASE_UNKNOWN
from trimouse.estimator.noise import SPARSE_GAIN as _SPARSE_GAIN
from trimouse.estimator.records import N_SENSORS

_M_PER_MM = 1e-3  # the calibration's process noise is per metre travelled


@njit(cache=CACHE)
def decay_ripple(x, p, jp, dt, ripple_len_mm, ripple_var):
    """The ripple moves on along each sensor's travel (Gauss-Markov in distance): its
    mean, rows and columns decay, its variance grows back towards ``ripple_var``."""
    n = x.shape[0]
    for i in range(N_SENSORS):
        ux = x[VX] + x[OMEGA] * jp[i, 0]  # the sensor point's velocity v + omega J p
        uy = x[VY] + x[OMEGA] * jp[i, 1]
        dec = math.exp(-math.hypot(ux, uy) * dt / ripple_len_mm)
        r_i = RIPPLE + i
        for j in range(n):
            p[r_i, j] *= dec
        for j in range(n):
            p[j, r_i] *= dec
        p[r_i, r_i] += ripple_var * (1.0 - dec * dec)
        x[r_i] *= dec


@njit(cache=CACHE)
def add_process_noise(p, x, dt, self_cal, qcal, accel_max, alpha_max, radius_mm):
    """The twist's noise within the robot's limits, the calibration's per metre travelled."""
    qv = (accel_max * dt) ** 2
    p[VX, VX] += qv
    p[VY, VY] += qv
    p[OMEGA, OMEGA] += (alpha_max * dt) ** 2
    if self_cal:
        travel_mm = (math.hypot(x[VX], x[VY]) + abs(x[OMEGA]) * radius_mm) * dt
        f = travel_mm * _M_PER_MM
        for i in range(N_CALIB):
            for j in range(N_CALIB):
                p[CALIB + i, CALIB + j] += qcal[i, j] * f


@njit(cache=CACHE)
def linearisation_counts_into(hv, x, dt, tau, zhat, lin_twist, zlin):
    """The counts predicted at the calibration Jacobian's linearisation point into ``zlin``
    (EkfOdometry._linearisation_counts): ``lin_twist`` (6,), the twist smoothed over
    ``tau`` seconds and its trend per second, updated in place; or the frame's own
    ``zhat`` when ``tau`` is 0."""
    if tau <= 0.0 or dt <= 0.0:
        for a in range(N_TWIST):
            lin_twist[a] = x[TWIST + a]
            lin_twist[N_TWIST + a] = 0.0
        for i in range(N_AXES):
            zlin[i] = zhat[i]
        return
    lam = math.exp(-dt / tau)
    for a in range(N_TWIST):
        prev = lin_twist[a]
        trend = lin_twist[N_TWIST + a]
        level = lam * (prev + trend * dt) + (1.0 - lam) * x[TWIST + a]
        lin_twist[N_TWIST + a] = lam * trend + (1.0 - lam) * (level - prev) / dt
        lin_twist[a] = level
    for i in range(N_AXES):
        zlin[i] = (hv[i, 0] * lin_twist[0] + hv[i, 1] * lin_twist[1]
                   + hv[i, 2] * lin_twist[2]) * dt


@njit(cache=CACHE)
def count_jacobian_into(hv, k, signs, zhat, zlin, dt, self_cal, rip_on, g):
    """G (6, motion) into ``g`` (zeroed): d zhat / d (twist, calibration, ripple); the
    calibration's columns at the linearisation point's counts ``zlin``."""
    for i in range(N_AXES):
        for j in range(N_TWIST):
            g[i, TWIST - MOTION + j] = hv[i, j] * dt
    if self_cal:
        for i in range(N_SENSORS):
            zx, zy = zlin[2 * i], zlin[2 * i + 1]
            ratio = k[i, 0] / k[i, 1]
            b = misalign_index(i) - MOTION
            g[2 * i, res_index(i, 0) - MOTION] = zx
            g[2 * i + 1, res_index(i, 1) - MOTION] = zy
            g[2 * i, b] = signs[i] * ratio * zy
            g[2 * i + 1, b] = -signs[i] * zx / ratio
    if rip_on:  # the ripple about its mean: dz_i/dh_j = z_i (delta_ij - 1/3)
        for i in range(N_AXES):
            for j in range(N_RIPPLE):
                own = 1.0 if i // 2 == j else 0.0
                g[i, RIPPLE - MOTION + j] = zhat[i] * (own - 1.0 / N_RIPPLE)


@njit(cache=CACHE)
def residual_process_variance_into(zhat, k0, dist_c2, q_rho):
    """The residual's process variance (estimator.noise.CountNoise.process_variance): per
    axis its count variance per mm times its sensor's travel over the frame."""
    for i in range(N_SENSORS):
        travel = math.hypot(zhat[2 * i] / k0[i, 0], zhat[2 * i + 1] / k0[i, 1])
        q_rho[2 * i] = dist_c2[2 * i] * travel
        q_rho[2 * i + 1] = dist_c2[2 * i + 1] * travel


@njit(cache=CACHE, inline="always")
def phase_turn_rate(a, scatter, n):
    """estimator.noise.CountNoise.phase_turn_rate of one axis, held within [1/n, 1]."""
    frac = a - math.floor(a)
    rate = min(frac, 1.0 - frac) + _PHASE_TURNS * scatter
    return min(max(rate, 1.0 / n), 1.0)


@njit(cache=CACHE)
def count_variance_into(
    zhat, zrate, z, interval, dt, prev_rate, use_interp, quant2, floor, jitter_s, interp,
    q_rho, persist, r,
):  # fmt: skip
    """The edge's variance per axis into ``r`` (estimator.noise.CountNoise's
    quantisation_variance, with edge_quantisation's sparse mice, the time jitter and,
    when ``use_interp``, the interpolation error of the count rate's change; the
    quantisation's share divided by its phase_turn_rate, at least 1/``persist``, with
    the residual's process variance ``q_rho`` in the scatter)."""
    jit = jitter_s / dt if jitter_s != 0.0 else 0.0  # per frame edge
    half_q = quant2 * 0.5
    sparse = max(_PHASE_UNKNOWN - half_q, 0.0)
    for i in range(N_AXES):
        a = abs(zhat[i])
        ti = interval[i // 2]
        m = max(a, abs(z[i]))
        sparseness = max(1.0 - _SPARSE_GAIN * a * (ti / dt), 0.0)
        edge = half_q + sparse * sparseness
        kept = _INTERPOLATED + (1.0 - _INTERPOLATED) * sparseness
        rest = kept * (jit * a) ** 2
        if use_interp:
            ratio = ti / dt
            rest += (interp * ratio * ratio * ((zrate[i] - prev_rate[i]) * dt)) ** 2
        r[i] = min(m, edge) / phase_turn_rate(a, rest + q_rho[i], persist) + rest + floor


@njit(cache=CACHE)
def predict_residual(x, p, g, q_rho, zhat):
    """The count residual moves on by the predicted counts: rho += zhat, its rows and
    columns P[rho, :] += G P[motion, :] (then the columns likewise), the rho-rho block
    G P[motion, rho] from each side and G P[motion, motion] G^T, and its process noise."""
    n = x.shape[0]
    tmp = np.empty((N_AXES, n))
    for i in range(N_AXES):
        for j in range(n):
            v = 0.0
            for l in range(N_MOTION):
                v += g[i, l] * p[MOTION + l, j]
            tmp[i, j] = v
    gmg = np.empty((N_AXES, N_AXES))
    for i in range(N_AXES):
        for j in range(N_AXES):
            v = 0.0
            for l in range(N_MOTION):
                v += tmp[i, MOTION + l] * g[j, l]
            gmg[i, j] = v
    for i in range(N_RESIDUAL):
        for j in range(n):
            if is_residual(j):
                continue
            p[RESIDUAL + i, j] += tmp[i, j]
            p[j, RESIDUAL + i] = p[RESIDUAL + i, j]
    for i in range(N_RESIDUAL):
        for j in range(N_RESIDUAL):
            p[RESIDUAL + i, RESIDUAL + j] += tmp[i, RESIDUAL + j] + tmp[j, RESIDUAL + i] + gmg[i, j]
    for i in range(N_RESIDUAL):
        p[RESIDUAL + i, RESIDUAL + i] += q_rho[i]
        x[RESIDUAL + i] += zhat[i]

r"""numba kernels of the EKF's per-frame hot path (see :mod:`estimator.ekf`).

One call, :func:`frame_step`, does a whole moving frame on plain float64 arrays, in place:
the process model, the innovation and its covariance, the parity test's statistic and
leave-one-out ratios, and, in the common case (all three sensors present, the parity test
accepts, or no gate), the Joseph update with all six rows, the re-anchoring of the count
residual, the pose propagation and the cheap health check. Anything else (isolation,
coasting, an absent sensor, the distance gate, a non-PD innovation covariance) returns
after the process model with :data:`FALLBACK`, and :class:`~estimator.ekf.EkfOdometry`
finishes the frame on its numpy path with the gate object (the decisions stay in
:mod:`estimator.gate`). The arithmetic is the numpy path's, operation for operation up to
summation order (tested to 1e-9 against it and against filterpy).

Why numba: a frame is ~40 small numpy calls on 21 x 21 matrices, each ~1-3 us of call
overhead; the target (issue 3) is 20,000 frames/s on one core, 50 us per frame.
The compile (a few seconds) is cached on the first run on a machine; on a read-only
system the cache goes to a temporary folder, or is skipped (see
:func:`estimator.numba_cache_usable`).
"""

from __future__ import annotations

import math

import numpy as np
from trimouse.estimator import load_numba_numpy_support, numba_cache_usable
from trimouse.estimator.noise import INTERPOLATED as _INTERPOLATED
from trimouse.estimator.noise import PHASE_UNKNOWN_COUNT2 as _PHASE_UNKNOWN
from trimouse.estimator.noise import SPARSE_GAIN as _SPARSE_GAIN
from trimouse.estimator.se2 import exp_jacobian_into
from trimouse.estimator.state import S

_CACHE = numba_cache_usable()  # before numba is imported: it reads NUMBA_CACHE_DIR once

from numba import njit  # noqa: E402

load_numba_numpy_support()  # no BLAS check: half a second of every start (estimator)

ACCEPTED = 0  # the frame is done: update, pose, health
FALLBACK = 1  # only the process model was applied: the caller finishes the frame

# Layout of ``cfg`` (float64 vector), built by EkfOdometry.
C_AMAX, C_ALPHAMAX, C_RADIUS, C_RIP_VAR, C_JITTER, C_INTERP = 0, 1, 2, 3, 4, 5
C_QUANT2, C_THR3, C_THR1, C_MEMORY, C_STEP_WINDOW, C_FLOOR, C_RIP_LEN = 7, 8, 9, 10, 11, 12, 13
C_CHANGE_MEMORY = 14
N_CFG = 15
# Layout of ``out`` (float64 vector).
O_STAT, O_NIS, O_HEALTH = 0, 1, 2
N_OUT = 3

# the state layout (estimator.state), frozen into the compiled code
_TW, _CAL, _RIP, _RHO = S.twist.start, S.calib.start, S.ripple.start, S.residual.start
_SCALE = S.scale
_NM = S.motion.stop - S.motion.start  # twist, calibration, ripple: what the counts depend on
_SMALL_ANGLE = 1e-6  # as estimator.se2

_CAP = 4.0  # as estimator.gate: cap of a test ratio inside the filtered ratios
_STEP_CAP = 4.0  # as EkfOdometry._watch_steps


@njit(cache=_CACHE)
def cholesky_into(a, n, low):  # noqa: ANN001, ANN202
    """The lower Cholesky factor of SPD a (n x n) into ``low`` (zeroed); False if not PD."""
    for j in range(n):
        for i in range(n):
            low[j, i] = 0.0
    for j in range(n):
        d = a[j, j]
        for k in range(j):
            d -= low[j, k] * low[j, k]
        if not d > 0.0:
            return False
        d = math.sqrt(d)
        low[j, j] = d
        for i in range(j + 1, n):
            v = a[i, j]
            for k in range(j):
                v -= low[i, k] * low[j, k]
            low[i, j] = v / d
    return True


@njit(cache=_CACHE)
def _chol_inv(a, n, out):  # noqa: ANN001, ANN202
    """out = a^{-1} for SPD a (n x n) via Cholesky; False if not PD."""
    low = np.empty((n, n))
    if not cholesky_into(a, n, low):
        return False
    # inverse of the lower factor
    li = np.zeros((n, n))
    for j in range(n):
        li[j, j] = 1.0 / low[j, j]
        for i in range(j + 1, n):
            v = 0.0
            for k in range(j, i):
                v -= low[i, k] * li[k, j]
            li[i, j] = v / low[i, i]
    for i in range(n):
        for j in range(i, n):
            v = 0.0
            for k in range(j, n):
                v += li[k, i] * li[k, j]
            out[i, j] = v
            out[j, i] = v
    return True


_exp_jacobian = njit(cache=_CACHE)(exp_jacobian_into)  # the one definition, compiled


@njit(cache=_CACHE)
def calibration_into(x, k0, psi0, self_cal, rip_on, k, psi):  # noqa: ANN001, ANN202
    """EkfOdometry._model.calibration: counts per mm ``k`` (3, 2) and orientations ``psi``
    (3,) at the state, the floor ripple about its mean included when ``rip_on``."""
    h_mean = (x[_RIP] + x[_RIP + 1] + x[_RIP + 2]) / 3.0 if rip_on else 0.0
    for i in range(3):
        la = x[_CAL + 3 * i] if self_cal else 0.0
        lb = x[_CAL + 3 * i + 1] if self_cal else 0.0
        h = x[_RIP + i] - h_mean if rip_on else 0.0
        k[i, 0] = k0[i, 0] * math.exp(la + h) if (self_cal or rip_on) else k0[i, 0]
        k[i, 1] = k0[i, 1] * math.exp(lb + h) if (self_cal or rip_on) else k0[i, 1]
        psi[i] = psi0[i] + x[_CAL + 3 * i + 2] if self_cal else psi0[i]


@njit(cache=_CACHE)
def twist_matrix_into(k, psi, signs, jp, hv):  # noqa: ANN001, ANN202
    """H_v (6, 3) into ``hv``: the counts per unit twist (EkfOdometry._model.twist_matrix)."""
    for i in range(3):
        c, s = math.cos(psi[i]), math.sin(psi[i])
        kx = k[i, 0]
        ky = signs[i] * k[i, 1]
        jx, jy = jp[i, 0], jp[i, 1]
        hv[2 * i, 0] = kx * c
        hv[2 * i, 1] = kx * s
        hv[2 * i, 2] = kx * (c * jx + s * jy)
        hv[2 * i + 1, 0] = -ky * s
        hv[2 * i + 1, 1] = ky * c
        hv[2 * i + 1, 2] = ky * (-s * jx + c * jy)


@njit(cache=_CACHE)
def has_motion(z):  # noqa: ANN001, ANN202
    """Any of a frame's six counts nonzero (the batch kernels' standing test)."""
    for i in range(6):
        if z[i] != 0.0:
            return True
    return False


@njit(cache=_CACHE)
def pose_row(j, t, x, p, o_t, o_pose, o_cov):  # noqa: ANN001, ANN202
    """Row ``j`` of a batch's output: the time, the pose x[:3] and its covariance p[:3, :3]."""
    o_t[j] = t
    for a in range(3):
        o_pose[j, a] = x[a]
        for b in range(3):
            o_cov[j, a, b] = p[a, b]


@njit(cache=_CACHE)
def se2_step(ux, uy, th, phi, fp, fu):  # noqa: ANN001, ANN202
    """The pose's step by u = (ux, uy, th) from heading ``phi``: returns (dx, dy) of
    estimator.se2.exp's body-frame increment and (cos, sin) of ``phi``; fills ``fp``
    (3, 3) = d pose' / d pose and ``fu`` (3, 3) = d pose' / d u."""
    if abs(th) < _SMALL_ANGLE:  # estimator.se2._sinc_terms
        t2 = th * th
        sa, sb = 1.0 - t2 / 6.0, th / 2.0 - th * t2 / 24.0
    else:
        half = 0.5 * th
        sa, sb = math.sin(th) / th, 2.0 * math.sin(half) ** 2 / th
    dx, dy = sa * ux - sb * uy, sb * ux + sa * uy
    c, s = math.cos(phi), math.sin(phi)
    for i in range(3):
        for j in range(3):
            fp[i, j] = 1.0 if i == j else 0.0
    fp[0, 2] = -s * dx - c * dy
    fp[1, 2] = c * dx - s * dy
    ej = np.empty((3, 3))
    _exp_jacobian(ux, uy, th, ej)
    for j in range(3):
        fu[0, j] = c * ej[0, j] - s * ej[1, j]
        fu[1, j] = s * ej[0, j] + c * ej[1, j]
        fu[2, j] = ej[2, j]
    return dx, dy, c, s


@njit(cache=_CACHE)
def propagate_pose(x, p, dt, rip_on):  # noqa: ANN001, ANN202
    """Pose <- pose (+) exp(twist dt e^{-(g + h_mean)}), P <- F P F^T, symmetrised
    (EkfOdometry._propagate_pose)."""
    n = x.shape[0]
    common = x[_SCALE]
    if rip_on:
        common += (x[_RIP] + x[_RIP + 1] + x[_RIP + 2]) / 3.0
    scale = math.exp(-common)
    ux, uy, th = x[_TW] * dt * scale, x[_TW + 1] * dt * scale, x[_TW + 2] * dt * scale
    phi = x[2]
    fp = np.empty((3, 3))
    fu = np.empty((3, 3))  # d pose / d u
    dx, dy, c, s = se2_step(ux, uy, th, phi, fp, fu)
    ft = np.empty((3, 3))
    ds = np.zeros(3)  # d pose / d(common log scale)
    for i in range(3):
        for j in range(3):
            ft[i, j] = fu[i, j] * (dt * scale)
        ds[i] = -(fu[i, 0] * ux + fu[i, 1] * uy + fu[i, 2] * th)
    fr = 1.0 / 3.0 if rip_on else 0.0  # per ripple state
    nx0 = x[0] + c * dx - s * dy
    nx1 = x[1] + s * dx + c * dy
    nx2 = phi + th
    # rows: P[pose] = fp P[pose] + ft P[twist] + ds (P[scale] + fr sum P[ripple])
    g = np.empty((3, n))
    for i in range(3):
        for j in range(n):
            v = ds[i] * p[_SCALE, j]
            for k in range(3):
                v += fp[i, k] * p[k, j] + ft[i, k] * p[_TW + k, j] + ds[i] * fr * p[_RIP + k, j]
            g[i, j] = v
    for i in range(3):
        for j in range(n):
            p[i, j] = g[i, j]
    # columns: P[:, pose] = P[:, pose] fp^T + P[:, twist] ft^T + ... (with the new rows)
    col = np.empty((n, 3))
    for i in range(n):
        for j in range(3):
            v = p[i, _SCALE] * ds[j]
            for k in range(3):
                v += p[i, k] * fp[j, k] + p[i, _TW + k] * ft[j, k] + fr * p[i, _RIP + k] * ds[j]
            col[i, j] = v
    for i in range(n):
        for j in range(3):
            p[i, j] = col[i, j]
    for i in range(n):
        for j in range(i + 1, n):
            v = 0.5 * (p[i, j] + p[j, i])
            p[i, j] = v
            p[j, i] = v
    x[0] = nx0
    x[1] = nx1
    x[2] = nx2


@njit(cache=_CACHE)
def frame_step(  # noqa: ANN201, PLR0913
    x, p, z, dt, interval, self_cal, rip_on, gate_kind, all_present, have_prev,  # noqa: ANN001
    prev_rate,  # noqa: ANN001
    k0, psi0, signs, jp, qcal, dist_c2, dirs, cfg, filtered, slow, change2,  # noqa: ANN001
    zhat_out, r_out, ratios_out, out,  # noqa: ANN001
):
    """One frame; returns ACCEPTED or FALLBACK (module docstring).

    gate_kind: 0 no gate, 1 parity, 2 other (always FALLBACK after the process model).
    ``prev_rate`` (6,) is read (the previous frame's predicted count rate, when
    ``have_prev``) and, on ACCEPTED, overwritten with this frame's. ``filtered`` (the
    gate's filtered ratios) and ``slow`` (the step detector's) are updated on ACCEPTED.
    """
    n = x.shape[0]
    tw0, tw1, tw2 = x[_TW], x[_TW + 1], x[_TW + 2]
    # --- 1a. the ripple moves on along each sensor's travel (Gauss-Markov in distance)
    if rip_on:
        for i in range(3):
            ux = tw0 + tw2 * jp[i, 0]  # the sensor point's velocity v + omega J p
            uy = tw1 + tw2 * jp[i, 1]
            dec = math.exp(-math.hypot(ux, uy) * dt / cfg[C_RIP_LEN])
            r_i = _RIP + i
            for j in range(n):
                p[r_i, j] *= dec
            for j in range(n):
                p[j, r_i] *= dec
            p[r_i, r_i] += cfg[C_RIP_VAR] * (1.0 - dec * dec)
            x[r_i] *= dec
    # --- calibration (with the floor ripple) and the twist matrix H_v (6, 3)
    k = np.empty((3, 2))
    psi = np.empty(3)
    calibration_into(x, k0, psi0, self_cal, rip_on, k, psi)
    hv = np.empty((6, 3))
    twist_matrix_into(k, psi, signs, jp, hv)
    # --- 1. process noise: twist within the robot's limits, calibration (per metre)
    qv = (cfg[C_AMAX] * dt) ** 2
    p[_TW, _TW] += qv
    p[_TW + 1, _TW + 1] += qv
    p[_TW + 2, _TW + 2] += (cfg[C_ALPHAMAX] * dt) ** 2
    if self_cal:
        dist_m = (math.hypot(tw0, tw1) + abs(tw2) * cfg[C_RADIUS]) * dt
        f = dist_m * 1e-3
        for i in range(9):
            for j in range(9):
                p[_CAL + i, _CAL + j] += qcal[i, j] * f
    zrate = np.empty(6)
    zhat = np.empty(6)
    for i in range(6):
        zrate[i] = hv[i, 0] * tw0 + hv[i, 1] * tw1 + hv[i, 2] * tw2
        zhat[i] = zrate[i] * dt
    # G (6, _NM): d zhat / d (twist, calibration, ripple)
    g = np.zeros((6, _NM))
    for i in range(6):
        for j in range(3):
            g[i, j] = hv[i, j] * dt
    if self_cal:
        for i in range(3):
            zx, zy = zhat[2 * i], zhat[2 * i + 1]
            ratio = k[i, 0] / k[i, 1]
            g[2 * i, _CAL - _TW + 3 * i] = zx
            g[2 * i + 1, _CAL - _TW + 3 * i + 1] = zy
            g[2 * i, _CAL - _TW + 3 * i + 2] = signs[i] * ratio * zy
            g[2 * i + 1, _CAL - _TW + 3 * i + 2] = -signs[i] * zx / ratio
    if rip_on:  # the ripple about its mean: dz_i/dh_j = z_i (delta_ij - 1/3)
        for i in range(6):
            for j in range(3):
                g[i, _RIP - _TW + j] = zhat[i] * ((1.0 if i // 2 == j else 0.0) - 1.0 / 3.0)
    # process variance of the residual (estimator.noise.CountNoise.process_variance) and
    # the edge's variance (quantisation_variance, with edge_quantisation's sparse mice)
    q_rho = np.empty(6)
    jit = cfg[C_JITTER] / dt if cfg[C_JITTER] != 0.0 else 0.0  # per frame edge
    use_interp = have_prev and cfg[C_INTERP] != 0.0 and dt > 0
    half_q = cfg[C_QUANT2] * 0.5
    sparse = max(_PHASE_UNKNOWN - half_q, 0.0)
    travel = np.empty(3)
    for i in range(3):
        travel[i] = math.hypot(zhat[2 * i] / k0[i, 0], zhat[2 * i + 1] / k0[i, 1])
    for i in range(6):
        a = abs(zhat[i])
        ti = interval[i // 2]
        q_rho[i] = dist_c2[i] * travel[i // 2]
        m = max(a, abs(z[i]))
        sparseness = max(1.0 - _SPARSE_GAIN * a * (ti / dt), 0.0)
        edge = half_q + sparse * sparseness
        kept = _INTERPOLATED + (1.0 - _INTERPOLATED) * sparseness
        rv = min(m, edge) + cfg[C_FLOOR] + kept * (jit * a) ** 2
        if use_interp:
            ratio = ti / dt
            rv += (cfg[C_INTERP] * ratio * ratio * ((zrate[i] - prev_rate[i]) * dt)) ** 2
        r_out[i] = rv
        zhat_out[i] = zhat[i]
    # the residual's rows and columns: P[rho, :] += G P[motion, :], then its columns
    # likewise; the rho-rho block gets G P[motion, rho] from each side and G P[mm] G^T
    tmp = np.empty((6, n))
    for i in range(6):
        for j in range(n):
            v = 0.0
            for l in range(_NM):
                v += g[i, l] * p[_TW + l, j]
            tmp[i, j] = v
    gmg = np.empty((6, 6))
    for i in range(6):
        for j in range(6):
            v = 0.0
            for l in range(_NM):
                v += tmp[i, _TW + l] * g[j, l]
            gmg[i, j] = v
    for i in range(6):
        for j in range(n):
            if _RHO <= j < _RHO + 6:
                continue
            p[_RHO + i, j] += tmp[i, j]
            p[j, _RHO + i] = p[_RHO + i, j]
    for i in range(6):
        for j in range(6):
            p[_RHO + i, _RHO + j] += tmp[i, _RHO + j] + tmp[j, _RHO + i] + gmg[i, j]
    for i in range(6):
        p[_RHO + i, _RHO + i] += q_rho[i]
        x[_RHO + i] += zhat[i]
    if gate_kind == 2 or not all_present:
        return FALLBACK
    # --- 2. innovation and its covariance
    y = np.empty(6)
    sm = np.empty((6, 6))
    for i in range(6):
        y[i] = z[i] - x[_RHO + i]
        for j in range(6):
            sm[i, j] = p[_RHO + i, _RHO + j]
        sm[i, i] += r_out[i]
    # --- 3. the parity relations (estimator.gate.parity_matrix) and their covariance:
    # the parity test's accept branch (estimator.gate.ParityGate.test), and the gain of
    # the states learnt from parity alone (EkfOdometry._calibration_gain)
    b = np.zeros((3, 6))
    for i in range(3):
        c, s = math.cos(psi[i]), math.sin(psi[i])
        ix = 1.0 / k[i, 0]
        iy = signs[i] / k[i, 1]
        m00, m01, m10, m11 = c * ix, -s * iy, s * ix, c * iy
        for j in range(3):
            # relation j is the pair without sensor j: (1, 2), (0, 2), (0, 1)
            if i == j:
                continue
            sg = 1.0 if i == (1 if j == 0 else 0) else -1.0
            b[j, 2 * i] = sg * (dirs[j, 0] * m00 + dirs[j, 1] * m10)
            b[j, 2 * i + 1] = sg * (dirs[j, 0] * m01 + dirs[j, 1] * m11)
    rr = np.zeros(3)
    bs = np.zeros((3, 6))
    for j in range(3):
        for i in range(6):
            rr[j] += b[j, i] * y[i]
            v = 0.0
            for l in range(6):
                v += b[j, l] * sm[l, i]
            bs[j, i] = v
    cc = np.zeros((3, 3))
    for j in range(3):
        for i in range(3):
            v = 0.0
            for l in range(6):
                v += bs[j, l] * b[i, l]
            cc[j, i] = v
    ci = np.empty((3, 3))
    if not _chol_inv(cc, 3, ci):
        return FALLBACK
    if gate_kind == 1:
        stat = 0.0
        for j in range(3):
            for i in range(3):
                stat += rr[j] * ci[j, i] * rr[i]
        out[O_STAT] = stat
        if not stat <= cfg[C_THR3]:
            return FALLBACK
        for j in range(3):
            ratios_out[j] = rr[j] * rr[j] / (cc[j, j] * cfg[C_THR1])
    si = np.empty((6, 6))
    if not _chol_inv(sm, 6, si):
        return FALLBACK
    # the gate accepted: its memory of the leave-one-out ratios, the step detector's
    if gate_kind == 1:
        lam = cfg[C_MEMORY]
        for j in range(3):
            filtered[j] = lam * filtered[j] + (1.0 - lam) * min(ratios_out[j], _CAP)
        if self_cal:
            w = cfg[C_STEP_WINDOW]
            lam2 = math.exp(-dt / max(w, dt))
            for j in range(3):
                slow[j] = lam2 * slow[j] + (1.0 - lam2) * min(ratios_out[j], _STEP_CAP)
    # --- Joseph update with all six rows (thin form, as the numpy path)
    nis = 0.0
    for i in range(6):
        for j in range(6):
            nis += y[i] * si[i, j] * y[j]
    out[O_NIS] = nis
    kg = np.empty((n, 6))
    for i in range(n):
        for j in range(6):
            v = 0.0
            for l in range(6):
                v += p[i, _RHO + l] * si[l, j]
            kg[i, j] = v
    # the calibration's and the ripple's rows from the parity relations alone:
    # K_c = P[c, rho] B^T (B S B^T)^-1 B
    cb = np.empty(3)
    for i in range(n):
        if not ((self_cal and _CAL <= i < _CAL + 9) or (rip_on and _RIP <= i < _RIP + 3)):
            continue
        for j in range(3):
            v = 0.0
            for l in range(6):
                v += p[i, _RHO + l] * b[j, l]
            cb[j] = v
        for l in range(6):
            v = 0.0
            for j in range(3):
                w = 0.0
                for m in range(3):
                    w += cb[m] * ci[m, j]
                v += w * b[j, l]
            kg[i, l] = v
    # Joseph: P - K P_rho^T - P_rho K^T + K S K^T = P + (B K^T + K B^T) / 2, with
    # B = K S - 2 P_rho (each entry from its own two: written in place, symmetric)
    bm = np.empty((n, 6))
    for i in range(n):
        for j in range(6):
            v = 0.0
            for l in range(6):
                v += kg[i, l] * sm[l, j]
            bm[i, j] = v - 2.0 * p[i, _RHO + j]
    dx = np.empty(n)
    for i in range(n):
        v = 0.0
        for l in range(6):
            v += kg[i, l] * y[l]
        dx[i] = v
    for i in range(n):
        for j in range(i, n):
            v = 0.0
            for l in range(6):
                v += bm[i, l] * kg[j, l] + kg[i, l] * bm[j, l]
            v = 0.5 * (p[i, j] + p[j, i] + v)
            p[i, j] = v
            p[j, i] = v
    for i in range(n):
        x[i] += dx[i]
    # re-anchor the residual on the counts
    for i in range(6):
        x[_RHO + i] -= z[i]
    # the twist's recent change (EkfOdometry._isolation_cov): its exponential mean square
    lam3 = math.exp(-dt / cfg[C_CHANGE_MEMORY])
    change2[0] = lam3 * change2[0] + (1.0 - lam3) * (x[_TW] - tw0) ** 2
    change2[1] = lam3 * change2[1] + (1.0 - lam3) * (x[_TW + 1] - tw1) ** 2
    change2[2] = lam3 * change2[2] + (1.0 - lam3) * (x[_TW + 2] - tw2) ** 2
    # --- 4. the pose with the posterior twist
    propagate_pose(x, p, dt, rip_on)
    for i in range(6):
        prev_rate[i] = hv[i, 0] * x[_TW] + hv[i, 1] * x[_TW + 1] + hv[i, 2] * x[_TW + 2]
    # --- health: finite, non-negative diagonal
    tot = 0.0
    dmin = np.inf
    for i in range(n):
        tot += x[i]
        for j in range(n):
            tot += p[i, j]
        if p[i, i] < dmin:
            dmin = p[i, i]
    out[O_HEALTH] = 1.0 if (math.isfinite(tot) and dmin >= 0.0) else 0.0
    return ACCEPTED

"""numba kernel of the calibration-step detector's maps (EkfOdometry._step_maps), which
the detector needs at the end of every chunk of accepted frames (ten times a second):
numpy's pinv, an SVD per sensor, was a replay's largest cost outside the compiled code."""

from __future__ import annotations

import math

import numpy as np
from trimouse.estimator._ekf_kernel_model import calibration_into, twist_matrix_into
from trimouse.estimator._jit import CACHE, njit
from trimouse.estimator._kernel_layout import N_AXES, N_TWIST
from trimouse.estimator._linalg_kernels import cholesky_inverse_into
from trimouse.estimator.records import N_SENSORS

_N_OTHERS = N_AXES - 2  # the count axes of the two other sensors


@njit(cache=CACHE)
def step_maps(x, k0, psi0, signs, jp, rip_on, g, ks):
    """G (6, 6) and ks (6,) into ``g``, ``ks`` (EkfOdometry._step_maps, with the calibration
    estimated): G z = each sensor's counts as the least-squares twist of the other two
    predicts them (normal equations: the other four rows have full column rank);
    ks z = the counts in mm in each sensor's right-handed frame. False if a sensor's
    other rows do not fix the twist."""
    k = np.empty((N_SENSORS, 2))
    psi = np.empty(N_SENSORS)
    calibration_into(x, k0, psi0, True, rip_on, k, psi)
    hv = np.empty((N_AXES, N_TWIST))
    twist_matrix_into(k, psi, signs, jp, hv)
    for i in range(N_SENSORS):
        ks[2 * i] = 1.0 / k[i, 0]
        ks[2 * i + 1] = signs[i] / k[i, 1]
    for a in range(N_AXES):
        for b in range(N_AXES):
            g[a, b] = 0.0
    ata = np.empty((N_TWIST, N_TWIST))
    inv = np.empty((N_TWIST, N_TWIST))
    rows = np.empty(_N_OTHERS, dtype=np.int64)
    for i in range(N_SENSORS):
        m = 0
        for r in range(N_AXES):
            if r // 2 != i:
                rows[m] = r
                m += 1
        for a in range(N_TWIST):
            for b in range(N_TWIST):
                v = 0.0
                for r in range(_N_OTHERS):
                    v += hv[rows[r], a] * hv[rows[r], b]
                ata[a, b] = v
        if not cholesky_inverse_into(ata, N_TWIST, inv):
            return False
        for a in range(2):
            for r in range(_N_OTHERS):
                v = 0.0
                for b in range(N_TWIST):
                    w = 0.0
                    for c in range(N_TWIST):
                        w += inv[b, c] * hv[rows[r], c]
                    v += hv[2 * i + a, b] * w
                g[2 * i + a, rows[r]] = v
    return True


# Layout of ``ring_st``: the chunks held, the oldest's slot, the end of the quiet time
R_LEN, R_HEAD, R_QUIET_UNTIL = 0, 1, 2


@njit(cache=CACHE)
def _push_chunk(ring_szz, ring_blocks, ring_st, szz, blocks):
    """The chunk's block moments ``szz`` (then zeroed) and its block count into the ring,
    over its oldest chunk when full; returns (chunks held, the oldest's slot)."""
    n_win = ring_szz.shape[0]
    ln, head = int(ring_st[R_LEN]), int(ring_st[R_HEAD])
    if ln < n_win:
        slot = (head + ln) % n_win
        ln += 1
    else:
        slot = head
        head = (head + 1) % n_win
    for a in range(N_AXES):
        for b in range(N_AXES):
            ring_szz[slot, a, b] = szz[a, b]
            szz[a, b] = 0.0
    ring_blocks[slot] = blocks
    ring_st[R_LEN] = ln
    ring_st[R_HEAD] = head
    return ln, head


@njit(cache=CACHE)
def _window_moments(ring_szz, ring_blocks, ln, head, tot):
    """The window's block moments summed into ``tot`` (zeroed), oldest first; returns its
    number of blocks."""
    n_win = ring_szz.shape[0]
    n_blocks = 0.0
    for c in range(ln):
        s = (head + c) % n_win
        n_blocks += ring_blocks[s]
        for a in range(N_AXES):
            for b in range(N_AXES):
                tot[a, b] += ring_szz[s, a, b]
    return n_blocks


@njit(cache=CACHE)
def _similarity_change(tot, g, ks, n_blocks, min_rate2):
    """The largest change of a sensor's similarity (EkfOdometry._similarities' q against
    1), or -1.0 when the window has too little motion for the test: from q's numerator
    cuv = ks_i (szz G^T)_ii ks_i and its denominator cvv = ks_i (G szz G^T)_ii ks_i."""
    sg = np.zeros((N_AXES, N_AXES))  # szz G^T
    for a in range(N_AXES):
        for b in range(N_AXES):
            v = 0.0
            for c in range(N_AXES):
                v += tot[a, c] * g[b, c]
            sg[a, b] = v
    worst = 0.0
    for i in range(N_SENSORS):
        r0, r1 = 2 * i, 2 * i + 1
        cuv00 = ks[r0] * sg[r0, r0] * ks[r0]
        cuv01 = ks[r0] * sg[r0, r1] * ks[r1]
        cuv10 = ks[r1] * sg[r1, r0] * ks[r0]
        cuv11 = ks[r1] * sg[r1, r1] * ks[r1]
        gsg00 = 0.0
        gsg11 = 0.0
        for c in range(N_AXES):
            gsg00 += g[r0, c] * sg[c, r0]
            gsg11 += g[r1, c] * sg[c, r1]
        den = ks[r0] * gsg00 * ks[r0] + ks[r1] * gsg11 * ks[r1]
        kmin = 1.0 / max(abs(ks[r0]), abs(ks[r1]))
        if den * kmin * kmin < n_blocks * min_rate2:
            return -1.0
        qr = (cuv00 + cuv11) / den
        qi = (cuv10 - cuv01) / den
        worst = max(worst, math.hypot(qr - 1.0, qi))
    return worst


@njit(cache=CACHE)
def close_chunk(
    ring_szz, ring_blocks, ring_st, szz, blocks, t,
    x, k0, psi0, signs, jp, rip_on, min_rate2, step_min, g, ks,
):  # fmt: skip
    """EkfOdometry._close_step_chunk up to its hypotheses: the chunk's block moments
    ``szz`` (then zeroed) into the ring of the window's chunks, and the screens (a full
    window, past the quiet time, enough motion, a similarity off by ``step_min``). True
    when a step is a candidate: the caller tests the hypotheses (``g``, ``ks`` filled)."""
    ln, head = _push_chunk(ring_szz, ring_blocks, ring_st, szz, blocks)
    if ln < ring_szz.shape[0] or t < ring_st[R_QUIET_UNTIL]:
        return False
    if not step_maps(x, k0, psi0, signs, jp, rip_on, g, ks):
        return True  # the caller's numpy maps decide
    tot = np.zeros((N_AXES, N_AXES))
    n_blocks = _window_moments(ring_szz, ring_blocks, ln, head, tot)
    worst = _similarity_change(tot, g, ks, n_blocks, min_rate2)
    if worst < 0.0:
        return False  # too little motion in the window
    return worst >= step_min

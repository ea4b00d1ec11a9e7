"""numba kernel of the EKF's batch path: many frames in one call (estimator.ekf_batch).

:func:`run_frames` does what :meth:`estimator.ekf.EkfOdometry.update` does for the
common frames, frame after frame, with the same arithmetic: the standstill rules (zero
frames, the twist's test, the forgotten phase, the held pose), a coasted frame's counts
measured with the next frame's, :func:`frame_step` on moving frames (the parity gate's
decisions included), the step detector's sums and the health check (the Cholesky test
every ``pd_check_every_frames`` updates included); it writes each frame's row. It returns
at the first frame it cannot finish (``EV_*``), for the Python path to do that one.
"""

from __future__ import annotations

import numpy as np
from trimouse.estimator._batch_rows import has_motion, pose_row
from trimouse.estimator._ekf_kernel_model import (
    calibration_into,
    count_rate_into,
    twist_matrix_into,
)
from trimouse.estimator._ekf_kernels import (
    ACCEPTED,
    ALARM,
    GATE_DISTANCE,
    GATE_PARITY,
    KIND_ACCEPT,
    KIND_ISOLATE,
    O_HEALTH,
    O_KIND,
    O_NIS,
    O_PENDING,
    O_SENSOR,
    O_STAT,
    alarm_step,
    frame_step,
)
from trimouse.estimator._jit import CACHE, njit
from trimouse.estimator._kernel_layout import (
    CALIB,
    N_AXES,
    N_CALIB,
    N_RESIDUAL,
    N_TWIST,
    POSE,
    RESIDUAL,
    TWIST,
)
from trimouse.estimator._linalg_kernels import cholesky_into
from trimouse.estimator._step_detector_kernels import close_chunk
from trimouse.estimator.noise import PHASE_UNKNOWN_COUNT2 as _PHASE_UNKNOWN
from trimouse.estimator.records import N_SENSORS

EV_DONE = 0  # every frame done
EV_FALLBACK = 1  # frame_step returned FALLBACK: the process model done, Python finishes
EV_CHUNK = 2  # accepted, the step detector sees a candidate step: Python tests it, finishes

# Layout of ``st`` (float64, the filter's per-frame bookkeeping, read and written)
ST_ZERO_RUN, ST_STANDING, ST_HAVE_PREV, ST_UPDATES, ST_HEALTH_FAIL = 0, 1, 2, 3, 4
ST_STEP_N, ST_STEP_BLOCKS, ST_CHUNK_T0, ST_T, ST_NIS, ST_PENDING = 5, 6, 7, 8, 9, 10
ST_MERGED = 11  # the frame last begun measures a coasted frame's counts with its own
N_ST = 12
# Layout of ``cf`` (float64, constants)
CF_STANDSTILL_FRAMES, CF_STANDSTILL_COUNTS, CF_PD_EVERY, CF_STEP_BLOCK = 0, 1, 2, 3
CF_CHUNK_S, CF_WATCH, CF_IDLE, CF_ACCEPT, CF_THR3, CF_MIN_RATE2, CF_STEP_MIN = 4, 5, 6, 7, 8, 9, 10
CF_ISOLATE, CF_COAST = 11, 12
N_CF = 13


@njit(cache=CACHE)
def _write_row(j, t, x, p, stat, thr, dec, sensor, nis, ok, with_calib, rows):
    """Row ``j`` of the output ``rows`` (the arrays of run_frames' ``o_*``, as a tuple):
    pose, twist and their covariances, the gate's numbers, the calibration if estimated."""
    o_t, o_pose, o_cov, o_stat, o_thr, o_dec, o_sensor, o_nis, o_health = rows[:9]
    o_calib, o_has_calib, o_twist, o_twist_cov = rows[9:]
    pose_row(j, t, x, p, POSE, o_t, o_pose, o_cov)
    for a in range(N_TWIST):
        o_twist[j, a] = x[TWIST + a]
        for b in range(N_TWIST):
            o_twist_cov[j, a, b] = p[TWIST + a, TWIST + b]
    o_stat[j] = stat
    o_thr[j] = thr
    o_dec[j] = dec
    o_sensor[j] = sensor
    o_nis[j] = nis
    o_health[j] = ok
    if with_calib:
        for i in range(N_CALIB):
            o_calib[j, i] = x[CALIB + i]
    o_has_calib[j] = with_calib


@njit(cache=CACHE)
def _twist_negligible(x, dt, self_cal, rip_on, k0, psi0, signs, jp, limit):
    """EkfOdometry._twist_negligible: every predicted count of the frame below ``limit``."""
    k = np.empty((N_SENSORS, 2))
    psi = np.empty(N_SENSORS)
    calibration_into(x, k0, psi0, self_cal, rip_on, k, psi)
    hv = np.empty((N_AXES, N_TWIST))
    twist_matrix_into(k, psi, signs, jp, hv)
    rate = np.empty(N_AXES)
    count_rate_into(hv, x, rate)
    for i in range(N_AXES):
        if not abs(rate[i] * dt) < limit:
            return False
    return True


@njit(cache=CACHE)
def _standing(x, p, st, cf, dt, self_cal, rip_on, k0, psi0, signs, jp):
    """A frame without counts: the robot stands (True: the pose held) once
    ``standstill_frames`` such frames in a row find the twist negligible; then its twist
    is zero and the residual's sub-count phase forgotten."""
    st[ST_ZERO_RUN] += 1.0
    if st[ST_STANDING] != 0.0:
        return True
    if st[ST_ZERO_RUN] < cf[CF_STANDSTILL_FRAMES]:
        return False
    if not _twist_negligible(x, dt, self_cal, rip_on, k0, psi0, signs, jp,
                             cf[CF_STANDSTILL_COUNTS]):  # fmt: skip
        return False
    st[ST_STANDING] = 1.0
    for a in range(N_TWIST):
        x[TWIST + a] = 0.0
    st[ST_HAVE_PREV] = 0.0
    for r in range(RESIDUAL, RESIDUAL + N_RESIDUAL):
        for c in range(x.shape[0]):
            p[r, c] = 0.0
            p[c, r] = 0.0
    for r in range(RESIDUAL, RESIDUAL + N_RESIDUAL):
        p[r, r] = _PHASE_UNKNOWN
    return True


@njit(cache=CACHE)
def _positive_definite(p, reduce):
    """EkfOdometry._health's Cholesky test: R P R^T on its strictly positive diagonal."""
    m, n = reduce.shape
    rp = np.zeros((m, n))
    for i in range(m):
        for k in range(n):
            r = reduce[i, k]
            if r != 0.0:
                for j in range(n):
                    rp[i, j] += r * p[k, j]
    pr = np.zeros((m, m))  # rp R^T, over R's few nonzeros per row (most rows pick one state)
    for j in range(m):
        for k in range(n):
            r = reduce[j, k]
            if r != 0.0:
                for i in range(m):
                    pr[i, j] += rp[i, k] * r
    keep = np.empty(m, dtype=np.int64)
    nk = 0
    for i in range(m):
        if pr[i, i] > 0.0:
            keep[nk] = i
            nk += 1
    sub = np.empty((nk, nk))
    for a in range(nk):
        for b in range(nk):
            sub[a, b] = pr[keep[a], keep[b]]
    return cholesky_into(sub, nk, np.empty((nk, nk)))


@njit(cache=CACHE)
def _health(p, reduce, st, cf, quick_ok):
    """EkfOdometry._health after an update: the kernel's cheap check, and the Cholesky
    test every ``pd_check_every_frames`` updates; a failure counted."""
    ok = quick_ok
    if ok and int(st[ST_UPDATES]) % int(cf[CF_PD_EVERY]) == 0:
        ok = _positive_definite(p, reduce)
    if not ok:
        st[ST_HEALTH_FAIL] += 1.0
    st[ST_UPDATES] += 1.0
    return ok


@njit(cache=CACHE)
def _watch_steps(z, zsum, szz, st, cf, ring, x, k0, psi0, signs, jp, rip_on, g_buf, ks_buf):
    """EkfOdometry._watch_steps_tail: the frame's counts into the block sums, a full
    block's second moments into the chunk, a closed chunk into the ring (``ring``: its
    moments, blocks and state). True when the step detector sees a candidate step."""
    for i in range(N_AXES):
        zsum[i] += z[i]
    st[ST_STEP_N] += 1.0
    if st[ST_STEP_N] < cf[CF_STEP_BLOCK]:
        return False
    for a in range(N_AXES):
        for b in range(N_AXES):
            szz[a, b] += zsum[a] * zsum[b]
    st[ST_STEP_BLOCKS] += 1.0
    for i in range(N_AXES):
        zsum[i] = 0.0
    st[ST_STEP_N] = 0.0
    if np.isnan(st[ST_CHUNK_T0]):
        st[ST_CHUNK_T0] = st[ST_T]
        return False
    if st[ST_T] - st[ST_CHUNK_T0] < cf[CF_CHUNK_S]:
        return False
    ring_szz, ring_blocks, ring_st = ring
    candidate = close_chunk(
        ring_szz, ring_blocks, ring_st, szz, st[ST_STEP_BLOCKS], st[ST_T],
        x, k0, psi0, signs, jp, rip_on, cf[CF_MIN_RATE2], cf[CF_STEP_MIN], g_buf, ks_buf,
    )  # fmt: skip
    st[ST_STEP_BLOCKS] = 0.0
    st[ST_CHUNK_T0] = st[ST_T]
    return candidate


@njit(cache=CACHE)
def run_frames(
    j0, n, t_start, t_end, counts, present, intervals,
    x, p, st, cf, prev, rounding, pending, merged_z, reduce, zsum, szz, ring_szz,
    ring_blocks, ring_st, g_buf, ks_buf, self_cal, rip_on, gate_kind,
    k0, psi0, signs, jp, qcal, dist_c2, dirs, cfg, filtered, slow, change2, lin_twist,
    zhat_buf, r_buf, ratios_buf, out, default_intervals,
    o_t, o_pose, o_cov, o_stat, o_thr, o_dec, o_sensor, o_nis, o_health, o_calib, o_has_calib,
    o_twist, o_twist_cov,
):  # fmt: skip
    """Frames ``j0`` to ``n - 1``; returns (the frame it stopped at, EV_*). ``pending``: a
    coasted frame's counts while ``st[ST_PENDING]``; ``merged_z``: a frame's counts with
    them (what frame_step measured when ``st[ST_MERGED]``)."""
    rows = (o_t, o_pose, o_cov, o_stat, o_thr, o_dec, o_sensor, o_nis, o_health, o_calib,
            o_has_calib, o_twist, o_twist_cov)  # fmt: skip
    ring = (ring_szz, ring_blocks, ring_st)
    gated = gate_kind == GATE_PARITY or gate_kind == GATE_DISTANCE  # rows with a statistic
    for j in range(j0, n):
        dt = t_end[j] - t_start[j]
        st[ST_T] = t_end[j]
        merged = st[ST_PENDING] != 0.0
        st[ST_MERGED] = 1.0 if merged else 0.0
        z = counts[j]
        if merged:  # a coasted frame's counts, measured with this frame's
            for i in range(counts.shape[1]):
                merged_z[i] = counts[j, i] + pending[i]
            z = merged_z
            st[ST_PENDING] = 0.0
            st[ST_ZERO_RUN] = 0.0
            st[ST_STANDING] = 0.0
        else:
            if not has_motion(z):
                if _standing(x, p, st, cf, dt, self_cal, rip_on, k0, psi0, signs, jp):
                    _write_row(j, t_end[j], x, p, 0.0, 0.0, cf[CF_IDLE], 0, np.nan, True, False,
                               rows)  # fmt: skip
                    continue
            else:
                st[ST_ZERO_RUN] = 0.0
                st[ST_STANDING] = 0.0
        all_present = present[j, 0] and present[j, 1] and present[j, 2]
        iv = intervals[j]
        if np.isnan(iv[0]):
            iv = default_intervals
        have_prev = st[ST_HAVE_PREV] != 0.0
        code = frame_step(
            x, p, z, dt, iv, self_cal, rip_on, gate_kind, all_present, have_prev, prev,
            rounding, k0, psi0, signs, jp, qcal, dist_c2, dirs, cfg, filtered, slow,
            change2, lin_twist, zhat_buf, r_buf, ratios_buf, out,
        )  # fmt: skip
        if code == ALARM:
            code = alarm_step(
                x, p, z, dt, merged, self_cal, rip_on, gate_kind, k0, psi0, signs, jp, dirs,
                cfg, filtered, slow, change2, r_buf, have_prev, prev, rounding, ratios_buf,
                out,
            )  # fmt: skip
        if code != ACCEPTED:
            return j, EV_FALLBACK
        st[ST_HAVE_PREV] = 1.0
        st[ST_NIS] = out[O_NIS]
        sensor = 0.0
        if out[O_KIND] == KIND_ACCEPT:
            dec = cf[CF_ACCEPT]
            if cf[CF_WATCH] != 0.0 and all_present:
                if _watch_steps(z, zsum, szz, st, cf, ring, x, k0, psi0, signs, jp, rip_on,
                                g_buf, ks_buf):  # fmt: skip
                    return j, EV_CHUNK
        else:
            if out[O_KIND] == KIND_ISOLATE:
                dec, sensor = cf[CF_ISOLATE], out[O_SENSOR]
            else:
                dec = cf[CF_COAST]
            if out[O_PENDING] != 0.0:
                for i in range(z.shape[0]):
                    pending[i] = z[i]
                st[ST_PENDING] = 1.0
        ok = _health(p, reduce, st, cf, out[O_HEALTH] != 0.0)
        stat = out[O_STAT] if gated else 0.0
        thr = cf[CF_THR3] if gated else 0.0
        _write_row(j, t_end[j], x, p, stat, thr, dec, sensor, out[O_NIS], ok, self_cal, rows)
    return n, EV_DONE

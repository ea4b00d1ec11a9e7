"""numba kernel of the EKF's batch path: many frames in one call (estimator.ekf_batch).

:func:`run_frames` does what :meth:`estimator.ekf.EkfOdometry.update` does for the
common frames, frame after frame, with the same arithmetic: the standstill rules (zero
frames, the twist's test, the forgotten phase, the held pose), :func:`frame_step` on
moving frames, the step detector's sums and the health check (the Cholesky test every
``pd_check_every_frames`` updates included); it writes each frame's row. It returns at
the first frame it cannot finish (``EV_*``), for the Python path to do that one.
"""

from __future__ import annotations

import numpy as np

# numba caches run_frames with the kernels below compiled in, keyed on this file alone:
# after editing estimator/_ekf_kernels.py, clear estimator/__pycache__/*.nb[ci]
from trimouse.estimator._ekf_kernels import (  # numba's, after its cache dir is set
    _CACHE,
    ACCEPTED,
    O_HEALTH,
    O_NIS,
    O_STAT,
    calibration_into,
    cholesky_into,
    frame_step,
    has_motion,
    njit,
    pose_row,
    twist_matrix_into,
)
from trimouse.estimator._step_detector_kernels import close_chunk
from trimouse.estimator.noise import PHASE_UNKNOWN_COUNT2 as _PHASE_UNKNOWN
from trimouse.estimator.state import S

EV_DONE = 0  # every frame done
EV_PYTHON = 1  # a deferred frame's counts pending: the whole frame on the Python path
EV_FALLBACK = 2  # frame_step returned FALLBACK: the process model done, Python finishes
EV_CHUNK = 3  # accepted, the step detector sees a candidate step: Python tests it, finishes

# Layout of ``st`` (float64, the filter's per-frame bookkeeping, read and written)
ST_ZERO_RUN, ST_STANDING, ST_HAVE_PREV, ST_UPDATES, ST_HEALTH_FAIL = 0, 1, 2, 3, 4
ST_STEP_N, ST_STEP_BLOCKS, ST_CHUNK_T0, ST_T, ST_NIS, ST_PENDING = 5, 6, 7, 8, 9, 10
N_ST = 11
# Layout of ``cf`` (float64, constants)
CF_STANDSTILL_FRAMES, CF_STANDSTILL_COUNTS, CF_PD_EVERY, CF_STEP_BLOCK = 0, 1, 2, 3
CF_CHUNK_S, CF_WATCH, CF_IDLE, CF_ACCEPT, CF_THR3, CF_MIN_RATE2, CF_STEP_MIN = 4, 5, 6, 7, 8, 9, 10
N_CF = 11

_TW, _CAL, _RIP, _RHO = S.twist.start, S.calib.start, S.ripple.start, S.residual.start


@njit(cache=_CACHE)
def twist_row(j, x, p, o_twist, o_twist_cov):  # noqa: ANN001, ANN202
    """Row ``j``'s body twist x[S.twist] and its covariance, as :func:`pose_row` the pose."""
    for a in range(3):
        o_twist[j, a] = x[_TW + a]
        for b in range(3):
            o_twist_cov[j, a, b] = p[_TW + a, _TW + b]


@njit(cache=_CACHE)
def _twist_negligible(x, dt, self_cal, rip_on, k0, psi0, signs, jp, limit):  # noqa: ANN001, ANN202
    """EkfOdometry._twist_negligible: every predicted count of the frame below ``limit``."""
    k = np.empty((3, 2))
    psi = np.empty(3)
    calibration_into(x, k0, psi0, self_cal, rip_on, k, psi)
    hv = np.empty((6, 3))
    twist_matrix_into(k, psi, signs, jp, hv)
    for i in range(6):
        z = (hv[i, 0] * x[_TW] + hv[i, 1] * x[_TW + 1] + hv[i, 2] * x[_TW + 2]) * dt
        if not abs(z) < limit:
            return False
    return True


@njit(cache=_CACHE)
def _positive_definite(p, reduce):  # noqa: ANN001, ANN202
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


@njit(cache=_CACHE)
def run_frames(  # noqa: ANN201, PLR0913, PLR0912, PLR0915
    j0,
    n,
    t_start,
    t_end,
    counts,
    present,
    intervals,  # noqa: ANN001
    x,
    p,
    st,
    cf,
    prev,
    reduce,
    zsum,
    szz,
    ring_szz,
    ring_blocks,
    ring_st,
    g_buf,
    ks_buf,
    self_cal,
    rip_on,
    gate_kind,  # noqa: ANN001
    k0,
    psi0,
    signs,
    jp,
    qcal,
    dist_c2,
    dirs,
    cfg,
    filtered,
    slow,
    change2,  # noqa: ANN001
    zhat_buf,
    r_buf,
    ratios_buf,
    out,
    default_intervals,  # noqa: ANN001
    o_t,
    o_pose,
    o_cov,
    o_stat,
    o_thr,
    o_dec,
    o_nis,
    o_health,
    o_calib,
    o_has_calib,
    o_twist,
    o_twist_cov,  # noqa: ANN001
):
    """Frames ``j0`` to ``n - 1``; returns (the frame it stopped at, EV_*)."""
    nx = x.shape[0]
    pd_every = int(cf[CF_PD_EVERY])
    for j in range(j0, n):
        if st[ST_PENDING] != 0.0:
            return j, EV_PYTHON
        dt = t_end[j] - t_start[j]
        z = counts[j]
        moving = has_motion(z)
        st[ST_T] = t_end[j]
        if not moving:
            st[ST_ZERO_RUN] += 1.0
            idle = st[ST_STANDING] != 0.0
            if not idle and st[ST_ZERO_RUN] >= cf[CF_STANDSTILL_FRAMES]:
                if _twist_negligible(
                    x, dt, self_cal, rip_on, k0, psi0, signs, jp, cf[CF_STANDSTILL_COUNTS]
                ):
                    idle = True
                    st[ST_STANDING] = 1.0
                    x[_TW] = 0.0
                    x[_TW + 1] = 0.0
                    x[_TW + 2] = 0.0
                    st[ST_HAVE_PREV] = 0.0
                    for r in range(_RHO, _RHO + 6):  # the sub-count phase forgotten
                        for c in range(nx):
                            p[r, c] = 0.0
                            p[c, r] = 0.0
                    for r in range(_RHO, _RHO + 6):
                        p[r, r] = _PHASE_UNKNOWN
            if idle:
                pose_row(j, t_end[j], x, p, o_t, o_pose, o_cov)
                twist_row(j, x, p, o_twist, o_twist_cov)
                o_stat[j] = 0.0
                o_thr[j] = 0.0
                o_dec[j] = cf[CF_IDLE]
                o_nis[j] = np.nan
                o_health[j] = True
                o_has_calib[j] = False
                continue
        else:
            st[ST_ZERO_RUN] = 0.0
            st[ST_STANDING] = 0.0
        all_present = present[j, 0] and present[j, 1] and present[j, 2]
        iv = intervals[j]
        if np.isnan(iv[0]):
            iv = default_intervals
        code = frame_step(
            x, p, z, dt, iv, self_cal, rip_on, gate_kind, all_present,
            st[ST_HAVE_PREV] != 0.0, prev,
            k0, psi0, signs, jp, qcal, dist_c2, dirs, cfg, filtered, slow, change2,
            zhat_buf, r_buf, ratios_buf, out,
        )  # fmt: skip
        if code != ACCEPTED:
            return j, EV_FALLBACK
        st[ST_HAVE_PREV] = 1.0
        st[ST_NIS] = out[O_NIS]
        if cf[CF_WATCH] != 0.0 and all_present:  # EkfOdometry._watch_steps_tail
            for i in range(6):
                zsum[i] += z[i]
            st[ST_STEP_N] += 1.0
            if st[ST_STEP_N] >= cf[CF_STEP_BLOCK]:
                for a in range(6):
                    for b in range(6):
                        szz[a, b] += zsum[a] * zsum[b]
                st[ST_STEP_BLOCKS] += 1.0
                for i in range(6):
                    zsum[i] = 0.0
                st[ST_STEP_N] = 0.0
                if np.isnan(st[ST_CHUNK_T0]):
                    st[ST_CHUNK_T0] = st[ST_T]
                elif st[ST_T] - st[ST_CHUNK_T0] >= cf[CF_CHUNK_S]:
                    candidate = close_chunk(
                        ring_szz, ring_blocks, ring_st, szz, st[ST_STEP_BLOCKS], st[ST_T],
                        x, k0, psi0, signs, jp, rip_on, cf[CF_MIN_RATE2], cf[CF_STEP_MIN],
                        g_buf, ks_buf,
                    )  # fmt: skip
                    st[ST_STEP_BLOCKS] = 0.0
                    st[ST_CHUNK_T0] = st[ST_T]
                    if candidate:
                        return j, EV_CHUNK
        ok = out[O_HEALTH] != 0.0
        if ok and int(st[ST_UPDATES]) % pd_every == 0:
            ok = _positive_definite(p, reduce)
        if not ok:
            st[ST_HEALTH_FAIL] += 1.0
        st[ST_UPDATES] += 1.0
        pose_row(j, t_end[j], x, p, o_t, o_pose, o_cov)
        twist_row(j, x, p, o_twist, o_twist_cov)
        o_stat[j] = out[O_STAT] if gate_kind == 1 else 0.0
        o_thr[j] = cf[CF_THR3] if gate_kind == 1 else 0.0
        o_dec[j] = cf[CF_ACCEPT]
        o_nis[j] = out[O_NIS]
        o_health[j] = ok
        if self_cal:
            for i in range(9):
                o_calib[j, i] = x[_CAL + i]
            o_has_calib[j] = True
        else:
            o_has_calib[j] = False
    return n, EV_DONE

"""numba kernels of the per-frame least squares (estimator.lsq): one frame
(:func:`lsq_frame`, which :meth:`LeastSquaresOdometry.update` calls for its common
frames) and many (:func:`run_frames`, the batch path). The common frame: every sensor
present, and the parity gate accepting (or no gate). Any other frame returns FALLBACK
with nothing changed, and the numpy path does it (the gate object decides).

The arithmetic is the numpy path's (estimator.noise.CountNoise.variance, the weighted
normal equations, the SE(2) step) up to the order of sums; both replay paths call these
same kernels, so they agree to the bit.
"""

from __future__ import annotations

import math

import numpy as np
from trimouse.estimator._batch_rows import has_motion, pose_row
from trimouse.estimator._jit import CACHE, njit
from trimouse.estimator._kernel_layout import N_AXES, N_TWIST
from trimouse.estimator._linalg_kernels import cholesky_inverse_into, quadratic_form
from trimouse.estimator._se2_kernels import se2_step
from trimouse.estimator.gate import RATIO_CAP
from trimouse.estimator.noise import INTERPOLATED as _INTERPOLATED
from trimouse.estimator.noise import PHASE_UNKNOWN_COUNT2 as _PHASE_UNKNOWN
from trimouse.estimator.noise import SPARSE_GAIN as _SPARSE_GAIN
from trimouse.estimator.records import N_SENSORS

ACCEPTED, FALLBACK = 0, 1
EV_DONE, EV_PYTHON = 0, 1
_N_RELATIONS = N_SENSORS  # parity relations, one per sensor left out
_N_POSE = 3  # the pose (x_mm, y_mm, phi_rad), the filter's whole state
# Layout of ``nz`` (float64): the noise model's constants (estimator.noise.CountNoise)
N_QUANT2, N_FLOOR, N_JITTER, N_WEIGHT_TIME, N_THR3, N_THR1, N_MEMORY = 0, 1, 2, 3, 4, 5, 6
N_NZ = 7
# Layout of ``st`` (float64): the filter's state besides arrays
S_HAVE_MEAN, S_STAT = 0, 1


@njit(cache=CACHE)
def _variance(z_pred, z_meas, dt, iv, nz, dist_c2, k0, out):
    """CountNoise.variance(z_pred, z_meas, None, dt, iv) into ``out`` (6,)."""
    half = nz[N_QUANT2] * 0.5
    sparse = max(_PHASE_UNKNOWN - half, 0.0)
    jitter = nz[N_JITTER]
    floor = nz[N_FLOOR]
    for i in range(N_AXES):
        a = abs(z_pred[i])
        m = max(a, abs(z_meas[i]))
        sparseness = max(1.0 - _SPARSE_GAIN * (a * (iv[i // 2] / dt)), 0.0)
        edge = min(m, half + sparse * sparseness) + floor
        if jitter != 0.0:
            kept = _INTERPOLATED + (1.0 - _INTERPOLATED) * sparseness
            edge += kept * (jitter / dt * a) ** 2
        s = i // 2
        travel = math.hypot(z_pred[2 * s] / k0[s, 0], z_pred[2 * s + 1] / k0[s, 1])
        out[i] = 2.0 * edge - floor + dist_c2[i] * travel


@njit(cache=CACHE)
def _congruence(a, w, out):
    """out = A diag(w) A^T for A (m, 6): a covariance carried through a linear map."""
    m = a.shape[0]
    for j in range(m):
        for k in range(m):
            v = 0.0
            for i in range(N_AXES):
                v += a[j, i] * w[i] * a[k, i]
            out[j, k] = v


@njit(cache=CACHE)
def _mean_magnitudes_into(z, dt, have_mean, mean_abs, weight_time_s, mean):
    """The axes' mean count magnitudes, the weights' (LeastSquaresOdometry.update)."""
    if not have_mean:
        for i in range(N_AXES):
            mean[i] = abs(z[i])
    else:
        lam = math.exp(-dt / weight_time_s)
        for i in range(N_AXES):
            mean[i] = lam * mean_abs[i] + (1.0 - lam) * abs(z[i])


@njit(cache=CACHE)
def _parity_test(z, b, var, nz, ratios):
    """ParityGate.test with every sensor present, its accept branch: returns (accepted,
    statistic) and the leave-one-out ratios into ``ratios``."""
    r = np.zeros(_N_RELATIONS)
    for j in range(_N_RELATIONS):
        for i in range(N_AXES):
            r[j] += b[j, i] * z[i]
    c = np.empty((_N_RELATIONS, _N_RELATIONS))
    _congruence(b, var, c)
    ci = np.empty((_N_RELATIONS, _N_RELATIONS))
    if not cholesky_inverse_into(c, _N_RELATIONS, ci):
        return False, 0.0
    stat = quadratic_form(r, ci, _N_RELATIONS)
    if not stat <= nz[N_THR3]:
        return False, stat
    for j in range(_N_RELATIONS):
        ratios[j] = r[j] * r[j] / (c[j, j] * nz[N_THR1])
    return True, stat


@njit(cache=CACHE)
def _weighted_twist(z, hv, weight_var, var, u, cov):
    """The weighted normal equations: u = (H^T W H)^-1 H^T W z into ``u`` and its
    covariance under the counts' variance ``var`` into ``cov``; False if singular."""
    a = np.zeros((N_TWIST, N_TWIST))
    for m in range(N_TWIST):
        for n in range(N_TWIST):
            v = 0.0
            for i in range(N_AXES):
                v += hv[i, m] * hv[i, n] / weight_var[i]
            a[m, n] = v
    ai = np.empty((N_TWIST, N_TWIST))
    if not cholesky_inverse_into(a, N_TWIST, ai):
        return False
    gain = np.zeros((N_TWIST, N_AXES))
    for m in range(N_TWIST):
        for i in range(N_AXES):
            v = 0.0
            for n in range(N_TWIST):
                v += ai[m, n] * hv[i, n]
            gain[m, i] = v / weight_var[i]
    for m in range(N_TWIST):
        for i in range(N_AXES):
            u[m] += gain[m, i] * z[i]
    _congruence(gain, var, cov)
    return True


@njit(cache=CACHE)
def lsq_frame(
    z, dt, iv, gated, b, nz, dist_c2, k0, hv,
    mean_abs, filtered, st, pose, p, last_u, last_cov,
):  # fmt: skip
    """One moving frame with every sensor present (module docstring), ``gated`` 0 (no
    gate) or 1 (parity); ACCEPTED with the state moved on, or FALLBACK with nothing
    changed."""
    mean = np.empty(N_AXES)
    _mean_magnitudes_into(z, dt, st[S_HAVE_MEAN] != 0.0, mean_abs, nz[N_WEIGHT_TIME], mean)
    weight_var = np.empty(N_AXES)
    var = np.empty(N_AXES)
    _variance(mean, mean, dt, iv, nz, dist_c2, k0, weight_var)
    _variance(mean, z, dt, iv, nz, dist_c2, k0, var)
    ratios = np.empty(_N_RELATIONS)
    stat = 0.0
    if gated == 1:  # accept, or leave it to the gate object
        accepted, stat = _parity_test(z, b, var, nz, ratios)
        if not accepted:
            return FALLBACK
    u = np.zeros(N_TWIST)
    cov = np.empty((N_TWIST, N_TWIST))
    if not _weighted_twist(z, hv, weight_var, var, u, cov):
        return FALLBACK
    # committed from here on
    if gated == 1:
        lam_g = nz[N_MEMORY]
        for j in range(_N_RELATIONS):
            filtered[j] = lam_g * filtered[j] + (1.0 - lam_g) * min(ratios[j], RATIO_CAP)
    st[S_STAT] = stat
    st[S_HAVE_MEAN] = 1.0
    for i in range(N_AXES):
        mean_abs[i] = mean[i]
    for m in range(N_TWIST):
        last_u[m] = u[m]
        for n in range(N_TWIST):
            last_cov[m, n] = cov[m, n]
    move(u, cov, pose, p)
    return ACCEPTED


@njit(cache=CACHE)
def move(u, cov, pose, p):
    """LeastSquaresOdometry._move: pose (+)= exp(u), P <- Fp P Fp^T + Fu cov Fu^T."""
    ux, uy, th = u[0], u[1], u[2]
    phi = pose[2]
    fp = np.empty((_N_POSE, _N_POSE))
    fu = np.empty((_N_POSE, _N_POSE))
    dx, dy, c, s = se2_step(ux, uy, th, phi, fp, fu)
    pn = np.zeros((_N_POSE, _N_POSE))
    for i in range(_N_POSE):
        for j in range(_N_POSE):
            v = 0.0
            for k in range(_N_POSE):
                for m in range(_N_POSE):
                    v += fp[i, k] * p[k, m] * fp[j, m] + fu[i, k] * cov[k, m] * fu[j, m]
            pn[i, j] = v
    for i in range(_N_POSE):
        for j in range(_N_POSE):
            p[i, j] = pn[i, j]
    pose[0] = pose[0] + c * dx - s * dy
    pose[1] = pose[1] + s * dx + c * dy
    pose[2] = phi + th


@njit(cache=CACHE)
def _rest(dt, st, nz, mean_abs, last_u, last_cov):
    """Nothing moved: the mean magnitudes decay, no displacement."""
    if st[S_HAVE_MEAN] != 0.0:
        decay = math.exp(-dt / nz[N_WEIGHT_TIME])
        for i in range(N_AXES):
            mean_abs[i] = mean_abs[i] * decay
    for m in range(N_TWIST):
        last_u[m] = 0.0
        for k in range(N_TWIST):
            last_cov[m, k] = 0.0


@njit(cache=CACHE)
def run_frames(
    j0, n, t_start, t_end, counts, present, intervals, default_iv,
    gated, b, nz, dist_c2, k0, hv, mean_abs, filtered, st, pose, p, last_u, last_cov,
    idle_code, accept_code, o_t, o_pose, o_cov, o_stat, o_thr, o_dec,
):  # fmt: skip
    """Frames ``j0`` to ``n - 1`` (LeastSquaresOdometry.update each); returns (the frame it
    stopped at, EV_*)."""
    for j in range(j0, n):
        dt = t_end[j] - t_start[j]
        z = counts[j]
        if not has_motion(z):
            _rest(dt, st, nz, mean_abs, last_u, last_cov)
            o_stat[j] = 0.0
            o_thr[j] = 0.0
            o_dec[j] = idle_code
        else:
            if gated == 2 or not (present[j, 0] and present[j, 1] and present[j, 2]):
                return j, EV_PYTHON  # the distance gate, an absent sensor: the numpy path
            iv = intervals[j]
            if np.isnan(iv[0]):
                iv = default_iv
            code = lsq_frame(
                z, dt, iv, gated, b, nz, dist_c2, k0, hv,
                mean_abs, filtered, st, pose, p, last_u, last_cov,
            )  # fmt: skip
            if code != ACCEPTED:
                return j, EV_PYTHON
            o_stat[j] = st[S_STAT]
            o_thr[j] = nz[N_THR3]
            o_dec[j] = accept_code
        pose_row(j, t_end[j], pose, p, 0, o_t, o_pose, o_cov)
    return n, EV_DONE

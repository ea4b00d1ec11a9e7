"""numba kernels of the EKF's frame after a gate's alarm (see :mod:`estimator._ekf_kernels`):
the isolation's covariance and leave-one-out statistics, the choice of the faulty sensor
(the parity gate's, or the thesis's distance rule's), the update without it and the
residual rows a left-out sensor loses. The numpy path's arithmetic
(:meth:`estimator.gate.ParityGate.test`, :meth:`estimator.gate.DistanceGate.test`,
:class:`estimator.ekf.gate_update.GateUpdate`, ``MotionPrior._isolation_cov``) up to
summation order."""

from __future__ import annotations

import numpy as np
from trimouse.estimator._ekf_kernel_update import joseph_update
from trimouse.estimator._jit import CACHE, njit
from trimouse.estimator._kernel_layout import N_AXES, N_TWIST, RESIDUAL, is_calib, is_ripple
from trimouse.estimator._linalg_kernels import cholesky_inverse_into, quadratic_form
from trimouse.estimator.gate import RECENT_RATIO
from trimouse.estimator.noise import PHASE_UNKNOWN_COUNT2 as _PHASE_UNKNOWN
from trimouse.estimator.records import N_SENSORS

N_KEPT = N_AXES - 2  # the axes of the two sensors an isolation keeps
NO_SENSOR = -1


@njit(cache=CACHE, inline="always")
def kept_axis(j, a):
    """The ``a``-th (0-3) count axis that leaves sensor ``j`` out."""
    return a if a < 2 * j else a + 2


@njit(cache=CACHE)
def isolation_cov_into(sm, hv, dt, limits, change2, gain, floor2, iso):
    """S with the twist's prior narrowed to what the twist has been doing
    (MotionPrior._isolation_cov): S - G diag(lim - narrow) G^T, G = H_v T,
    narrow = clip(gain x recent change, floor2 x lim, lim)."""
    d = np.empty(N_TWIST)
    for a in range(N_TWIST):
        lim = (limits[a] * dt) ** 2
        d[a] = lim - min(max(gain * change2[a], floor2 * lim), lim)
    for i in range(N_AXES):
        for l in range(N_AXES):
            v = 0.0
            for a in range(N_TWIST):
                v += (hv[i, a] * dt) * d[a] * (hv[l, a] * dt)
            iso[i, l] = sm[i, l] - v
    return iso


@njit(cache=CACHE)
def leave_one_out_into(y, iso, t):
    """T_j (3,) into ``t``: the innovation statistic of the four counts without sensor j
    (ParityGate.leave_one_out); False when a covariance is not positive definite."""
    sub = np.empty((N_KEPT, N_KEPT))
    inv = np.empty((N_KEPT, N_KEPT))
    yk = np.empty(N_KEPT)
    for j in range(N_SENSORS):
        for a in range(N_KEPT):
            yk[a] = y[kept_axis(j, a)]
            for b in range(N_KEPT):
                sub[a, b] = iso[kept_axis(j, a), kept_axis(j, b)]
        if not cholesky_inverse_into(sub, N_KEPT, inv):
            return False
        t[j] = quadratic_form(yk, inv, N_KEPT)
    return True


@njit(cache=CACHE)
def faulty_sensor(t, ratios, previous, threshold4, margin):
    """The faulty sensor (0-based) or NO_SENSOR (ParityGate.isolate, then
    ParityGate._isolate_by_parity): the one hypothesis that clearly explains the counts,
    else the one sensor whose leave-one-out relation passes, ties broken by the filtered
    ratios ``previous``."""
    best = 0
    for j in range(1, N_SENSORS):
        if t[j] < t[best]:
            best = j
    second = np.inf
    for j in range(N_SENSORS):
        if j != best and t[j] < second:
            second = t[j]
    if t[best] <= threshold4 and second - t[best] >= margin:
        return best
    n_pass = 0
    for j in range(N_SENSORS):
        if ratios[j] <= 1.0:
            n_pass += 1
    found = NO_SENSOR
    n_found = 0
    for j in range(N_SENSORS):
        if ratios[j] <= 1.0 and (n_pass == 1 or previous[j] < RECENT_RATIO):
            found = j
            n_found += 1
    return found if n_found == 1 else NO_SENSOR


@njit(cache=CACHE)
def distance_faulty_sensor(rr, limit_mm):
    """The sensor the thesis's rule isolates (DistanceGate.test): the one shared by the two
    failing pairs (relation j is the pair without sensor j, so: the one relation that
    passed); NO_SENSOR when one or three pairs fail."""
    found = NO_SENSOR
    n_fail = 0
    for j in range(N_SENSORS):
        if abs(rr[j]) > limit_mm:
            n_fail += 1
        else:
            found = j
    return found if n_fail == 2 else NO_SENSOR


@njit(cache=CACHE)
def update_without(x, p, y, sm, b, j, self_cal, rip_on):
    """The update with the four counts of the sensors other than ``j``
    (GateUpdate._measurement_update): K = P[:, rho_kept] S_kept^-1, the calibration's and
    the ripple's rows from the one parity relation of the other two alone, the Joseph
    form's thin product (:func:`joseph_update`, the gain's columns of sensor j zero).
    Returns the NIS of the four counts, NaN when S_kept is not positive definite (nothing
    changed then)."""
    n = x.shape[0]
    sr = np.empty((N_KEPT, N_KEPT))
    yr = np.empty(N_KEPT)
    for a in range(N_KEPT):
        yr[a] = y[kept_axis(j, a)]
        for c in range(N_KEPT):
            sr[a, c] = sm[kept_axis(j, a), kept_axis(j, c)]
    si = np.empty((N_KEPT, N_KEPT))
    if not cholesky_inverse_into(sr, N_KEPT, si):
        return np.nan
    nis = quadratic_form(yr, si, N_KEPT)
    # K as six columns, the left-out sensor's zero: the six-row Joseph product (and K y)
    # is then the four rows' exactly, each zero column's term an exact zero
    kg = np.zeros((n, N_AXES))
    for i in range(n):
        for a in range(N_KEPT):
            v = 0.0
            for c in range(N_KEPT):
                v += p[i, RESIDUAL + kept_axis(j, c)] * si[c, a]
            kg[i, kept_axis(j, a)] = v
    bu = np.empty(N_KEPT)  # relation j: the pair of the two sensors kept
    for a in range(N_KEPT):
        bu[a] = b[j, kept_axis(j, a)]
    cu = 0.0
    for a in range(N_KEPT):
        for c in range(N_KEPT):
            cu += bu[a] * sr[a, c] * bu[c]
    for i in range(n):
        if not ((self_cal and is_calib(i)) or (rip_on and is_ripple(i))):
            continue
        cb = 0.0
        for a in range(N_KEPT):
            cb += p[i, RESIDUAL + kept_axis(j, a)] * bu[a]
        for a in range(N_KEPT):
            kg[i, kept_axis(j, a)] = cb * (bu[a] / cu)
    joseph_update(x, p, kg, sm, y)
    return nis


@njit(cache=CACHE)
def forget_axis(x, p, axis):
    """Count axis ``axis`` loses its sub-count phase (EkfOdometry._forget_phase): its
    residual restarts at 0 with variance 1/12, uncorrelated."""
    r = RESIDUAL + axis
    x[r] = 0.0
    for c in range(x.shape[0]):
        p[r, c] = 0.0
        p[c, r] = 0.0
    p[r, r] = _PHASE_UNKNOWN

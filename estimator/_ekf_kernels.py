r"""numba kernel of the EKF's per-frame hot path (see :mod:`estimator.ekf`).

One call, :func:`frame_step`, does a whole moving frame on plain float64 arrays, in place:
the process model (:mod:`estimator._ekf_kernel_predict`), the innovation and its
covariance, the parity test's statistic and leave-one-out ratios, and, in the common case
(all three sensors present, the parity test accepts, or no gate), the Joseph update with
all six rows (:mod:`estimator._ekf_kernel_update`), the re-anchoring of the count
residual, the pose propagation (:mod:`estimator._ekf_kernel_pose`) and the cheap health
check. Anything else (isolation, coasting, an absent sensor, the distance gate, a non-PD
innovation covariance) returns after the process model with :data:`FALLBACK`, and
:class:`~estimator.ekf.EkfOdometry` finishes the frame on its numpy path with the gate
object (the decisions stay in :mod:`estimator.gate`). The arithmetic is the numpy path's,
operation for operation up to summation order (tested to 1e-9 against it and against
filterpy).

Why numba: a frame is ~40 small numpy calls on the state's covariance, each ~1-3 us of
call overhead, against a budget of 50 us per frame (20,000 frames/s on one core).
The compile (a few seconds) is cached on the first run on a machine; on a read-only
system the cache goes to a temporary folder, or is skipped (see
:func:`estimator.numba_cache_usable`).
"""

from __future__ import annotations

import math

import numpy as np
from trimouse.estimator._ekf_kernel_model import (
    calibration_into,
    count_rate_into,
    twist_matrix_into,
)
from trimouse.estimator._ekf_kernel_pose import propagate_pose
from trimouse.estimator._ekf_kernel_predict import (
    add_process_noise,
    count_jacobian_into,
    count_variance_into,
    decay_ripple,
    linearisation_counts_into,
    predict_residual,
    residual_process_variance_into,
)
from trimouse.estimator._ekf_kernel_update import (
    N_RELATIONS,
    gain_into,
    innovation_into,
    joseph_update,
    leave_one_out_ratios_into,
    parity_matrix_into,
    parity_moments_into,
)
from trimouse.estimator._jit import CACHE, njit
from trimouse.estimator._kernel_layout import (
    N_AXES,
    N_MOTION,
    N_TWIST,
    RESIDUAL,
    TWIST,
)
from trimouse.estimator._linalg_kernels import cholesky_inverse_into, quadratic_form
from trimouse.estimator.records import N_SENSORS

ACCEPTED = 0  # the frame is done: update, pose, health
FALLBACK = 1  # only the process model was applied: the caller finishes the frame

GATE_NONE, GATE_PARITY, GATE_OTHER = 0, 1, 2  # frame_step's gate_kind

# Layout of ``cfg`` (float64 vector), built by EkfOdometry.
C_AMAX, C_ALPHAMAX, C_RADIUS, C_RIP_VAR, C_JITTER, C_INTERP = 0, 1, 2, 3, 4, 5
C_QUANT2, C_THR3, C_THR1, C_MEMORY, C_STEP_WINDOW, C_FLOOR, C_RIP_LEN = 7, 8, 9, 10, 11, 12, 13
C_CHANGE_MEMORY, C_LIN_TAU = 14, 15
N_CFG = 16
# Layout of ``out`` (float64 vector).
O_STAT, O_NIS, O_HEALTH = 0, 1, 2
N_OUT = 3

_CAP = 4.0  # as estimator.gate: cap of a test ratio inside the filtered ratios
_STEP_CAP = 4.0  # as EkfOdometry._watch_steps


@njit(cache=CACHE)
def _remember_ratios(filtered, slow, ratios, dt, self_cal, memory, step_window_s):
    """The gate accepted: its memory of the leave-one-out ratios, and the step detector's."""
    for j in range(N_RELATIONS):
        filtered[j] = memory * filtered[j] + (1.0 - memory) * min(ratios[j], _CAP)
    if self_cal:
        lam = math.exp(-dt / max(step_window_s, dt))
        for j in range(N_RELATIONS):
            slow[j] = lam * slow[j] + (1.0 - lam) * min(ratios[j], _STEP_CAP)


@njit(cache=CACHE)
def _track_twist_change(change2, x, prior_twist, dt, memory_s):
    """The twist's recent change (EkfOdometry._isolation_cov): its exponential mean square."""
    lam = math.exp(-dt / memory_s)
    for a in range(N_TWIST):
        change2[a] = lam * change2[a] + (1.0 - lam) * (x[TWIST + a] - prior_twist[a]) ** 2


@njit(cache=CACHE)
def _healthy(x, p):
    """The cheap health check: the state and covariance finite, P's diagonal non-negative."""
    n = x.shape[0]
    tot = 0.0
    dmin = np.inf
    for i in range(n):
        tot += x[i]
        for j in range(n):
            tot += p[i, j]
        if p[i, i] < dmin:
            dmin = p[i, i]
    return math.isfinite(tot) and dmin >= 0.0


@njit(cache=CACHE)
def _predict(x, p, z, dt, interval, self_cal, rip_on, have_prev, prev_rate, k0, psi0, signs,
             jp, qcal, dist_c2, cfg, lin_twist, k, psi, hv, zhat_out, r_out):  # fmt: skip
    """The process model: ripple, calibration and H_v (into ``k``, ``psi``, ``hv``), the
    process noise, the predicted counts (into ``zhat_out``), their variance (``r_out``)
    and the count residual's prediction."""
    if rip_on:
        decay_ripple(x, p, jp, dt, cfg[C_RIP_LEN], cfg[C_RIP_VAR])
    calibration_into(x, k0, psi0, self_cal, rip_on, k, psi)
    twist_matrix_into(k, psi, signs, jp, hv)
    add_process_noise(p, x, dt, self_cal, qcal, cfg[C_AMAX], cfg[C_ALPHAMAX], cfg[C_RADIUS])
    zrate = np.empty(N_AXES)
    count_rate_into(hv, x, zrate)
    for i in range(N_AXES):
        zhat_out[i] = zrate[i] * dt
    zlin = np.empty(N_AXES)
    linearisation_counts_into(hv, x, dt, cfg[C_LIN_TAU], zhat_out, lin_twist, zlin)
    g = np.zeros((N_AXES, N_MOTION))
    count_jacobian_into(hv, k, signs, zhat_out, zlin, dt, self_cal, rip_on, g)
    q_rho = np.empty(N_AXES)
    residual_process_variance_into(zhat_out, k0, dist_c2, q_rho)
    use_interp = have_prev and cfg[C_INTERP] != 0.0 and dt > 0
    count_variance_into(
        zhat_out, zrate, z, interval, dt, prev_rate, use_interp,
        cfg[C_QUANT2], cfg[C_FLOOR], cfg[C_JITTER], cfg[C_INTERP], r_out,
    )  # fmt: skip
    predict_residual(x, p, g, q_rho, zhat_out)


@njit(cache=CACHE)
def frame_step(
    x, p, z, dt, interval, self_cal, rip_on, gate_kind, all_present, have_prev, prev_rate,
    k0, psi0, signs, jp, qcal, dist_c2, dirs, cfg, filtered, slow, change2, lin_twist,
    zhat_out, r_out, ratios_out, out,
):  # fmt: skip
    """One frame; returns ACCEPTED or FALLBACK (module docstring).

    gate_kind: GATE_NONE, GATE_PARITY, or GATE_OTHER (always FALLBACK after the process
    model). ``prev_rate`` (6,) is read (the previous frame's predicted count rate, when
    ``have_prev``) and, on ACCEPTED, overwritten with this frame's. ``filtered`` (the
    gate's filtered ratios) and ``slow`` (the step detector's) are updated on ACCEPTED.
    """
    prior_twist = x[TWIST : TWIST + N_TWIST].copy()
    k = np.empty((N_SENSORS, 2))
    psi = np.empty(N_SENSORS)
    hv = np.empty((N_AXES, N_TWIST))
    _predict(x, p, z, dt, interval, self_cal, rip_on, have_prev, prev_rate, k0, psi0, signs,
             jp, qcal, dist_c2, cfg, lin_twist, k, psi, hv, zhat_out, r_out)  # fmt: skip
    if gate_kind == GATE_OTHER or not all_present:
        return FALLBACK
    y = np.empty(N_AXES)
    sm = np.empty((N_AXES, N_AXES))
    innovation_into(x, p, z, r_out, y, sm)
    # the parity relations and their covariance: the parity test's accept branch
    # (estimator.gate.ParityGate.test), and the gain of the states learnt from parity alone
    b = np.zeros((N_RELATIONS, N_AXES))
    parity_matrix_into(k, psi, signs, dirs, b)
    rr = np.zeros(N_RELATIONS)
    cc = np.zeros((N_RELATIONS, N_RELATIONS))
    parity_moments_into(b, y, sm, rr, cc)
    ci = np.empty((N_RELATIONS, N_RELATIONS))
    if not cholesky_inverse_into(cc, N_RELATIONS, ci):
        return FALLBACK
    if gate_kind == GATE_PARITY:
        out[O_STAT] = quadratic_form(rr, ci, N_RELATIONS)
        if not out[O_STAT] <= cfg[C_THR3]:
            return FALLBACK
        leave_one_out_ratios_into(rr, cc, cfg[C_THR1], ratios_out)
    si = np.empty((N_AXES, N_AXES))
    if not cholesky_inverse_into(sm, N_AXES, si):
        return FALLBACK
    if gate_kind == GATE_PARITY:
        _remember_ratios(filtered, slow, ratios_out, dt, self_cal, cfg[C_MEMORY],
                         cfg[C_STEP_WINDOW])  # fmt: skip
    out[O_NIS] = quadratic_form(y, si, N_AXES)
    kg = np.empty((x.shape[0], N_AXES))
    gain_into(p, si, b, ci, self_cal, rip_on, kg)
    joseph_update(x, p, kg, sm, y)
    for i in range(N_AXES):  # re-anchor the residual on the counts
        x[RESIDUAL + i] -= z[i]
    _track_twist_change(change2, x, prior_twist, dt, cfg[C_CHANGE_MEMORY])
    propagate_pose(x, p, dt, rip_on)
    count_rate_into(hv, x, prev_rate)
    out[O_HEALTH] = 1.0 if _healthy(x, p) else 0.0
    return ACCEPTED

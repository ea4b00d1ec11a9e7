r"""numba kernels of the EKF's per-frame hot path (see :mod:`estimator.ekf`).

One call, :func:`frame_step`, does a whole moving frame on plain float64 arrays, in place:
the process model (:mod:`estimator._ekf_kernel_predict`), the innovation and its
covariance, the gate's test (the parity statistic and its leave-one-out ratios, or the
thesis's distance rule), and, when the test passes (all three sensors present) or there
is no gate, the Joseph update with all six rows (:mod:`estimator._ekf_kernel_update`), the
re-anchoring of the count residual, the pose propagation (:mod:`estimator._ekf_kernel_pose`)
and the cheap health check. When the test alarms it returns :data:`ALARM` after the
process model, and :func:`alarm_step` finishes the frame: the isolation and the update
without the faulty sensor, or the coast (:mod:`estimator._ekf_kernel_alarm`); a second
call, so that the common frame's code is no larger for it. Anything else (a sensor
absent, another gate, a covariance not positive definite) returns after the process
model with :data:`FALLBACK`, and :class:`~estimator.ekf.EkfOdometry` finishes the frame on
its numpy path with the gate object. The arithmetic is the numpy path's, operation for
operation up to summation order (tested to 1e-9 against it and against filterpy).

Why numba: a frame is ~40 small numpy calls on the state's covariance, each ~1-3 us of
call overhead, against a budget of 50 us per frame (20,000 frames/s on one core); an alarm
frame on the numpy path costs ~0.3 ms, which a faulty log or a gate sweep at a high
false-alarm probability meets thousands of times.
The compile (a few seconds) is cached on the first run on a machine; on a read-only
system the cache goes to a temporary folder, or is skipped (see
:func:`estimator.numba_cache_usable`).
"""

from __future__ import annotations

import math

import numpy as np
from trimouse.estimator._ekf_kernel_alarm import (
    NO_SENSOR,
    distance_faulty_sensor,
    faulty_sensor,
    forget_axis,
    isolation_cov_into,
    leave_one_out_into,
    update_without,
)
from trimouse.estimator._ekf_kernel_model import (
    calibration_into,
    count_rate_into,
    count_rate_of,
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
    innovation_and_parity,
    joseph_update,
    leave_one_out_ratios_into,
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
from trimouse.estimator.gate import RATIO_CAP
from trimouse.estimator.records import N_SENSORS

ACCEPTED = 0  # the frame is done (whatever the gate decided): update, pose, health
FALLBACK = 1  # only the process model was applied: the caller finishes the frame
ALARM = 2  # the process model applied, the gate's test alarmed: alarm_step finishes it

GATE_NONE, GATE_PARITY, GATE_OTHER, GATE_DISTANCE = 0, 1, 2, 3  # frame_step's gate_kind

# Layout of ``cfg`` (float64 vector), built by EkfOdometry.
C_AMAX, C_ALPHAMAX, C_RADIUS, C_RIP_VAR, C_JITTER, C_INTERP, C_PERSIST = 0, 1, 2, 3, 4, 5, 6
C_QUANT2, C_THR3, C_THR1, C_MEMORY, C_STEP_WINDOW, C_FLOOR, C_RIP_LEN = 7, 8, 9, 10, 11, 12, 13
C_CHANGE_MEMORY, C_LIN_TAU, C_THR4, C_MARGIN, C_ISO_FLOOR2, C_ISO_GAIN = 14, 15, 16, 17, 18, 19
C_REVERSAL2, C_HALF_BAND = 20, 21
N_CFG = 22
# C_THR3: the gate's threshold, the parity test's (3 dof) or the distance rule's limit (mm)
# Layout of ``out`` (float64 vector): the parity statistic, the NIS (NaN: no update), the
# cheap health check, the gate's decision (KIND_*), the isolated sensor (1-based, 0 for
# none), and 1 when a coast defers the frame's counts to the next frame.
O_STAT, O_NIS, O_HEALTH, O_KIND, O_SENSOR, O_PENDING = 0, 1, 2, 3, 4, 5
N_OUT = 6
KIND_ACCEPT, KIND_ISOLATE, KIND_COAST = 0, 1, 2


@njit(cache=CACHE)
def _remember_gate_ratios(filtered, ratios, memory):
    """The gate tested three sensors: its memory of the leave-one-out ratios."""
    for j in range(N_RELATIONS):
        filtered[j] = memory * filtered[j] + (1.0 - memory) * min(ratios[j], RATIO_CAP)


@njit(cache=CACHE)
def _remember_step_ratios(slow, ratios, dt, step_window_s):
    """A frame with the parity relations updated the calibration: the step detector's
    slow memory of the ratios (EkfOdometry._watch_steps)."""
    lam = math.exp(-dt / max(step_window_s, dt))
    for j in range(N_RELATIONS):
        slow[j] = lam * slow[j] + (1.0 - lam) * min(ratios[j], RATIO_CAP)


@njit(cache=CACHE)
def _track_twist_change(change2, x, prior_twist, dt, memory_s):
    """The twist's recent change (EkfOdometry._isolation_cov): its exponential mean square."""
    lam = math.exp(-dt / memory_s)
    for a in range(N_TWIST):
        change2[a] = lam * change2[a] + (1.0 - lam) * (x[TWIST + a] - prior_twist[a]) ** 2


@njit(cache=CACHE)
def _healthy(x, p):
    """The cheap health check: the state and covariance finite, P's diagonal non-negative
    (a sum is finite when its terms are, short of overflow: four sums side by side)."""
    n = x.shape[0]
    t0 = t1 = t2 = t3 = 0.0
    dmin = np.inf
    for i in range(n):
        t0 += x[i]
        j = 0
        while j + 3 < n:
            t0 += p[i, j]
            t1 += p[i, j + 1]
            t2 += p[i, j + 2]
            t3 += p[i, j + 3]
            j += 4
        while j < n:
            t1 += p[i, j]
            j += 1
        if p[i, i] < dmin:
            dmin = p[i, i]
    return math.isfinite(t0 + t1 + t2 + t3) and dmin >= 0.0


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
        cfg[C_QUANT2], cfg[C_FLOOR], cfg[C_JITTER], cfg[C_INTERP], q_rho, cfg[C_PERSIST],
        r_out,
    )  # fmt: skip
    predict_residual(x, p, g, q_rho, zhat_out)


@njit(cache=CACHE)
def carry_count_rate(hv, x, p, dt, have_prev, reversal2, half_band, prev_rate, rounding,
                     anchored):  # fmt: skip
    """The frame's posterior count rate into ``prev_rate``; an axis whose rate changed
    sign since the previous frame's gets ``reversal2`` on its residual's variance. Each
    axis's mean rounding remainder (``rounding[:6]``) moves with its travel, the counts it
    was re-anchored on (``anchored``; NaN: its phase was lost, the posterior rate's
    travel) plus the change of its residual since the previous frame's end
    (``rounding[6:]``), within [-half_band, half_band], the residual taking the change and
    its square on its variance (EkfOdometry._carry_count_rate: the mouse's rounding
    changes side)."""
    for i in range(N_AXES):
        new = count_rate_of(hv, x, i)
        if have_prev and new * prev_rate[i] < 0.0:
            p[RESIDUAL + i, RESIDUAL + i] += reversal2
        prev_rate[i] = new
        rho = x[RESIDUAL + i]
        if np.isnan(anchored[i]):
            travel = new * dt
        else:
            travel = rho - rounding[N_AXES + i] + anchored[i]
        moved = min(max(rounding[i] + travel, -half_band), half_band)
        shift = moved - rounding[i]
        p[RESIDUAL + i, RESIDUAL + i] += shift * shift
        rho -= shift
        x[RESIDUAL + i] = rho
        rounding[i] = moved
        rounding[N_AXES + i] = rho


@njit(cache=CACHE)
def frame_step(
    x, p, z, dt, interval, self_cal, rip_on, gate_kind, all_present, have_prev, prev_rate,
    rounding, k0, psi0, signs, jp, qcal, dist_c2, dirs, cfg, filtered, slow, change2,
    lin_twist, zhat_out, r_out, ratios_out, out,
):  # fmt: skip
    """One frame; returns ACCEPTED, FALLBACK or ALARM (module docstring).

    gate_kind: GATE_NONE, GATE_PARITY, GATE_DISTANCE, or GATE_OTHER (always FALLBACK
    after the process model). On ALARM the frame is left after the process model, for
    :func:`alarm_step`.
    ``prev_rate`` (6,) is read (the previous frame's predicted count rate, when
    ``have_prev``) and, on ACCEPTED, overwritten with this frame's; ``rounding`` (12,)
    carried with it (carry_count_rate). ``filtered`` (the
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
    # the innovation, and the parity relations with their covariance: the gate's test, and
    # the gain of the states learnt from parity alone
    y, sm, b, rr, cc = innovation_and_parity(x, p, z, r_out, k, psi, signs, dirs)
    ci = np.empty((N_RELATIONS, N_RELATIONS))
    if not cholesky_inverse_into(cc, N_RELATIONS, ci):
        return FALLBACK
    if gate_kind == GATE_PARITY:
        out[O_STAT] = quadratic_form(rr, ci, N_RELATIONS)
        if not out[O_STAT] <= cfg[C_THR3]:
            return ALARM
        leave_one_out_ratios_into(rr, cc, cfg[C_THR1], ratios_out)
    elif gate_kind == GATE_DISTANCE:  # the thesis's rule: |B y| in mm, each pair
        out[O_STAT] = max(abs(rr[0]), abs(rr[1]), abs(rr[2]))
        for j in range(N_RELATIONS):
            if abs(rr[j]) > cfg[C_THR3]:
                return ALARM
    si = np.empty((N_AXES, N_AXES))
    if not cholesky_inverse_into(sm, N_AXES, si):
        return FALLBACK
    if gate_kind == GATE_PARITY:
        _remember_gate_ratios(filtered, ratios_out, cfg[C_MEMORY])
        if self_cal:
            _remember_step_ratios(slow, ratios_out, dt, cfg[C_STEP_WINDOW])
    out[O_NIS] = quadratic_form(y, si, N_AXES)
    out[O_KIND] = KIND_ACCEPT
    kg = np.empty((x.shape[0], N_AXES))
    gain_into(p, si, b, ci, self_cal, rip_on, kg)
    joseph_update(x, p, kg, sm, y)
    for i in range(N_AXES):  # re-anchor the residual on the counts
        x[RESIDUAL + i] -= z[i]
    _track_twist_change(change2, x, prior_twist, dt, cfg[C_CHANGE_MEMORY])
    propagate_pose(x, p, dt, rip_on, True)  # the Joseph update wrote P symmetric
    carry_count_rate(hv, x, p, dt, have_prev, cfg[C_REVERSAL2], cfg[C_HALF_BAND], prev_rate,
                     rounding, z)
    out[O_HEALTH] = 1.0 if _healthy(x, p) else 0.0
    return ACCEPTED


@njit(cache=CACHE)
def alarm_step(x, p, z, dt, merged, self_cal, rip_on, gate_kind, k0, psi0, signs, jp, dirs,
               cfg, filtered, slow, change2, r, have_prev, prev_rate, rounding, ratios_out,
               out):  # fmt: skip
    """The frame frame_step left at ALARM (all three sensors present, the gate's test
    failed; ``r`` its counts' variance): the isolation and the update without the faulty
    sensor, or the coast (ParityGate.test or DistanceGate.test, GateUpdate._gate_update),
    then the frame's end, the decision in ``out``. ``merged``: ``z`` holds a coasted
    frame's counts too (a second coast drops them). Returns ACCEPTED, or FALLBACK (nothing
    changed since the process model) when a covariance it needs is not positive definite.
    Apart from frame_step, recomputing the innovation and the parity relations from the
    state it left, so that the common frame's code stays as it is."""
    prior_twist = x[TWIST : TWIST + N_TWIST].copy()  # the process model keeps the twist
    k = np.empty((N_SENSORS, 2))
    psi = np.empty(N_SENSORS)
    calibration_into(x, k0, psi0, self_cal, rip_on, k, psi)
    hv = np.empty((N_AXES, N_TWIST))
    twist_matrix_into(k, psi, signs, jp, hv)
    y, sm, b, rr, cc = innovation_and_parity(x, p, z, r, k, psi, signs, dirs)
    parity = gate_kind == GATE_PARITY
    if parity:
        iso = np.empty((N_AXES, N_AXES))
        limits = np.array([cfg[C_AMAX], cfg[C_AMAX], cfg[C_ALPHAMAX]])
        isolation_cov_into(sm, hv, dt, limits, change2, cfg[C_ISO_GAIN], cfg[C_ISO_FLOOR2], iso)
        t = np.empty(N_SENSORS)
        if not leave_one_out_into(y, iso, t):
            return FALLBACK
        leave_one_out_ratios_into(rr, cc, cfg[C_THR1], ratios_out)
        j = faulty_sensor(t, ratios_out, filtered, cfg[C_THR4], cfg[C_MARGIN])
    else:
        j = distance_faulty_sensor(rr, cfg[C_THR3])
    nis = np.nan
    if j != NO_SENSOR:
        nis = update_without(x, p, y, sm, b, j, self_cal, rip_on)
        if np.isnan(nis):
            return FALLBACK
    if parity:
        _remember_gate_ratios(filtered, ratios_out, cfg[C_MEMORY])
    out[O_NIS] = nis
    out[O_SENSOR] = j + 1 if j != NO_SENSOR else 0.0
    out[O_PENDING] = 0.0
    anchored = np.zeros(N_AXES)  # what each residual was re-anchored on; NaN: forgotten
    if j != NO_SENSOR:
        out[O_KIND] = KIND_ISOLATE
        if self_cal and parity:
            _remember_step_ratios(slow, ratios_out, dt, cfg[C_STEP_WINDOW])
        for a in range(N_AXES):  # re-anchor the kept axes on the counts, forget the others
            if a // 2 == j:
                forget_axis(x, p, a)
                anchored[a] = np.nan
            else:
                x[RESIDUAL + a] -= z[a]
                anchored[a] = z[a]
    else:
        out[O_KIND] = KIND_COAST
        if merged:  # a second coast: the deferred counts and these are both dropped
            for a in range(N_AXES):
                forget_axis(x, p, a)
                anchored[a] = np.nan
        else:  # the counts wait for the next frame's (the residual holds the prediction)
            out[O_PENDING] = 1.0
    _track_twist_change(change2, x, prior_twist, dt, cfg[C_CHANGE_MEMORY])
    propagate_pose(x, p, dt, rip_on, out[O_KIND] != KIND_COAST)  # an update wrote P symmetric
    carry_count_rate(hv, x, p, dt, have_prev, cfg[C_REVERSAL2], cfg[C_HALF_BAND], prev_rate,
                     rounding, anchored)
    out[O_HEALTH] = 1.0 if _healthy(x, p) else 0.0
    return ACCEPTED

"""The EKF's batch path: a :class:`estimator.records.FrameBatch` in compiled calls.

:func:`update_batch` hands the filter's state to :func:`estimator._ekf_batch_kernel.
run_frames`, which steps through the frames until one needs the Python path (a sensor
absent, a covariance not positive definite, the step detector's chunk test); that frame
is finished by the filter's own methods, and the kernel goes on from the next. Every row
is what :meth:`EkfOdometry.update` gives for its frame.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np
from trimouse.estimator.ekf.kernel_step import GATES_WATCHED, KERNEL_NIS_DOF
from trimouse.estimator.method_types import Decision, GateRecord, StepResult
from trimouse.estimator.records import N_SENSORS, Frame, FrameBatch
from trimouse.estimator.state import S
from trimouse.estimator.step_batch import DECISION_CODE, MEASURED, StepBatch, run_frame_by_frame

try:
    from trimouse.estimator import _ekf_batch_kernel as _bk
    from trimouse.estimator import _ekf_kernels as _kern
    from trimouse.estimator._ekf_kernels import C_THR3
except ImportError:  # pragma: no cover - numba missing
    _bk = None

if TYPE_CHECKING:
    from trimouse.estimator.ekf import EkfOdometry


def update_batch(ekf: EkfOdometry, frames: FrameBatch) -> StepBatch:
    """``frames`` through ``ekf`` (module docstring)."""
    n = len(frames)
    if _bk is None or not ekf._fast:
        return _frame_by_frame(ekf, frames)
    out = StepBatch.empty(n, ekf._gate.name if ekf._gate is not None else None)
    out.twist, out.twist_cov = np.zeros((n, 3)), np.zeros((n, 3, 3))
    cf, g_buf, ks_buf = _constants(ekf)
    counts = np.ascontiguousarray(frames.counts, dtype=float)
    present = np.ascontiguousarray(frames.present, dtype=bool)
    intervals = np.ascontiguousarray(frames.report_interval_s, dtype=float)
    t_start = np.ascontiguousarray(frames.t_start_s, dtype=float)
    t_end = np.ascontiguousarray(frames.t_end_s, dtype=float)
    st = np.zeros(_bk.N_ST)
    prev = np.zeros(2 * N_SENSORS)
    pending = np.zeros(2 * N_SENSORS)
    merged_z = np.zeros(2 * N_SENSORS)
    j = 0
    while j < n:
        updates = ekf.updates
        _pack(ekf, st, prev, pending)
        filtered = ekf._gate.filtered if ekf._gate_kind == _kern.GATE_PARITY else ekf._no_filter
        j, event = _bk.run_frames(
            j, n, t_start, t_end, counts, present, intervals,
            ekf.x, ekf.P, st, cf, prev, ekf._rounding, pending, merged_z, ekf._reduce,
            ekf._step_zsum, ekf._step_szz, ekf._ring_szz, ekf._ring_blocks, ekf._ring_st, g_buf,
            ks_buf, ekf.self_calibration, ekf.ripple, ekf._gate_kind,
            *ekf._k_args, filtered, ekf._slow_ratios, ekf._twist_change2, ekf._lin_twist,
            ekf._zhat_buf, ekf._r_buf, ekf._ratios_buf, ekf._out_buf, ekf._default_intervals,
            out.t_s, out.pose, out.cov, out.statistic, out.threshold, out.decision, out.sensor,
            out.nis, out.health_ok, out.calibration, out.has_calibration, out.twist,
            out.twist_cov,
        )  # fmt: skip
        _unpack(ekf, st, prev, pending, updates)
        if event == _bk.EV_DONE:
            break
        frame = frames.frame(j)
        if event == _bk.EV_FALLBACK:
            ekf._merged = bool(st[_bk.ST_MERGED])
            z = merged_z if ekf._merged else counts[j]
            step = ekf._step(frame, z.copy(), frame.t_end_s - frame.t_start_s, True)
        else:  # EV_CHUNK: the chunk closed, a step is a candidate
            steps = ekf.calibration_steps
            ekf._step_candidate(ekf.t_s)
            step = ekf._accepted_result(frame, steps)
        out.set_row(j, step)
        _twist_row(out, j, ekf)
        if step.gate is not None and _plain(step.gate):
            del out.records[j]  # the columns say it all
        j += 1
    return out


def _frame_by_frame(ekf: EkfOdometry, frames: FrameBatch) -> StepBatch:
    """The rows from :meth:`EkfOdometry.update`, one Frame object each, with the twist."""
    n = len(frames)
    twist, twist_cov = np.zeros((n, 3)), np.zeros((n, 3, 3))
    rows = iter(range(n))

    def update(frame: Frame) -> StepResult:
        step = ekf._update(frame)  # screened already (EkfOdometry.update_batch)
        j = next(rows)
        twist[j], twist_cov[j] = ekf.x[S.twist], ekf.P[S.twist, S.twist]
        return step

    out = run_frame_by_frame(update, frames)
    out.twist, out.twist_cov = twist, twist_cov
    return out


def _twist_row(out: StepBatch, j: int, ekf: EkfOdometry) -> None:
    out.twist[j] = ekf.x[S.twist]  # type: ignore[index]
    out.twist_cov[j] = ekf.P[S.twist, S.twist]  # type: ignore[index]


def _constants(ekf: EkfOdometry) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The kernel's constants (``cf``) and scratch arrays, built once per filter."""
    kept = getattr(ekf, "_batch_constants", None)
    if kept is not None:
        return kept
    cf = np.zeros(_bk.N_CF)
    cfg = ekf.config
    cf[_bk.CF_STANDSTILL_FRAMES] = cfg.standstill_frames
    cf[_bk.CF_STANDSTILL_COUNTS] = cfg.standstill_counts
    cf[_bk.CF_PD_EVERY] = cfg.pd_check_every_frames
    cf[_bk.CF_STEP_BLOCK] = ekf.step_block_frames
    cf[_bk.CF_CHUNK_S] = ekf._step_chunk_s
    cf[_bk.CF_WATCH] = float(ekf.self_calibration and ekf._gate_kind in GATES_WATCHED)
    cf[_bk.CF_IDLE] = DECISION_CODE[Decision.IDLE]
    cf[_bk.CF_ACCEPT] = DECISION_CODE[Decision.ACCEPT]
    cf[_bk.CF_ISOLATE] = DECISION_CODE[Decision.ISOLATE]
    cf[_bk.CF_COAST] = DECISION_CODE[Decision.COAST]
    cf[_bk.CF_THR3] = ekf._kcfg[C_THR3]
    cf[_bk.CF_MIN_RATE2], cf[_bk.CF_STEP_MIN] = ekf.step_screen
    kept = (cf, np.empty((2 * N_SENSORS, 2 * N_SENSORS)), np.empty(2 * N_SENSORS))
    ekf._batch_constants = kept
    return kept


def _plain(rec: GateRecord) -> bool:
    """A record the columns rebuild exactly (StepBatch.record)."""
    keys = set(rec.detail) if rec.detail else set()
    if rec.decision in MEASURED:
        return keys <= {"nis", "health"} and "nis" in keys
    return rec.decision is Decision.IDLE and not keys and rec.sensor is None


def _pack(ekf: EkfOdometry, st: np.ndarray, prev: np.ndarray, pending: np.ndarray) -> None:
    st[_bk.ST_ZERO_RUN] = ekf._zero_run
    st[_bk.ST_STANDING] = float(ekf._standing)
    have_prev = ekf._prev_zhat_rate is not None
    st[_bk.ST_HAVE_PREV] = float(have_prev)
    if have_prev:
        prev[:] = ekf._prev_zhat_rate
    st[_bk.ST_UPDATES] = ekf.updates
    st[_bk.ST_HEALTH_FAIL] = ekf.health_failures
    st[_bk.ST_STEP_N] = ekf._step_n
    st[_bk.ST_STEP_BLOCKS] = ekf._step_blocks
    t0 = ekf._step_chunk_t0
    st[_bk.ST_CHUNK_T0] = math.nan if t0 is None else t0
    st[_bk.ST_T] = ekf.t_s
    st[_bk.ST_NIS] = ekf.last_nis
    st[_bk.ST_PENDING] = float(ekf._pending_z is not None)
    if ekf._pending_z is not None:
        pending[:] = ekf._pending_z


def _unpack(
    ekf: EkfOdometry, st: np.ndarray, prev: np.ndarray, pending: np.ndarray, updates_before: int
) -> None:
    ekf._zero_run = int(st[_bk.ST_ZERO_RUN])
    ekf._standing = bool(st[_bk.ST_STANDING])
    ekf._prev_zhat_rate = prev.copy() if st[_bk.ST_HAVE_PREV] else None
    ekf.updates = int(st[_bk.ST_UPDATES])
    ekf.health_failures = int(st[_bk.ST_HEALTH_FAIL])
    ekf._step_n = int(st[_bk.ST_STEP_N])
    ekf._step_blocks = int(st[_bk.ST_STEP_BLOCKS])
    t0 = float(st[_bk.ST_CHUNK_T0])
    ekf._step_chunk_t0 = None if math.isnan(t0) else t0
    ekf.t_s = float(st[_bk.ST_T])
    ekf.last_nis = float(st[_bk.ST_NIS])
    ekf._pending_z = pending.copy() if st[_bk.ST_PENDING] else None
    if ekf.updates != updates_before:
        ekf.last_nis_dof = KERNEL_NIS_DOF[int(ekf._out_buf[_kern.O_KIND])]
    ekf._held_pose = None  # a cache of the pose: rebuilt when next needed

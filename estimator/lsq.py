r"""Exact per-frame weighted least squares: the simple peer method (no motion prior).

Per frame, with the twist Jacobian :math:`H_v` (6, 3) of :mod:`estimator.kinematics`
and the count variances :math:`W^{-1} = \mathrm{diag}(\sigma^2)` of :mod:`estimator.noise`,

.. math::  \hat u = (H_v^\top W H_v)^{-1} H_v^\top W z,\qquad
           \mathrm{cov}(\hat u) = (H_v^\top W H_v)^{-1}

is the displacement :math:`u = (v_x, v_y, \omega)T`, and the pose moves by
:math:`\exp(\hat u)`; its covariance is propagated with the same Jacobians as the EKF's.

The weights are the noise model evaluated on each axis's count magnitude averaged over
:data:`WEIGHT_TIME_S` (an exponential mean), not on the frame's own counts. A frame's
count is the difference of two cumulative quantisation errors, so with fixed weights the
errors of consecutive frames cancel in the pose (the sum of the counts is exact to a
count); weights that jump with each frame's own quantised counts (an axis reading 0, then
1, then 0) break that cancellation, and the pose random-walks by a fraction of a count
per frame: at 1 ms frames, 4x the thesis method's error. An axis that does not move at
all still gets its exact weight (its mean magnitude decays to zero). The gate's
covariance takes the same mean magnitudes as the counts' prediction, with the frame's own
counts in the quantisation term's bound, where the test is per frame.
The parity gate (the same object as the EKF's, with :math:`\Sigma = R`) leaves a sensor
out (4 counts, 3 unknowns) or coasts: the previous frame's displacement is repeated. A
sensor whose counts no robot can make is absent for the frame
(:mod:`estimator.plausibility`); with none left the pose holds.
"""

from __future__ import annotations

import math

import numpy as np
from trimouse.estimator import se2
from trimouse.estimator.gate import DistanceGate, ParityGate, make_gate
from trimouse.estimator.kinematics import Geometry, twist_jacobian
from trimouse.estimator.method_types import Decision, Gate, GateRecord, StepResult
from trimouse.estimator.noise import FLOOR_COUNT2, CountNoise
from trimouse.estimator.params import RobotParams
from trimouse.estimator.plausibility import PlausibilityScreen
from trimouse.estimator.records import N_SENSORS, Frame, FrameBatch, PoseSample
from trimouse.estimator.step_batch import ACCEPT_PLAIN, DECISION_CODE, StepBatch, run_frame_by_frame

try:  # the compiled common frame; without numba, the numpy path
    from trimouse.estimator import _lsq_kernel as _lk
except ImportError:  # pragma: no cover - numba missing
    _lk = None

WEIGHT_TIME_S = 0.1  # slow against 1-8 ms frames, fast against a manoeuvre's 0.3-2 s


class LeastSquaresOdometry:
    """Per-frame weighted least squares twist, SE(2) pose (see the module docstring)."""

    def __init__(
        self, params: RobotParams, *, gate: Gate = Gate.PARITY, start_time_s: float = 0.0
    ) -> None:
        g = Geometry.from_params(params)
        self._g = g
        self.screen = PlausibilityScreen(params)
        self._hv = twist_jacobian(g)
        self._noise = CountNoise(params.estimator, g.counts_per_mm)
        self._gate: ParityGate | DistanceGate | None = make_gate(
            gate, g.positions_mm, params.estimator
        )
        self._b = (
            self._gate.matrix(g.counts_per_mm, g.orientations_rad, g.y_signs)
            if self._gate is not None
            else None
        )
        self.pose = np.zeros(3)
        self.P = np.zeros((3, 3))
        self.t_s = start_time_s
        self._last_u = np.zeros(3)
        self._last_cov = np.zeros((3, 3))
        self._mean_abs_counts: np.ndarray | None = None  # per axis, for the weights
        self._gate_kind = 0 if self._gate is None else 1 if gate is Gate.PARITY else 2
        self._no_filter = np.zeros(N_SENSORS)
        self._kernel_args = self._make_kernel_args(params) if _lk is not None else None

    def _make_kernel_args(self, params: RobotParams) -> tuple:
        nz = np.zeros(_lk.N_NZ)
        noise = self._noise
        nz[_lk.N_QUANT2], nz[_lk.N_FLOOR] = noise.quant2, FLOOR_COUNT2
        nz[_lk.N_JITTER] = noise.jitter_s or 0.0
        nz[_lk.N_WEIGHT_TIME] = WEIGHT_TIME_S
        if isinstance(self._gate, ParityGate):
            nz[_lk.N_THR3], nz[_lk.N_THR1] = self._gate.threshold3, self._gate.threshold1
            nz[_lk.N_MEMORY] = self._gate.memory
        b = self._b if self._b is not None else np.zeros((3, 2 * N_SENSORS))
        default_iv = np.full(N_SENSORS, noise.interval_s)
        default_iv.flags.writeable = False  # as the framer's intervals: one compiled kernel
        return (
            np.ascontiguousarray(b, dtype=float),
            nz,
            np.ascontiguousarray(noise.dist_count2_per_mm, dtype=float),
            np.ascontiguousarray(noise.counts_per_mm, dtype=float),
            np.ascontiguousarray(self._hv, dtype=float),
            default_iv,
        )

    def _kernel_state(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(mean magnitudes, the gate's filtered ratios, [have mean, statistic]): arrays the
        kernels update in place (the mean a scratch array while there is none yet)."""
        have = self._mean_abs_counts is not None
        if not have:
            self._mean_abs_counts = np.zeros(2 * N_SENSORS)
        filtered = self._gate.filtered if self._gate_kind == 1 else self._no_filter
        return self._mean_abs_counts, filtered, np.array([float(have), 0.0])  # type: ignore[return-value]

    def _kernel_done(self, st: np.ndarray) -> None:
        if not st[_lk.S_HAVE_MEAN]:
            self._mean_abs_counts = None  # still none: no moving frame taken

    def update_batch(self, frames: FrameBatch) -> StepBatch:
        """Frames in a row on the compiled path (estimator._lsq_kernel.run_frames): row j
        is what :meth:`update` gives for frame j."""
        frames, bad = self.screen.batch(frames)
        out = self._update_batch(frames)
        self.screen.mark_batch(out, bad)
        return out

    def _update_batch(self, frames: FrameBatch) -> StepBatch:
        if self._kernel_args is None:
            return run_frame_by_frame(self._update, frames)
        n = len(frames)
        out = StepBatch.empty(n, self._gate.name if self._gate is not None else None)
        out.accept_detail = ACCEPT_PLAIN
        b, nz, dist_c2, k0, hv, default_iv = self._kernel_args
        counts = np.ascontiguousarray(frames.counts, dtype=float)
        present = np.ascontiguousarray(frames.present, dtype=bool)
        intervals = np.ascontiguousarray(frames.report_interval_s, dtype=float)
        t_start = np.ascontiguousarray(frames.t_start_s, dtype=float)
        t_end = np.ascontiguousarray(frames.t_end_s, dtype=float)
        idle, accept = DECISION_CODE[Decision.IDLE], DECISION_CODE[Decision.ACCEPT]
        j = 0
        while j < n:
            mean, filtered, st = self._kernel_state()
            self.pose = np.ascontiguousarray(self.pose, dtype=float)
            j, event = _lk.run_frames(
                j, n, t_start, t_end, counts, present, intervals, default_iv,
                self._gate_kind, b, nz, dist_c2, k0, hv, mean, filtered, st, self.pose, self.P,
                self._last_u, self._last_cov, idle, accept,
                out.t_s, out.pose, out.cov, out.statistic, out.threshold, out.decision,
            )  # fmt: skip
            self._kernel_done(st)
            if event == _lk.EV_DONE:
                self.t_s = float(t_end[-1])
                break
            out.set_row(j, self._update(frames.frame(j)))
            j += 1
        return out

    def _kernel_frame(
        self, frame: Frame, z: np.ndarray, dt: float, intervals: np.ndarray | None
    ) -> StepResult | None:
        """A frame on the compiled path (estimator._lsq_kernel); None: the numpy path's."""
        b, nz, dist_c2, k0, hv, default_iv = self._kernel_args  # type: ignore[misc]
        mean, filtered, st = self._kernel_state()
        code = _lk.lsq_frame(
            z, dt, intervals if intervals is not None else default_iv, self._gate_kind, b, nz,
            dist_c2, k0, hv, mean, filtered, st, self.pose, self.P, self._last_u,
            self._last_cov,
        )  # fmt: skip
        self._kernel_done(st)
        if code != _lk.ACCEPTED:
            return None
        rec = None
        if self._gate is not None:
            rec = GateRecord(
                frame.t_end_s,
                self._gate.name,
                float(st[_lk.S_STAT]),
                self._gate.threshold3,
                Decision.ACCEPT,
            )  # type: ignore[union-attr]
        return StepResult(self._sample(frame.t_end_s), rec)

    def update(self, frame: Frame) -> StepResult:
        """One frame; a sensor with implausible counts left out (estimator.plausibility)."""
        return self.screen.update(frame, self._update)

    def _update(self, frame: Frame) -> StepResult:
        z = np.asarray(frame.counts, dtype=float).reshape(2 * N_SENSORS)
        dt = frame.t_end_s - frame.t_start_s
        self.t_s = frame.t_end_s
        present = np.asarray(frame.present, dtype=bool)
        rec = None
        if not z.any():
            if self._mean_abs_counts is not None:  # nothing moved: the mean magnitudes decay
                self._mean_abs_counts = self._mean_abs_counts * math.exp(-dt / WEIGHT_TIME_S)
            if self._gate is not None:
                rec = GateRecord(frame.t_end_s, self._gate.name, 0.0, 0.0, Decision.IDLE)
            self._last_u = np.zeros(3)
            self._last_cov = np.zeros((3, 3))
            return StepResult(self._sample(frame.t_end_s), rec)
        intervals = frame.report_interval_s
        if self._kernel_args is not None and self._gate_kind < 2 and present.all():
            step = self._kernel_frame(frame, z, dt, intervals)
            if step is not None:
                return step
        az = np.abs(z)
        if self._mean_abs_counts is None:
            self._mean_abs_counts = az
        else:
            lam = math.exp(-dt / WEIGHT_TIME_S)
            self._mean_abs_counts = lam * self._mean_abs_counts + (1.0 - lam) * az
        mean_az = self._mean_abs_counts
        weight_var = self._noise.variance(mean_az, mean_az, None, dt, intervals)
        # the mean magnitudes stand for the prediction lsq does not have: an axis reading 0
        # while it moves a third of a count a frame is a quantisation error, not certainty
        var = self._noise.variance(mean_az, z, None, dt, intervals)
        use = present
        outcome = None
        if self._gate is not None:
            outcome = self._gate.test(self._b, z, np.diag(var), present)
            use = outcome.use
        rows = np.repeat(use, 2)
        if rows.sum() >= 4:
            h = self._hv[rows]
            w = 1.0 / weight_var[rows]
            gain = np.linalg.solve(h.T @ (h * w[:, None]), h.T * w[None, :])  # (3, n)
            u = gain @ z[rows]
            cov = (gain * var[rows][None, :]) @ gain.T  # with the frame's own variances
            self._last_u, self._last_cov = u, cov
        else:  # coast: repeat the last displacement, with its covariance
            u, cov = self._last_u, self._last_cov
        self._move(u, cov)
        if outcome is not None:
            rec = outcome.record(frame.t_end_s, self._gate.name)  # type: ignore[union-attr]
        return StepResult(self._sample(frame.t_end_s), rec)

    def _move(self, u: np.ndarray, cov: np.ndarray) -> None:
        inc = se2.exp(u)
        fp, fu = se2.compose_jacobians(float(self.pose[2]), inc, u)
        self.P = fp @ self.P @ fp.T + fu @ cov @ fu.T
        self.pose = se2.compose(self.pose, inc)

    def _sample(self, t_s: float) -> PoseSample:
        return PoseSample(
            t_s, float(self.pose[0]), float(self.pose[1]), float(self.pose[2]), self.P.copy()
        )

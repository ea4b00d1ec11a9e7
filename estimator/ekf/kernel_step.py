"""The EKF's moving frame in one compiled call.

``backend="numba"`` (the default ``"auto"`` when numba is importable) runs a moving frame
in one compiled kernel (:mod:`estimator._ekf_kernels`: process, the parity gate or the
thesis's distance rule with their isolation and coasting, Joseph update, pose, health) and
hands the rare frames (a sensor absent, a covariance not positive definite) to the numpy
path (:mod:`estimator.ekf.numpy_step`) after the process model.
"""

from __future__ import annotations

import numpy as np
from trimouse.estimator.config import EstimatorConfig
from trimouse.estimator.ekf.model import MeasurementModel
from trimouse.estimator.ekf.motion_prior import CHANGE_MEMORY_S, ISOLATION_FLOOR, ISOLATION_GAIN
from trimouse.estimator.gate import DistanceGate, ParityGate
from trimouse.estimator.method_types import Decision, GateRecord, StepResult
from trimouse.estimator.noise import FLOOR_COUNT2, CountNoise
from trimouse.estimator.records import N_SENSORS, Frame, PoseSample
from trimouse.estimator.state import S

try:  # the per-frame kernels; without numba, the numpy path
    from trimouse.estimator import _ekf_kernels as _kern
except ImportError:  # pragma: no cover - numba missing
    _kern = None

HAVE_NUMBA = _kern is not None
# the kernel's decisions (out[O_KIND]) and the counts each one updates with
KERNEL_DECISION = (Decision.ACCEPT, Decision.ISOLATE, Decision.COAST)
KERNEL_NIS_DOF = (2 * N_SENSORS, 2 * N_SENSORS - 2, 0)
# the gates the kernel decides for: their records are written, and the step detector
# watches the frames they accept
GATES_WATCHED = () if _kern is None else (_kern.GATE_PARITY, _kern.GATE_DISTANCE)


class KernelStep:
    """The compiled path's part of :class:`estimator.ekf.EkfOdometry` (a mixin)."""

    config: EstimatorConfig
    x: np.ndarray
    P: np.ndarray
    _model: MeasurementModel
    _noise: CountNoise
    _gate: ParityGate | DistanceGate | None

    def _init_kernel(self) -> None:
        cfg = self.config
        kn = _kern
        c = np.zeros(kn.N_CFG)
        c[kn.C_AMAX], c[kn.C_ALPHAMAX] = self._twist_limits[0], self._twist_limits[2]
        c[kn.C_RADIUS] = self._model.mean_radius_mm
        nz = self._noise
        c[kn.C_JITTER] = nz.jitter_s or 0.0
        c[kn.C_INTERP] = nz.interp_gain or 0.0
        c[kn.C_QUANT2], c[kn.C_FLOOR] = nz.quant2, FLOOR_COUNT2
        c[kn.C_PERSIST] = nz.persistence_frames
        c[kn.C_REVERSAL2] = cfg.reversal_count_rms**2
        c[kn.C_HALF_BAND] = 0.5 * cfg.reversal_dead_band_counts
        c[kn.C_RIP_VAR], c[kn.C_RIP_LEN] = self._ripple_var, self._ripple_len_mm
        c[kn.C_STEP_WINDOW] = cfg.calib_step_window_s
        c[kn.C_CHANGE_MEMORY] = CHANGE_MEMORY_S
        c[kn.C_LIN_TAU] = cfg.calib_linearisation_s
        c[kn.C_ISO_FLOOR2], c[kn.C_ISO_GAIN] = ISOLATION_FLOOR**2, ISOLATION_GAIN
        # the kernel runs the parity gate and the distance rule with all three sensors
        # present; their two-sensor tests, and any other gate, stay with the gate object
        # (kind 2: the kernel for the process only).
        gate = self._gate
        if gate is None:
            self._gate_kind = kn.GATE_NONE
        elif type(gate) is ParityGate:
            self._gate_kind = kn.GATE_PARITY
            c[kn.C_THR3] = gate.threshold3
            c[kn.C_THR1] = gate.threshold1
            c[kn.C_THR4] = gate.threshold4
            c[kn.C_MARGIN] = gate.margin
            c[kn.C_MEMORY] = gate.memory
        elif type(gate) is DistanceGate:
            self._gate_kind = kn.GATE_DISTANCE
            c[kn.C_THR3] = gate.limit_mm
        else:
            self._gate_kind = kn.GATE_OTHER
        self._kcfg = c
        m = self._model
        self._k_args = (
            np.ascontiguousarray(m.k0, dtype=float),
            np.ascontiguousarray(m.psi0, dtype=float),
            np.ascontiguousarray(m.signs, dtype=float),
            np.ascontiguousarray(m.jp, dtype=float),
            np.ascontiguousarray(self._q_calib_per_m, dtype=float),
            np.ascontiguousarray(nz.dist_count2_per_mm, dtype=float),
            np.ascontiguousarray(self._pair_dirs, dtype=float),
            c,
        )
        self._zhat_buf = np.zeros(2 * N_SENSORS)
        self._r_buf = np.zeros(2 * N_SENSORS)
        self._ratios_buf = np.zeros(N_SENSORS)
        self._out_buf = np.zeros(kn.N_OUT)
        self._prev_buf = np.zeros(2 * N_SENSORS)
        # read-only like the framer's (devices.framer), so that numba compiles one kernel
        self._default_intervals = np.full(N_SENSORS, nz.interval_s)
        self._default_intervals.flags.writeable = False
        self._no_filter = np.zeros(N_SENSORS)
        self._all3 = np.ones(N_SENSORS, dtype=bool)

    def _step_kernel(self, frame: Frame, z: np.ndarray, dt: float) -> StepResult:
        """A frame on the numba kernel; the rare decisions go on to :meth:`_step`."""
        present = frame.present
        all_present = bool(present.all()) if isinstance(present, np.ndarray) else all(present)
        prev = self._prev_zhat_rate
        have_prev = prev is not None
        if prev is None:
            prev = self._prev_buf
        gk = self._gate_kind
        gate = self._gate
        filtered = gate.filtered if gk == _kern.GATE_PARITY else self._no_filter
        cal = self.self_calibration
        out = self._out_buf
        code = _kern.frame_step(
            self.x,
            self.P,
            z,
            dt,
            frame.report_interval_s
            if frame.report_interval_s is not None
            else self._default_intervals,
            cal,
            self.ripple,
            gk,
            all_present,
            have_prev,
            prev,
            self._rounding,
            *self._k_args,
            filtered,
            self._slow_ratios,
            self._twist_change2,
            self._lin_twist,
            self._zhat_buf,
            self._r_buf,
            self._ratios_buf,
            out,
        )
        if code == _kern.ALARM:
            k0, psi0, signs, jp, _, _, dirs, c = self._k_args
            code = _kern.alarm_step(
                self.x, self.P, z, dt, self._merged, cal, self.ripple, gk, k0, psi0, signs,
                jp, dirs, c, filtered, self._slow_ratios, self._twist_change2, self._r_buf,
                have_prev, prev, self._rounding, self._ratios_buf, out,
            )  # fmt: skip
        if code != _kern.ACCEPTED:
            return self._step(frame, z, dt, predicted=True)
        self._prev_zhat_rate = prev
        steps = self.calibration_steps
        kind = out[_kern.O_KIND]
        if kind == _kern.KIND_ACCEPT:
            if cal and gk in GATES_WATCHED and all_present:
                self._watch_steps_tail(z, dt)
        elif out[_kern.O_PENDING]:
            self._pending_z = z.copy()
        return self._accepted_result(frame, steps)

    def _accepted_result(self, frame: Frame, steps_before: int) -> StepResult:
        """The end of a frame the kernel finished: health, the pose and the gate record
        (``steps_before``: the calibration steps before the frame's step detector)."""
        out = self._out_buf
        gk = self._gate_kind
        gate = self._gate
        cal = self.self_calibration
        kind = int(out[_kern.O_KIND])
        self.last_nis = float(out[_kern.O_NIS])
        self.last_nis_dof = KERNEL_NIS_DOF[kind]
        if self.calibration_steps != steps_before:
            health_ok = self._health()  # a step changed P: the full check
        else:
            health_ok = self._health(bool(out[_kern.O_HEALTH]))
        self.updates += 1
        xx = self.x
        pose = PoseSample(
            frame.t_end_s, float(xx[0]), float(xx[1]), float(xx[2]), self.P[:3, :3].copy()
        )
        rec = None
        if gk in GATES_WATCHED:
            detail: dict = {"nis": self.last_nis}
            if not health_ok:
                detail["health"] = "fail"
            rec = GateRecord(
                frame.t_end_s,
                gate.name,  # type: ignore[union-attr]
                float(out[_kern.O_STAT]),
                self._kcfg[_kern.C_THR3],
                KERNEL_DECISION[kind],
                int(out[_kern.O_SENSOR]) if kind == _kern.KIND_ISOLATE else None,
                detail,
            )
        calib = xx[S.calib].copy() if cal else None
        return StepResult(pose, rec, calib)

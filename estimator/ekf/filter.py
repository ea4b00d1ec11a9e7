r"""The extended Kalman filter: pose, body twist, calibration and floor ripple from six counts.

Symbols (state layout in :mod:`estimator.state`): pose :math:`(x, y, \varphi)` in F, body
twist :math:`\xi = (v_x, v_y, \omega)`, per sensor i the log resolution ratios
:math:`a_i = (a_{x,i}, a_{y,i})` and the misalignment :math:`b_i` (:math:`\psi_i =
\psi_{0,i} + b_i`), the floor ripple :math:`h_i`, so that :math:`k_i = k_{0,i}
e^{a_i + h_i - \bar h}` counts/mm; g the error of the given resolutions' common log
scale; T the frame period.

The counts are precise measurements of each frame's motion, and the filter is built so
that they decide it:

- **The twist's prior is the robot's limits**, not a model of its driving: per frame it
  may change by ``max_accel_mm_s2 * T`` (and ``max_angular_accel_rad_s2 * T``) at one
  standard deviation, so the prior never holds an estimate back from a manoeuvre; it
  serves the gate's isolation and coasting.
- **Quantisation is modelled where it happens.** A mouse reports the integer part of its
  accumulated motion, so a frame's count is the difference of two cumulative
  quantisation errors: consecutive frames' errors cancel over a run. The state carries
  the count residual :math:`\rho` (6,), the predicted minus the measured cumulative count
  of each axis: the frame's counts measure it with the white noise of one edge
  (:meth:`estimator.noise.CountNoise.quantisation_variance`), while the floor's texture,
  which does add up, is process noise on it.
- **The floor's ripple is a state.** The height of the floor under a sensor changes its
  resolution by a fraction of a percent over half a metre, and what averaging makes of
  one sensor reading 0.2 % long is a turn. One state per sensor, a Gauss-Markov process in
  that sensor's own travel (``scale_ripple_rms``, ``scale_ripple_length_mm``), is
  tracked through the parity relations; its mean over the sensors cannot be told from
  the speed, so the counts see the ripple about its mean and the pose takes the mean.
- **Calibration and ripple learn from the parity relations alone**
  (:meth:`EkfOdometry._calibration_gain`): a violation of the rig's rigidity moves them,
  never the motion prior, so a calibration error that looks like a motion (in a straight
  run, scales of the sensors' axes that read as a turn) is not traded for one.

One frame, in this order (after the plausibility screen, :mod:`estimator.plausibility`,
has taken a sensor whose counts no robot can make as absent for the frame):

1. **Process** (:meth:`EkfOdometry._process_noise`, :meth:`EkfOdometry._integrate_counts`):
   the ripple decays along each sensor's travel s, :math:`h \leftarrow e^{-s/L} h`,
   :math:`P_{hh} \mathrel{+}= \sigma_h^2 (1 - e^{-2s/L})`; the twist's limits,
   :math:`P_{\xi\xi} \mathrel{+}= \mathrm{diag}(a_{max}^2, a_{max}^2,
   \alpha_{max}^2)\,T^2`; the calibration random walk :math:`P_{cc} \mathrel{+}= \Pi Q_c
   \Pi\, s` (s the metres driven, :math:`\Pi` the projector that keeps noise out of the
   unobservable directions, see "Observability"); then the residual integrates the
   frame's predicted counts (exact model, docs/model.md) :math:`\rho \mathrel{+}= \hat z`,
   :math:`\hat z_i = \mathrm{diag}(k_{x,i}, s_i k_{y,i})\,R(-\psi_i)\,(v + \omega J
   p_i)\,T`, with Jacobians :math:`\partial \hat z/\partial\xi = H_v T`,
   :math:`\partial \hat z_{x,i}/\partial a_{x,i} = \hat z_{x,i}`, :math:`\partial \hat
   z_{y,i}/\partial a_{y,i} = \hat z_{y,i}`, :math:`\partial \hat z_i/\partial b_i = (s_i
   \tfrac{k_x}{k_y}\hat z_{y,i},\ -s_i\tfrac{k_y}{k_x}\hat z_{x,i})`, :math:`\partial
   \hat z_i/\partial h_j = \hat z_i (\delta_{ij} - 1/3)`, plus the texture's process noise.
2. **Gate before gain**: innovation :math:`y = z - \rho` and :math:`S = P_{\rho\rho} +
   R` are computed here; the gate (:mod:`estimator.gate`) tests the parity vector
   :math:`By` with :math:`BSB^\top` (twist uncertainty cancels, calibration uncertainty
   stays) and chooses the sensors.
3. **Update** with those rows only: the gain :math:`K = P_{\cdot\rho} S^{-1}`, its
   calibration and ripple rows from the parity relations, :math:`K_c = P_{c\rho}
   B^\top (BSB^\top)^{-1} B`; Joseph form :math:`P = (I-KH)P(I-KH)^\top + KRK^\top`
   (exact for any gain; H selects rows of :math:`\rho`; expanded to thin products),
   symmetrised; then :math:`\rho \mathrel{-}= z` (re-anchored on the measured counts). A
   sensor left out (isolated, coasted, absent) restarts its residual from the prior,
   uncorrelated: its sub-count phase is lost, and a fault's counts never linger.
4. **Pose**: :math:`(x,y,\varphi) \leftarrow (x,y,\varphi) \oplus \exp(\xi T
   e^{-(g + \bar h)})` with the posterior twist (the frame's own motion, at the counts'
   common scale), :math:`P \leftarrow F P F^\top`.

Each part of the filter has its module in this package: the measurement model
(:mod:`~estimator.ekf.model`), what the mice cannot observe and the start's covariance
(:mod:`~estimator.ekf.observability`), the motion prior (:mod:`~estimator.ekf.motion_prior`),
the numpy path (:mod:`~estimator.ekf.numpy_step`, :mod:`~estimator.ekf.gate_update`), the
compiled path (:mod:`~estimator.ekf.kernel_step`), the filterpy reference
(:mod:`~estimator.ekf.filterpy_reference`), the health check, standing still and the
calibration-step detector.
"""

from __future__ import annotations

import numpy as np
from trimouse.estimator.config import EstimatorConfig
from trimouse.estimator.ekf import kernel_step
from trimouse.estimator.ekf.filterpy_reference import FilterpyReference, make_filterpy
from trimouse.estimator.ekf.gate_update import GateUpdate
from trimouse.estimator.ekf.health import Health
from trimouse.estimator.ekf.kernel_step import KernelStep
from trimouse.estimator.ekf.model import MeasurementModel
from trimouse.estimator.ekf.motion_prior import MotionPrior
from trimouse.estimator.ekf.numpy_step import NumpyStep
from trimouse.estimator.ekf.observability import (
    initial_covariance,
    positive_definite_coordinates,
)
from trimouse.estimator.ekf.standstill import Standstill
from trimouse.estimator.ekf.step_detector import StepDetector
from trimouse.estimator.ekf_batch import update_batch as _update_batch
from trimouse.estimator.gate import DistanceGate, ParityGate, make_gate, pair_directions
from trimouse.estimator.method_types import Gate, StepResult
from trimouse.estimator.noise import CountNoise
from trimouse.estimator.params import RobotParams
from trimouse.estimator.plausibility import PlausibilityScreen
from trimouse.estimator.records import N_SENSORS, Frame, FrameBatch
from trimouse.estimator.state import S
from trimouse.estimator.step_batch import StepBatch

_BACKENDS = ("numpy", "numba", "filterpy")


class EkfOdometry(
    KernelStep, GateUpdate, NumpyStep, MotionPrior, StepDetector, Standstill, Health,
    FilterpyReference,
):  # fmt: skip
    """The EKF over pose, twist and calibration (see the module docstring)."""

    def __init__(
        self,
        params: RobotParams,
        *,
        gate: Gate = Gate.PARITY,
        self_calibration: bool = True,
        start_time_s: float = 0.0,
        backend: str = "auto",
    ) -> None:
        backend = _checked_backend(backend)
        cfg: EstimatorConfig = params.estimator
        self.config = cfg
        self.params = params
        self.self_calibration = self_calibration
        self.gate_kind = gate
        self.screen = PlausibilityScreen(params)
        self._model = MeasurementModel(params)
        self._noise = CountNoise(cfg, self._model.k0)
        self.ripple = cfg.scale_ripple_rms > 0.0
        self._ripple_var = cfg.scale_ripple_rms**2
        self._ripple_len_mm = cfg.scale_ripple_length_mm
        self._texture_mm2_per_mm = cfg.distance_noise_mm_per_sqrt_m**2 / 1000.0
        self._gate: ParityGate | DistanceGate | None = make_gate(gate, self._model.positions, cfg)
        self.n = S.dim
        self.x = np.zeros(self.n)
        self.P = initial_covariance(params, self_calibration, self.ripple)
        # the coordinates P is positive definite in (the health check's)
        self._reduce = positive_definite_coordinates(self_calibration, self.ripple)
        self._init_motion_prior(cfg)
        self._init_indices()
        self._pair_dirs = pair_directions(self._model.positions)
        self.t_s = start_time_s
        self.health_failures = 0
        self.updates = 0
        self.calibration_steps = 0
        self.last_nis = float("nan")
        self.last_nis_dof = 0
        self._pending_z: np.ndarray | None = None  # a coasted frame's counts, deferred
        self._merged = False  # this frame's counts include a deferred frame's
        self._init_standstill()
        self._prev_zhat_rate: np.ndarray | None = None  # counts/s predicted last frame
        # each axis's mean rounding remainder, counts, then its residual at the end of the
        # previous frame (GateUpdate._carry_count_rate)
        self._rounding = np.zeros(2 * (S.residual.stop - S.residual.start))
        self._init_step_detector(cfg)
        self._kf = make_filterpy(self.n) if backend == "filterpy" else None
        self._fast = backend == "numba"
        if self._fast:
            self._init_kernel()

    def _init_indices(self) -> None:
        self._tw_idx = np.arange(S.twist.start, S.twist.stop)
        self._rho_idx = np.arange(S.residual.start, S.residual.stop)
        self._rip_idx = np.arange(S.ripple.start, S.ripple.stop)
        # states learnt from the parity relations alone (_calibration_gain)
        self._learn_idx = np.concatenate(
            [
                np.arange(S.calib.start, S.calib.stop) if self.self_calibration else [],
                self._rip_idx if self.ripple else [],
            ]
        ).astype(int)

    # ------------------------------------------------------------------ public
    @property
    def state(self) -> np.ndarray:
        """A copy of the state, always of length S.dim (calibration zero when held)."""
        return self.x.copy()

    @property
    def covariance(self) -> np.ndarray:
        """A copy of P, (S.dim, S.dim) (zeros for held calibration)."""
        return self.P.copy()

    def calibrated_params(self) -> RobotParams:
        """The given parameters with the estimated resolutions and orientations."""
        k, psi = self._model.calibration(self.x, self.self_calibration)
        out = self.params
        for i in range(N_SENSORS):
            out = out.with_sensor(
                i + 1,
                res_x_mm=float(1.0 / k[i, 0]),
                res_y_mm=float(1.0 / k[i, 1]),
                orientation_rad=float(psi[i]),
            )
        return out

    def update(self, frame: Frame) -> StepResult:
        """Advance by one frame: process, gate, update, pose (see the module docstring);
        a sensor with implausible counts left out (:mod:`estimator.plausibility`)."""
        return self.screen.update(frame, self._update)

    def _update(self, frame: Frame) -> StepResult:
        dt = frame.t_end_s - frame.t_start_s
        self.t_s = frame.t_end_s
        counts = frame.counts
        pending = self._pending_z
        self._merged = pending is not None
        if pending is not None:  # a coasted frame's counts, measured with this frame's
            self._pending_z = None
            z = np.asarray(counts, dtype=float).reshape(2 * N_SENSORS) + pending
            self._zero_run = 0
            self._standing = False
            self._held_pose = None
            return self._step_kernel(frame, z, dt) if self._fast else self._step(frame, z, dt)
        if not np.count_nonzero(counts):  # a quarter of ndarray.any()'s call cost
            self._zero_run += 1
            if self._standing:
                return self._idle_result(frame)
            if self._zero_run >= self.config.standstill_frames and self._twist_negligible(dt):
                self._standing = True
                self.x[S.twist] = 0.0
                self._prev_zhat_rate = None
                # come to rest, each axis's remainder is unknown within a count again: the
                # stop's zero-count frames had pinned the residual, and the first count
                # after the rest then tripped the gate (40x its false-alarm rate there)
                self._forget_phase()
                return self._idle_result(frame)
        else:
            self._zero_run = 0
            self._standing = False
            self._held_pose = None
        z = np.asarray(counts, dtype=float).reshape(2 * N_SENSORS)
        if self._fast:
            return self._step_kernel(frame, z, dt)
        return self._step(frame, z, dt)

    def update_batch(self, frames: FrameBatch) -> StepBatch:
        """Frames in a row, on the compiled batch path (estimator.ekf_batch): row j is what
        :meth:`update` gives for frame j."""
        frames, bad = self.screen.batch(frames)
        out = _update_batch(self, frames)
        self.screen.mark_batch(out, bad)
        return out

    def update_measurement(
        self, z: np.ndarray, h: np.ndarray, H: np.ndarray, R: np.ndarray
    ) -> float:
        """Fuse any extra measurement (a gyro, an absolute fix): z, h (m,), H (m, S.dim), R (m, m).

        Joseph form; returns its NIS. The caller gates it (the NIS against chi2(m)).
        """
        z = np.atleast_1d(np.asarray(z, dtype=float))
        h = np.atleast_1d(np.asarray(h, dtype=float))
        H = np.atleast_2d(np.asarray(H, dtype=float))[:, : self.n]
        R = np.atleast_2d(np.asarray(R, dtype=float))
        y = z - h
        self._held_pose = None  # the pose may move
        s = H @ self.P @ H.T + R
        nis = float(y @ np.linalg.solve(s, y))
        self._joseph(H, R, y, s)
        self._health()
        return nis


def _checked_backend(backend: str) -> str:
    """The backend asked for, "auto" resolved: numba when importable, else numpy."""
    if backend == "auto":
        return "numba" if kernel_step.HAVE_NUMBA else "numpy"
    if backend not in _BACKENDS:
        raise ValueError(f"backend must be 'auto', 'numpy', 'numba' or 'filterpy', got {backend!r}")
    if backend == "numba" and not kernel_step.HAVE_NUMBA:
        raise ValueError("backend 'numba' needs numba (pip install numba)")
    return backend

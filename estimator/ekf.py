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
   frame's predicted counts (exact model, DESIGN.md) :math:`\rho \mathrel{+}= \hat z`,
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

Observability
-------------
From the mice alone three kinds of direction are not observable (DESIGN.md): the global
scale (all resolutions together against the speed: :math:`a \to a + \epsilon`,
:math:`\xi \to e^{-\epsilon}\xi` leaves every count unchanged), the common orientation of
the sensors together with their positions (a rotation of the whole rig: :math:`\psi_i \to
\psi_i + \beta`, :math:`p_i \to R(\beta)p_i`, :math:`v \to R(\beta)v`), and the
reference point (:math:`p_i \to p_i + c`, :math:`v \to v - \omega Jc`). This filter holds
the positions at their given values, so of these only the global scale is exactly
unobservable in its state; the common misalignment :math:`\bar b` is then observable
only through the positions it was given (a rotation of the rig without its positions),
i.e. no better than the positions are known, and is treated as unobservable too.
:func:`unobservable_calibration_directions` gives the two directions (mean log
resolution, mean misalignment); ``tests/test_observability.py`` shows the rank of the
mice's Fisher information and its null space.

Handling: the calibration random walk is projected onto the complement of these two
directions (:math:`\Pi = I - UU^\top`), so they receive no process noise, and the
calibration's prior is projected too, so the gain never moves them (the mice give them
no information): the mean log resolution and the mean misalignment stay exactly at the
given parameters. How well the given scale is known is not lost: the mean of the
resolutions' prior variance (from the parameters' ``*_std``, else ``res_prior_std``)
becomes the variance of g, which only the pose sees, so that the pose's covariance says
what a wrong scale does to it. The observable combinations (resolution ratios between
sensors and axes, relative misalignments) are estimated. A gyro or an absolute fix makes
the rest observable: :meth:`EkfOdometry.update_measurement` takes any extra measurement
(z, h, H, R) over the full state.

Calibration steps
-----------------
A floor change or a knocked sensor is a step, not a drift (the random walk is kept small
so that poorly excited axes do not wander). The detector regresses, over a window of
``calib_step_window_s`` (five chunks) of accepted frames, each sensor's counts on the counts
predicted for it by the least-squares twist of the other two (second moments of 10-frame
count sums, so that quantisation does not dilute the regression): a complex similarity
:math:`q_i` (scale and rotation) per sensor. A step of sensor j is declared when
:math:`|q_j - 1|` is at least 4 % (carpet texture stays below), beyond 5 standard
deviations of that sensor's states, and within ``calib_step_max_rel`` (a lift-off reads as
scale -1); when correcting sensor j by :math:`q_j` leaves the other two consistent (and
no other hypothesis comes close); and when the per-chunk estimates agree within
``calib_step_scatter`` (random readings scatter). Then that sensor's states are
re-initialised at the direct estimate (per-axis scales and rotation from the 2x2 fit when
both directions were excited, else the isotropic similarity), their correlations reset
and their standard deviations set to ``calib_step_res_std`` and
``calib_step_misalign_std_rad`` (on that sensor alone: the prior says the others did not
change, which is what resolves the step's share of the unobservable scale); the filter
refines it from there. Counted in :attr:`EkfOdometry.calibration_steps`.

Health
------
Every update checks x and P for NaN/inf and P's diagonal for positivity, and every
``pd_check_every_frames`` updates a Cholesky factorisation; failures are counted in
:attr:`EkfOdometry.health_failures` and flagged in the frame's record
(``detail["health"]``), never repaired.

Standing still
--------------
After ``standstill_frames`` all-zero frames in a row, with the twist predicting less than
``standstill_counts`` on every axis, the robot is standing: its twist mean is set to zero,
pose and covariance are held, and each further all-zero frame costs a comparison (a
zero-velocity assumption: counts that stay exactly zero mean no motion). The count
residual's covariance is reset to an unknown sub-count phase (1/12 per axis, as at the
start): the stop's zero-count frames pinned it far below what the mice's hidden
remainders allow, and the first count after the rest then raised false alarms.

Backends: ``backend="numba"`` (the default ``"auto"`` when numba is importable) runs a
moving frame in one compiled kernel (:mod:`estimator._ekf_kernels`: process, parity
statistic, Joseph update, pose, health) and hands the rare frames (isolation, coast, an
absent sensor, the distance gate) to the numpy path after the process model;
``backend="numpy"`` is the numpy-only fast path (the fallback without numba);
``backend="filterpy"`` runs the same filter on filterpy's
:class:`~filterpy.kalman.ExtendedKalmanFilter` predictions and the full-matrix Joseph
product with the same gain, and is the reference the fast paths are tested against (1e-9).
"""

from __future__ import annotations

import math

import numpy as np
from trimouse.estimator import se2
from trimouse.estimator.config import EstimatorConfig
from trimouse.estimator.gate import (
    DistanceGate,
    GateOutcome,
    ParityGate,
    counts_to_body_maps,
    pair_directions,
    parity_matrix,
)
from trimouse.estimator.kinematics import Geometry
from trimouse.estimator.methods import Decision, Gate, GateRecord, StepResult
from trimouse.estimator.noise import FLOOR_COUNT2, PHASE_UNKNOWN_COUNT2, CountNoise
from trimouse.estimator.params import RobotParams
from trimouse.estimator.plausibility import PlausibilityScreen
from trimouse.estimator.records import N_SENSORS, Frame, FrameBatch, PoseSample
from trimouse.estimator.state import S
from trimouse.estimator.step_batch import StepBatch

try:  # the per-frame kernels (estimator._ekf_kernels); without numba, the numpy path
    from trimouse.estimator import _ekf_kernels as _kern
    from trimouse.estimator import _step_detector_kernels as _step_kern
except ImportError:  # pragma: no cover - numba missing
    _kern = _step_kern = None

HAVE_NUMBA = _kern is not None
from trimouse.estimator.ekf_batch import update_batch as _update_batch  # noqa: E402 - uses _STEP_BLOCK

_new_tuple = tuple.__new__
_NO_DETAIL = GateRecord._field_defaults["detail"]
_N_CALIB = S.dim_calib

try:  # numpy's raw LAPACK gufuncs: the public wrappers cost ~10 us per 6x6 call
    from numpy.linalg import _umath_linalg as _ul

    def _inv(a: np.ndarray) -> np.ndarray:
        return _ul.inv(a, signature="d->d")

    def _cholesky(a: np.ndarray) -> np.ndarray:
        with np.errstate(invalid="ignore"):
            out = _ul.cholesky_lo(a, signature="d->d")
        if not np.isfinite(out).all():
            raise np.linalg.LinAlgError("not positive definite")
        return out
except (ImportError, AttributeError):  # pragma: no cover - other numpy layouts
    _inv = np.linalg.inv
    _cholesky = np.linalg.cholesky
_STEP_MIN = 0.04  # smaller similarity changes (carpet: ~3 % texture) are not steps
_STEP_BLOCK = 10  # frames summed before their second moments are taken
_STEP_MIN_RATE = 1.0  # mean predicted counts per frame a window needs for the test
_STEP_NSIGMA = 5.0  # a step: a similarity change beyond this many std of the states
_STEP_OTHERS = 0.6  # the other sensors' similarity deviations, at most this share of it
_STEP_COND = 0.05  # predicted-motion eigenvalue ratio for a per-axis (not isotropic) fit
_STEP_CHUNKS = 5  # chunks per calib_step_window_s
_RING_LEN, _RING_HEAD, _RING_QUIET_UNTIL = 0, 1, 2  # as _step_detector_kernels.R_*
_CHANGE_MEMORY_S = 0.25  # time constant of the twist's recent change, for isolation
_ISOLATION_FLOOR = 0.1  # the isolation's twist prior: at least this share of the limits
_KEEP_ROWS = [np.array([r for r in range(2 * N_SENSORS) if r // 2 != i]) for i in range(N_SENSORS)]
_POSE0_VAR_MM2 = 1e-6
_POSE0_VAR_RAD2 = 1e-12  # predicted counts a frame needs to give a similarity sample


def unobservable_calibration_directions() -> np.ndarray:
    """U (9, 2): unit directions in the calibration sub-state the mice cannot observe.

    Column 0: all log resolutions together (global scale); column 1: all misalignments
    together (common orientation, held with the positions).
    """
    u = np.zeros((_N_CALIB, 2))
    u[S.calib_res_offsets(), 0] = 1.0
    u[S.calib_misalign_offsets(), 1] = 1.0
    return u / np.linalg.norm(u, axis=0)


def calibration_prior_variance(params: RobotParams) -> np.ndarray:
    """Prior variance (9,) of the calibration states: each resolution's and orientation's
    standard deviation where the parameters give one (``res_x_mm_std`` relative to its
    value: a log ratio), else the configured ``res_prior_std`` and ``misalign_prior_std_rad``."""
    cfg = params.estimator
    out = np.empty(_N_CALIB)
    for i, sp in enumerate(params.sensors):
        stds = (
            cfg.res_prior_std if sp.res_x_mm_std is None else sp.res_x_mm_std / sp.res_x_mm,
            cfg.res_prior_std if sp.res_y_mm_std is None else sp.res_y_mm_std / sp.res_y_mm,
            cfg.misalign_prior_std_rad
            if sp.orientation_rad_std is None
            else sp.orientation_rad_std,
        )
        out[3 * i : 3 * i + 3] = np.square(stds)
    return out


def observable_projector() -> np.ndarray:
    """Pi (9, 9) = I - U U^T: removes the unobservable calibration directions."""
    u = unobservable_calibration_directions()
    return np.eye(_N_CALIB) - u @ u.T


def exp_jacobian(u: np.ndarray) -> np.ndarray:
    """d se2.exp(u) / du, shape (3, 3), u = (v_x T, v_y T, omega T)."""
    out = np.empty((3, 3))
    se2.exp_jacobian_into(float(u[0]), float(u[1]), float(u[2]), out)
    return out


class _Model:
    """The measurement model for one configuration: pure functions of the state."""

    def __init__(self, params: RobotParams) -> None:
        g = Geometry.from_params(params)
        self.positions = g.positions_mm
        self.k0 = g.counts_per_mm
        self.psi0 = g.orientations_rad
        self.signs = g.y_signs
        # A_i = [I | J p_i] rows for the twist; J p = (-p_y, p_x)
        self.jp = np.stack([-self.positions[:, 1], self.positions[:, 0]], axis=1)
        self.mean_radius_mm = float(np.mean(np.hypot(*self.positions.T)))

    def calibration(
        self, x: np.ndarray, self_cal: bool, ripple: bool = False
    ) -> tuple[np.ndarray, np.ndarray]:
        """(counts_per_mm (3, 2), orientations_rad (3,)) at the state: the calibration
        states when ``self_cal``, times the floor ripple's scale when ``ripple``."""
        if not self_cal and not ripple:
            return self.k0, self.psi0
        c = x[S.calib].reshape(N_SENSORS, 3) if self_cal else np.zeros((N_SENSORS, 3))
        log_k = c[:, :2]
        if ripple:  # about its mean: a common scale is the speed's (_propagate_pose)
            h = x[S.ripple]
            log_k = log_k + (h - h.mean())[:, None]
        return self.k0 * np.exp(log_k), self.psi0 + c[:, 2]

    def sensor_travel_mm(self, twist: np.ndarray, dt: float) -> np.ndarray:
        """Each sensor point's travel over a frame at ``twist`` (3,), mm: |v + omega J p| T."""
        u = twist[:2][None, :] + twist[2] * self.jp
        return np.hypot(u[:, 0], u[:, 1]) * dt

    @staticmethod
    def ripple_jacobian(zhat: np.ndarray) -> np.ndarray:
        """dz/dh (6, 3): the ripple about its mean scales both axes of its sensor,
        dz_i/dh_j = z_i (delta_ij - 1/3)."""
        hr = np.repeat(zhat[:, None] * (-1.0 / N_SENSORS), N_SENSORS, axis=1)
        for i in range(N_SENSORS):
            hr[2 * i : 2 * i + 2, i] += zhat[2 * i : 2 * i + 2]
        return hr

    def twist_matrix(self, k: np.ndarray, psi: np.ndarray) -> np.ndarray:
        """H_v (6, 3) for counts per mm ``k`` and orientations ``psi``."""
        c, s = np.cos(psi), np.sin(psi)
        kx = k[:, 0]
        ky = self.signs * k[:, 1]
        jx, jy = self.jp[:, 0], self.jp[:, 1]
        h = np.empty((N_SENSORS, 2, 3))
        # R(-psi) = [[c, s], [-s, c]] applied to [I | J p]
        h[:, 0, 0] = kx * c
        h[:, 0, 1] = kx * s
        h[:, 0, 2] = kx * (c * jx + s * jy)
        h[:, 1, 0] = -ky * s
        h[:, 1, 1] = ky * c
        h[:, 1, 2] = ky * (-s * jx + c * jy)
        return h.reshape(2 * N_SENSORS, 3)

    def calib_jacobian(self, zhat: np.ndarray, k: np.ndarray) -> np.ndarray:
        """dz/d(a_x, a_y, b per sensor), shape (6, 9), from the predicted counts."""
        hc = np.zeros((2 * N_SENSORS, _N_CALIB))
        zx = zhat[0::2]
        zy = zhat[1::2]
        rows_x = np.arange(0, 6, 2)
        cols = np.arange(0, 9, 3)
        hc[rows_x, cols] = zx
        hc[rows_x + 1, cols + 1] = zy
        ratio = k[:, 0] / k[:, 1]
        hc[rows_x, cols + 2] = self.signs * ratio * zy
        hc[rows_x + 1, cols + 2] = -self.signs * zx / ratio
        return hc


class EkfOdometry:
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
        if backend == "auto":
            backend = "numba" if HAVE_NUMBA else "numpy"
        if backend not in ("numpy", "numba", "filterpy"):
            raise ValueError(
                f"backend must be 'auto', 'numpy', 'numba' or 'filterpy', got {backend!r}"
            )
        if backend == "numba" and not HAVE_NUMBA:
            raise ValueError("backend 'numba' needs numba (pip install numba)")
        cfg: EstimatorConfig = params.estimator
        self.config = cfg
        self.params = params
        self.self_calibration = self_calibration
        self.gate_kind = gate
        self.screen = PlausibilityScreen(params)
        self._model = _Model(params)
        self._noise = CountNoise(cfg, self._model.k0)
        self.ripple = cfg.scale_ripple_rms > 0.0
        self._ripple_var = cfg.scale_ripple_rms**2
        self._ripple_len_mm = cfg.scale_ripple_length_mm
        self._texture_mm2_per_mm = cfg.distance_noise_mm_per_sqrt_m**2 / 1000.0
        self._gate: ParityGate | DistanceGate | None
        if gate is Gate.PARITY:
            self._gate = ParityGate(self._model.positions, cfg)
        elif gate is Gate.DISTANCE:
            self._gate = DistanceGate(self._model.positions, cfg)
        else:
            self._gate = None
        self.n = S.dim
        self.x = np.zeros(self.n)
        p0 = np.zeros(self.n)
        p0[S.position] = _POSE0_VAR_MM2  # the start pose is the origin, known to 1 um
        p0[S.heading] = _POSE0_VAR_RAD2
        p0[S.velocity] = cfg.twist_prior_std_mm_s**2
        p0[S.omega] = cfg.omega_prior_std_rad_s**2
        if self_calibration:
            p0[S.calib] = calibration_prior_variance(params)
        if self.ripple:
            p0[S.ripple] = self._ripple_var  # stationary from the start: the floor is there
        self.P = np.diag(p0)
        proj = observable_projector()
        if self_calibration:
            # Hard constraint: no prior variance, no process noise along the unobservable
            # directions, so the gain never moves them (U^T K = 0, kept by Joseph form).
            # The mean log resolution's prior variance (the given parameters' scale is
            # known no better) goes to the scale state, which only the pose sees.
            prior = self.P[S.calib, S.calib].copy()
            self.P[S.calib, S.calib] = proj @ prior @ proj
            u = unobservable_calibration_directions()[:, 0]
            self.P[S.scale, S.scale] = float(u @ prior @ u) / len(S.calib_res_offsets())
            w, vecs = np.linalg.eigh(proj)
            v = vecs[:, w > 0.5]  # (9, 7): the observable calibration coordinates
        else:
            v = np.zeros((_N_CALIB, 0))  # calibration held: no calibration coordinates
        p0[S.residual] = 0.0
        self.P[S.residual, S.residual] = np.diag(
            np.full(2 * N_SENSORS, PHASE_UNKNOWN_COUNT2)
        )  # the sub-count phase of each axis at the start: unknown, ~U(0, 1)
        # the coordinates P is positive definite in: pose, twist, the observable
        # calibration, the ripple when modelled, the residual
        c0_ = S.calib.start
        blocks = [np.eye(self.n)[:c0_], v.T @ np.eye(self.n)[S.calib]]
        if self.ripple:
            blocks.append(np.eye(self.n)[S.ripple])
        if self_calibration:
            blocks.append(np.eye(self.n)[[S.scale]])
        blocks.append(np.eye(self.n)[S.residual])
        self._reduce = np.vstack(blocks)
        # the robot's limits over one frame: (a_max T)^2 per frame (see _process_noise)
        self._twist_limits = np.array(
            [cfg.max_accel_mm_s2, cfg.max_accel_mm_s2, cfg.max_angular_accel_rad_s2]
        )
        qc = np.zeros(_N_CALIB)
        qc[S.calib_res_offsets()] = cfg.res_walk_per_sqrt_m**2
        qc[S.calib_misalign_offsets()] = cfg.misalign_walk_rad_per_sqrt_m**2
        self._q_calib_per_m = proj @ np.diag(qc) @ proj
        self._tw_idx = np.arange(S.twist.start, S.twist.stop)
        self._rho_idx = np.arange(S.residual.start, S.residual.stop)
        self._rip_idx = np.arange(S.ripple.start, S.ripple.stop)
        # states learnt from the parity relations alone (_calibration_gain)
        self._learn_idx = np.concatenate(
            [
                np.arange(S.calib.start, S.calib.stop) if self_calibration else [],
                self._rip_idx if self.ripple else [],
            ]
        ).astype(int)
        self._pair_dirs = pair_directions(self._model.positions)
        self.t_s = start_time_s
        self.health_failures = 0
        self.updates = 0
        self.calibration_steps = 0
        self.last_nis = float("nan")
        self.last_nis_dof = 0
        self._pending_z: np.ndarray | None = None  # a coasted frame's counts, deferred
        self._merged = False  # this frame's counts include a deferred frame's
        self._zero_run = 0
        self._standing = False
        self._held_pose: tuple | None = None
        self._prev_zhat_rate: np.ndarray | None = None  # counts/s predicted last frame
        self._slow_ratios = np.zeros(N_SENSORS)
        self._twist_change2 = (self._twist_limits * cfg.frame_period_s) ** 2  # limits at first
        self._step_szz = np.zeros((2 * N_SENSORS, 2 * N_SENSORS))
        self._step_n = 0
        self._step_chunk_t0: float | None = None
        # the window's chunks: a ring of their block moments and blocks (close_chunk)
        self._step_n_chunks = _STEP_CHUNKS
        self._ring_szz = np.zeros((_STEP_CHUNKS, 2 * N_SENSORS, 2 * N_SENSORS))
        self._ring_blocks = np.zeros(_STEP_CHUNKS)
        self._ring_st = np.array([0.0, 0.0, -math.inf])  # held, oldest's slot, quiet until
        self.step_block_frames = _STEP_BLOCK
        self.step_screen = (float(_STEP_BLOCK * _STEP_MIN_RATE) ** 2, _STEP_MIN)
        self._step_chunk_s = cfg.calib_step_window_s / _STEP_CHUNKS
        self._step_zsum = np.zeros(2 * N_SENSORS)
        self._step_blocks = 0
        self._backend = backend
        self._kf = None
        if backend == "filterpy":
            self._kf = _make_filterpy(self.n)
        self._fast = backend == "numba"
        if self._fast:
            self._init_kernel()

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
        c[kn.C_RIP_VAR], c[kn.C_RIP_LEN] = self._ripple_var, self._ripple_len_mm
        c[kn.C_STEP_WINDOW] = cfg.calib_step_window_s
        c[kn.C_CHANGE_MEMORY] = _CHANGE_MEMORY_S
        # the kernel runs the parity gate's accept branch only; its other decisions, and
        # every other gate, stay with the gate object (kind 2: kernel for the process only)
        if self._gate is None:
            self._gate_kind = 0
        elif type(self._gate) is ParityGate:
            self._gate_kind = 1
            c[kn.C_THR3] = self._gate.threshold3
            c[kn.C_THR1] = self._gate.threshold1
            c[kn.C_MEMORY] = self._gate.memory
        else:
            self._gate_kind = 2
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

    # ------------------------------------------------------------------ internals
    def _twist_negligible(self, dt: float) -> bool:
        k, psi = self._model.calibration(self.x, self.self_calibration, self.ripple)
        zhat = self._model.twist_matrix(k, psi) @ self.x[S.twist] * dt
        return bool(np.abs(zhat).max() < self.config.standstill_counts)

    def _forget_phase(self, rows: np.ndarray | None = None) -> None:
        """The sub-count phase of these residual rows (all by default) becomes unknown:
        variance 1/12, uncorrelated; the mean is the caller's."""
        rr = self._rho_idx if rows is None else rows
        self.P[rr, :] = 0.0
        self.P[:, rr] = 0.0
        self.P[rr, rr] = PHASE_UNKNOWN_COUNT2

    def _idle_result(self, frame: Frame) -> StepResult:
        # Standing, the pose and its covariance are held: build them once per standstill
        # (the covariance read-only, since every frame's sample shares it). The tuples are
        # made with tuple.__new__: a NamedTuple's own __new__ costs twice as much, and a
        # standing frame is nothing but this overhead.
        held = self._held_pose
        if held is None:
            cov = self.P[S.pose, S.pose].copy()
            cov.flags.writeable = False
            held = self._held_pose = (float(self.x[0]), float(self.x[1]), float(self.x[2]), cov)
        t = frame.t_end_s
        gate = self._gate
        rec = (
            None
            if gate is None
            else _new_tuple(GateRecord, (t, gate.name, 0.0, 0.0, Decision.IDLE, None, _NO_DETAIL))
        )
        return _new_tuple(StepResult, (_new_tuple(PoseSample, (t, *held)), rec, None))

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
        filtered = gate.filtered if gk == 1 else self._no_filter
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
            *self._k_args,
            filtered,
            self._slow_ratios,
            self._twist_change2,
            self._zhat_buf,
            self._r_buf,
            self._ratios_buf,
            out,
        )
        if code != _kern.ACCEPTED:
            return self._step(frame, z, dt, predicted=True)
        self._prev_zhat_rate = prev
        steps = self.calibration_steps
        if cal and gk == 1 and all_present:
            self._watch_steps_tail(z, dt)
        return self._accepted_result(frame, steps)

    def _accepted_result(self, frame: Frame, steps_before: int) -> StepResult:
        """The end of a frame the kernel accepted: health, the pose and the gate record
        (``steps_before``: the calibration steps before the frame's step detector)."""
        out = self._out_buf
        gk = self._gate_kind
        gate = self._gate
        cal = self.self_calibration
        self.last_nis = float(out[_kern.O_NIS])
        self.last_nis_dof = 2 * N_SENSORS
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
        if gk == 1:
            detail: dict = {"nis": self.last_nis}
            if not health_ok:
                detail["health"] = "fail"
            rec = GateRecord(
                frame.t_end_s,
                gate.name,
                float(out[_kern.O_STAT]),  # type: ignore[union-attr]
                self._kcfg[_kern.C_THR3],
                Decision.ACCEPT,
                None,
                detail,
            )
        calib = xx[S.calib].copy() if cal else None
        return StepResult(pose, rec, calib)

    def _step(self, frame: Frame, z: np.ndarray, dt: float, predicted: bool = False) -> StepResult:
        """A frame on the numpy (or filterpy) path; ``predicted``: the kernel did step 1."""
        model = self._model
        if not predicted:
            self._process_noise(dt)
        k, psi = model.calibration(self.x, self.self_calibration, self.ripple)
        hv = model.twist_matrix(k, psi)
        if predicted:
            r = self._r_buf.copy()
        else:
            r = self._integrate_counts(z, dt, k, hv, frame.report_interval_s)
        return self._gate_update(frame, z, dt, k, psi, hv, r)

    def _process_noise(self, dt: float) -> None:
        """Step 1a: the twist within the robot's limits over the frame, the calibration's
        random walk (per metre driven), the ripple moving on along each sensor's travel
        (Gauss-Markov in distance). All from the prior twist."""
        model = self._model
        tw = self.x[S.twist]
        qtw = (self._twist_limits * dt) ** 2
        qc = None
        if self.self_calibration:
            dist_m = (math.hypot(tw[0], tw[1]) + abs(tw[2]) * model.mean_radius_mm) * dt
            qc = self._q_calib_per_m * (dist_m * 1e-3)
        decay = q_rip = None
        if self.ripple:
            decay = np.exp(-model.sensor_travel_mm(tw, dt) / self._ripple_len_mm)
            q_rip = self._ripple_var * (1.0 - decay * decay)
        if self._kf is not None:
            self._process_noise_filterpy(qtw, qc, decay, q_rip)
            return
        p = self.P
        if decay is not None:
            rp = S.ripple
            p[rp] *= decay[:, None]
            p[:, rp] *= decay[None, :]
            p[self._rip_idx, self._rip_idx] += q_rip
            self.x[rp] *= decay
        p[self._tw_idx, self._tw_idx] += qtw
        if qc is not None:
            p[S.calib, S.calib] += qc

    def _integrate_counts(
        self,
        z: np.ndarray,
        dt: float,
        k: np.ndarray,
        hv: np.ndarray,
        interval_s: np.ndarray | None,
    ) -> np.ndarray:
        """Step 1b: the count residual integrates the frame's predicted counts, rho += H_v v
        T, with their process noise; returns the counts' (edge) variance R."""
        model = self._model
        x = self.x
        zhat_rate = hv @ x[S.twist]
        zhat = zhat_rate * dt
        g = np.zeros((2 * N_SENSORS, S.motion.stop - S.motion.start))
        g[:, : S.twist.stop - S.twist.start] = hv * dt
        if self.self_calibration:
            g[:, S.calib.start - S.motion.start : S.calib.stop - S.motion.start] = (
                model.calib_jacobian(zhat, k)
            )
        if self.ripple:
            g[:, S.ripple.start - S.motion.start :] = model.ripple_jacobian(zhat)
        dz = None
        if self._prev_zhat_rate is not None:
            dz = (zhat_rate - self._prev_zhat_rate) * dt
        q_rho = self._noise.process_variance(zhat)
        r = self._noise.quantisation_variance(zhat, z, dt, interval_s, dz)
        if self._kf is None:
            p = self.P
            m, rr_ = S.motion, S.residual
            p[rr_] += g @ p[m]
            p[:, rr_] += p[:, m] @ g.T
            p[self._rho_idx, self._rho_idx] += q_rho
            x[rr_] += zhat
        else:
            self._integrate_counts_filterpy(g, q_rho, zhat)
        return r

    def _gate_update(
        self,
        frame: Frame,
        z: np.ndarray,
        dt: float,
        k: np.ndarray,
        psi: np.ndarray,
        hv: np.ndarray,
        r: np.ndarray,
    ) -> StepResult:
        """Steps 2-4 (innovation, gate, update, pose) on the numpy or filterpy path."""
        model = self._model
        cfg_cal = self.self_calibration
        x = self.x
        # 2. innovation and its covariance, before any gain
        rho = x[S.residual]
        y = z - rho
        s = self.P[S.residual, S.residual] + np.diag(r)
        present = np.asarray(frame.present, dtype=bool)
        outcome: GateOutcome | None = None
        # 3. the gate
        tw_prior = self.x[S.twist].copy()
        if self._gate is not None:
            b = self._gate.matrix(k, psi, model.signs)
            outcome = self._gate.test(b, y, s, present, self._isolation_cov(s, hv, dt))
            use = outcome.use
        else:
            use = present
        rows = np.repeat(use, 2)
        if rows.any():
            if rows.all():
                yr, sr, rr, idx = y, s, r, self._rho_idx
            else:
                yr, sr, rr = y[rows], s[np.ix_(rows, rows)], r[rows]
                idx = self._rho_idx[rows]
            sinv = _inv(sr)
            self.last_nis = float(yr @ sinv @ yr)
            pc = self.P[:, idx]
            kg = pc @ sinv
            self._calibration_gain(kg, pc, sr, use, k, psi)
            self.x = self.x + kg @ yr
            if self._kf is None:
                # Joseph form (I-KH)P(I-KH)^T + KRK^T with H the row selector, expanded
                # to thin products: P - K P_r. - P_.r K^T + K (P_rr + R) K^T (exact for
                # any K; the same matrix as the full product, tested to 1e-9).
                kp = kg @ pc.T
                pj = self.P - kp - kp.T + (kg @ sr) @ kg.T
            else:  # the reference: filterpy's predictions, the full Joseph product
                hsel = np.zeros((idx.size, self.n))
                hsel[np.arange(idx.size), idx] = 1.0
                a = np.eye(self.n) - kg @ hsel
                pj = a @ self.P @ a.T + (kg * rr) @ kg.T
            self.P = 0.5 * (pj + pj.T)
            self.last_nis_dof = int(yr.size)
        else:
            self.last_nis = float("nan")
            self.last_nis_dof = 0
        # re-anchor the residual on the frame's counts; a sensor left out (faulty, coasted,
        # absent) loses its sub-count phase: its residual restarts from the prior,
        # uncorrelated, so a fault's counts never linger in the state. Except the first
        # coast with all three sensors present: its counts are kept for the next frame to
        # measure with its own (the residual still holds this frame's prediction). What no
        # single exclusion explains is most often timing, a report of one mouse landing in
        # the next frame, and the two frames together are consistent; if they are not,
        # that second coast drops both.
        if (
            outcome is not None
            and outcome.decision is Decision.COAST
            and not self._merged
            and bool(present.all())
        ):
            self._pending_z = z.copy()
        else:
            self.x[S.residual] -= np.where(rows, z, 0.0)
            if not rows.all():
                lost = self._rho_idx[~rows]
                self.x[lost] = 0.0
                self._forget_phase(lost)
        # 4. the pose, with the frame's posterior twist
        self._propagate_pose(dt)
        self._prev_zhat_rate = hv @ self.x[S.twist]
        lam = self._change_memory(dt)
        self._twist_change2 = lam * self._twist_change2 + (1.0 - lam) * np.square(
            self.x[S.twist] - tw_prior
        )
        if cfg_cal and outcome is not None and rows.any():
            self._watch_steps(outcome, z, k, dt)
        health_ok = self._health()
        self.updates += 1
        xx = self.x
        pose = PoseSample(
            frame.t_end_s, float(xx[0]), float(xx[1]), float(xx[2]), self.P[S.pose, S.pose].copy()
        )
        rec = None
        if outcome is not None:
            detail: dict = {"nis": self.last_nis}
            if not health_ok:
                detail["health"] = "fail"
            rec = outcome.record(frame.t_end_s, self._gate.name, detail)  # type: ignore[union-attr]
        calib = xx[S.calib].copy() if cfg_cal else None
        return StepResult(pose, rec, calib)

    def _change_memory(self, dt: float) -> float:
        return math.exp(-dt / _CHANGE_MEMORY_S)

    def _isolation_cov(self, s: np.ndarray, hv: np.ndarray, dt: float) -> np.ndarray:
        """S with the twist's prior narrowed from the robot's limits to what the twist has
        been doing (4 x the recent mean square change per frame, at least a tenth of the
        limits): the leave-one-out hypotheses are told apart by the motion prior, and
        a limit-wide prior lets a faulty sensor's reading pass for a manoeuvre. Only the
        isolation is scored with it; the estimate keeps the limits."""
        lim = (self._twist_limits * dt) ** 2
        narrow = np.clip(4.0 * self._twist_change2, _ISOLATION_FLOOR**2 * lim, lim)
        g = hv * dt
        return s - (g * (lim - narrow)) @ g.T

    def _calibration_gain(
        self,
        kg: np.ndarray,
        pc: np.ndarray,
        sr: np.ndarray,
        use: np.ndarray,
        k: np.ndarray,
        psi: np.ndarray,
    ) -> None:
        """The calibration's and the ripple's rows of the gain, from the parity relations
        alone (in place): what makes them change is a violation of the rig's rigidity,
        never the motion prior. A calibration error that looks like a motion (in a
        straight run, scales of the sensors' axes that read as a turn) cannot then be
        traded for one, whatever the twist's prior says; the Joseph form keeps P exact for
        this gain. ``kg`` (n, m), ``pc`` = P[:, rows] (n, m), ``sr`` (m, m)."""
        learn = self._learn_idx
        if not learn.size:
            return
        b = parity_matrix(self._pair_dirs, counts_to_body_maps(k, psi, self._model.signs))
        n_use = int(use.sum())
        if n_use == N_SENSORS:
            bu = b
        elif n_use == N_SENSORS - 1:  # relation j is the pair of the other two
            j = int(np.flatnonzero(~use)[0])
            bu = b[j : j + 1, np.repeat(use, 2)]
        else:
            kg[learn] = 0.0
            return
        c = bu @ sr @ bu.T
        kg[learn] = (pc[learn] @ bu.T) @ np.linalg.solve(c, bu)

    def _process_noise_filterpy(
        self,
        qtw: np.ndarray,
        qc: np.ndarray | None,
        decay: np.ndarray | None,
        q_rip: np.ndarray | None,
    ) -> None:
        n = self.n
        f = np.eye(n)
        q = np.zeros((n, n))
        q[self._tw_idx, self._tw_idx] = qtw
        if qc is not None:
            q[S.calib, S.calib] = qc
        if decay is not None:
            f[self._rip_idx, self._rip_idx] = decay
            q[self._rip_idx, self._rip_idx] = q_rip
        kf = self._kf
        kf.x, kf.P = self.x, self.P
        kf.F, kf.Q, kf.fx = f, q, None
        kf.predict()
        self.x, self.P = kf.x, kf.P

    def _integrate_counts_filterpy(
        self, g: np.ndarray, q_rho: np.ndarray, zhat: np.ndarray
    ) -> None:
        n = self.n
        f = np.eye(n)
        f[S.residual, S.motion] = g
        q = np.zeros((n, n))
        q[self._rho_idx, self._rho_idx] = q_rho
        kf = self._kf
        kf.x, kf.P = self.x, self.P
        kf.F, kf.Q = f, q
        kf.fx = lambda xx: _shift(xx, S.residual, zhat)
        kf.predict()
        self.x, self.P = kf.x, kf.P

    def _joseph(self, h: np.ndarray, r: np.ndarray, y: np.ndarray, s: np.ndarray) -> None:
        k = self.P @ h.T @ np.linalg.inv(s)
        self.x = self.x + k @ y
        a = np.eye(self.n) - k @ h
        p = a @ self.P @ a.T + k @ r @ k.T
        self.P = 0.5 * (p + p.T)

    def _propagate_pose(self, dt: float) -> None:
        """Step 4: pose (+)= exp(u), u = twist T e^{-(a_mean + h_mean)}, with P <- F P F^T.

        The counts see the robot's motion at the common scale of the resolutions (their
        mean log ratio, which the given parameters fix no better than they are known) and
        of the floor's ripple (its mean over the sensors); neither can be told from the
        speed, so the twist state is the motion at that scale and the pose takes it off
        here: the common scale enters the pose, and its covariance, but no count.
        """
        x = self.x
        common = float(x[S.scale])
        if self.ripple:
            common += float(np.mean(x[S.ripple]))
        scale = math.exp(-common)
        u = x[S.twist] * (dt * scale)
        inc = se2.exp(u)
        phi = float(x[S.heading])
        c, s = math.cos(phi), math.sin(phi)
        dx, dy = float(inc[0]), float(inc[1])
        fp = np.array([[1.0, 0.0, -s * dx - c * dy], [0.0, 1.0, c * dx - s * dy], [0.0, 0.0, 1.0]])
        ej = exp_jacobian(u)
        fu = np.empty((3, 3))  # d pose / d u
        fu[0] = c * ej[0] - s * ej[1]
        fu[1] = s * ej[0] + c * ej[1]
        fu[2] = ej[2]
        ft = fu * (dt * scale)
        dscale = -(fu @ u)  # d pose / d(common log scale)
        fc = np.zeros((3, self.n))  # d pose / d(scale, ripple)
        fc[:, S.scale] = dscale
        if self.ripple:
            fc[:, S.ripple] = dscale[:, None] / N_SENSORS
        new_pose = np.array([x[0] + c * dx - s * dy, x[1] + s * dx + c * dy, phi + float(inc[2])])
        if self._kf is None:
            p = self.P
            g = fp @ p[S.pose] + ft @ p[S.twist] + fc @ p
            p[S.pose] = g
            col = p[:, S.pose] @ fp.T + p[:, S.twist] @ ft.T + p @ fc.T
            p[:, S.pose] = col
            self.P = 0.5 * (p + p.T)
            x[S.pose] = new_pose
        else:
            f = np.eye(self.n)
            f[S.pose, S.pose] = fp
            f[S.pose, S.twist] = ft
            f[S.pose, S.calib.start :] += fc[:, S.calib.start :]
            kf = self._kf
            kf.x, kf.P = self.x, self.P
            kf.F = f
            kf.Q = np.zeros((self.n, self.n))
            kf.fx = lambda xx: _with_pose(xx, new_pose)
            kf.predict()
            self.x = kf.x
            self.P = 0.5 * (kf.P + kf.P.T)

    def _health(self, cheap_ok: bool | None = None) -> bool:
        """The health check; ``cheap_ok``: its finite/diagonal part, already computed."""
        p = self.P
        if cheap_ok is None:
            ok = (
                math.isfinite(float(self.x.sum()) + float(p.sum()))
                and float(p.diagonal().min()) >= 0
            )
        else:
            ok = cheap_ok
        if ok and self.updates % self.config.pd_check_every_frames == 0:
            try:
                # PD up to the exactly-zero rows (pose at the start): add nothing, test the
                # strictly positive part.
                pr = self._reduce @ p @ self._reduce.T
                d = pr.diagonal() > 0.0
                _cholesky(pr if d.all() else pr[np.ix_(d, d)])
            except np.linalg.LinAlgError:
                ok = False
        if not ok:
            self.health_failures += 1
        return ok

    # ------------------------------------------------------------------ steps
    def _watch_steps(self, outcome: GateOutcome, z: np.ndarray, k: np.ndarray, dt: float) -> None:
        """Calibration-step detector (module docstring, "Calibration steps"), numpy path."""
        cfg = self.config
        if outcome.ratios is not None:  # the kernel's filtered ratios, kept alike
            lam = math.exp(-dt / max(cfg.calib_step_window_s, dt))
            self._slow_ratios = lam * self._slow_ratios + (1.0 - lam) * np.minimum(
                outcome.ratios, 4.0
            )
        if outcome.decision is Decision.ACCEPT and outcome.use.all():
            self._watch_steps_tail(z, dt)

    def _watch_steps_tail(self, z: np.ndarray, dt: float) -> None:
        """One accepted frame with all three sensors: accumulate its second moments; at
        the end of each chunk, the direct similarity estimates and the step test."""
        zs = self._step_zsum
        zs += z
        self._step_n += 1
        if self._step_n < _STEP_BLOCK:
            return
        # the second moments of block sums: the quantisation error of a sum of counts is
        # that of one count (it does not add up), so the regression is not diluted
        self._step_szz += zs[:, None] * zs
        self._step_blocks += 1
        zs[:] = 0.0
        self._step_n = 0
        t = self.t_s
        if self._step_chunk_t0 is None:
            self._step_chunk_t0 = t
            return
        if t - self._step_chunk_t0 < self._step_chunk_s:
            return
        self._close_step_chunk(t)

    def _step_maps(self) -> tuple[np.ndarray, np.ndarray]:
        """(G (6, 6), ks (6,)) at the current calibration: G z = each sensor's counts as
        predicted by the least-squares twist of the other two; ks z = the counts in mm in
        each sensor's right-handed frame."""
        if self._fast:
            g = np.empty((2 * N_SENSORS, 2 * N_SENSORS))
            ks = np.empty(2 * N_SENSORS)
            if _step_kern.step_maps(self.x, *self._k_args[:4], self.ripple, g, ks):
                return g, ks
        kk, psi = self._model.calibration(self.x, True, self.ripple)
        hv = self._model.twist_matrix(kk, psi)
        g = np.zeros((2 * N_SENSORS, 2 * N_SENSORS))
        for i in range(N_SENSORS):
            o = _KEEP_ROWS[i]
            g[2 * i : 2 * i + 2, o] = hv[2 * i : 2 * i + 2] @ np.linalg.pinv(hv[o])
        ks = np.empty(2 * N_SENSORS)
        ks[0::2] = 1.0 / kk[:, 0]
        ks[1::2] = self._model.signs / kk[:, 1]
        return g, ks

    def _close_step_chunk(self, t: float) -> None:
        """The end of a chunk: its moments into the window's ring, the screens, and when a
        step is a candidate, its hypotheses (:meth:`_step_candidate`)."""
        if self._fast:
            candidate = _step_kern.close_chunk(
                self._ring_szz, self._ring_blocks, self._ring_st, self._step_szz,
                float(self._step_blocks), t, self.x, *self._k_args[:4], self.ripple,
                *self.step_screen,
                np.empty((2 * N_SENSORS, 2 * N_SENSORS)), np.empty(2 * N_SENSORS),
            )  # fmt: skip
        else:
            candidate = self._close_chunk_numpy(t)
        self._step_blocks = 0
        self._step_chunk_t0 = t
        if candidate:
            self._step_candidate(t)

    def _window_chunks(self) -> tuple[np.ndarray, float]:
        """The window's chunks' block moments, oldest first (n, 6, 6), and their blocks."""
        ln, head = int(self._ring_st[_RING_LEN]), int(self._ring_st[_RING_HEAD])
        order = [(head + c) % self._step_n_chunks for c in range(ln)]
        return self._ring_szz[order], float(self._ring_blocks[order].sum())

    def _close_chunk_numpy(self, t: float) -> bool:
        """close_chunk (estimator._step_detector_kernels) on the numpy path."""
        st, n_win = self._ring_st, self._step_n_chunks
        ln, head = int(st[_RING_LEN]), int(st[_RING_HEAD])
        if ln < n_win:
            slot, ln = (head + ln) % n_win, ln + 1
        else:
            slot, head = head, (head + 1) % n_win
        self._ring_szz[slot] = self._step_szz
        self._ring_blocks[slot] = self._step_blocks
        self._step_szz[:] = 0.0
        st[_RING_LEN], st[_RING_HEAD] = ln, head
        if ln < n_win or t < st[_RING_QUIET_UNTIL]:
            return False
        g, ks = self._step_maps()
        chunks, n_blocks = self._window_chunks()
        q, den, _, _ = _similarities(chunks.sum(axis=0), g, ks)
        # enough motion: on average _STEP_MIN_RATE predicted counts per frame (smaller k)
        kmin = 1.0 / np.max(np.abs(ks).reshape(N_SENSORS, 2), axis=1)
        if np.any(den * kmin**2 < n_blocks * (_STEP_BLOCK * _STEP_MIN_RATE) ** 2):
            return False
        return bool(np.abs(q - 1.0).max() >= _STEP_MIN)  # smaller: left to the random walk

    def _step_candidate(self, t: float) -> None:
        """A similarity change in the window: which sensor's step explains it, if one."""
        cfg = self.config
        g, ks = self._step_maps()
        chunks, n_blocks = self._window_chunks()
        tot = chunks.sum(axis=0)
        q, den, _, _ = _similarities(tot, g, ks)
        kmin = 1.0 / np.max(np.abs(ks).reshape(N_SENSORS, 2), axis=1)
        if np.any(den * kmin**2 < n_blocks * (_STEP_BLOCK * _STEP_MIN_RATE) ** 2):
            return  # (screened already, unless the kernel's maps were singular)
        dev = np.abs(q - 1.0)
        if dev.max() < _STEP_MIN:
            return
        # hypotheses: sensor j stepped by q_j; correct its counts, re-predict the others
        resid = np.full(N_SENSORS, np.inf)
        for j in range(N_SENSORS):
            corr = np.eye(2 * N_SENSORS)
            corr[2 * j : 2 * j + 2, 2 * j : 2 * j + 2] /= q[j].real ** 2 + q[j].imag ** 2
            c_, s_ = q[j].real, q[j].imag  # u' = conj(q) u / |q|^2 in the complex frame
            blk = np.array([[c_, s_], [-s_, c_]])
            ksj = ks[2 * j : 2 * j + 2]
            corr[2 * j : 2 * j + 2, 2 * j : 2 * j + 2] = (
                (blk / ksj[:, None]) * ksj[None, :] / (c_ * c_ + s_ * s_)
            )
            qh, _, _, _ = _similarities(tot, g @ corr, ks)
            resid[j] = np.abs(np.delete(qh, j) - 1.0).max()
        j = int(np.argmin(resid))
        if resid[j] > _STEP_OTHERS * dev[j] or resid[j] > 0.5 * np.delete(resid, j).min():
            return  # no single sensor explains it
        pj = self.P.diagonal()[S.calib][3 * j : 3 * j + 3]
        allowed = pj.max()
        if self.ripple:  # the floor's ripple moves the sensor's scale too
            allowed += self.P[S.ripple_of(j + 1), S.ripple_of(j + 1)]
        # and the floor's texture noise scatters the window's own estimate: over a travel
        # D = sqrt(n_blocks * sum |v|^2) its variance is about 2 c D / sum |v|^2 (the
        # measured sensor's noise and that of the two predicting it)
        allowed += 2.0 * self._texture_mm2_per_mm * math.sqrt(n_blocks / den[j])
        if dev[j] < _STEP_NSIGMA * math.sqrt(max(allowed, 0.0)):
            return  # within what the filter still allows for that sensor: it learns it
        qj = q[j]
        rel, ang = abs(qj) - 1.0, math.atan2(qj.imag, qj.real)
        if max(abs(rel), abs(ang)) > cfg.calib_step_max_rel:
            return  # a lift-off (scale -1) or worse: a fault, not a floor
        qc = np.empty(len(chunks), dtype=complex)
        dc = np.empty(len(chunks))
        for n_, ch in enumerate(chunks):
            qq, dd, _, _ = _similarities(ch, g, ks)
            qc[n_], dc[n_] = qq[j], dd[j]
        scatter = math.sqrt(float(np.sum(dc * np.abs(qc - qj) ** 2) / np.sum(dc)))
        if scatter > cfg.calib_step_scatter:
            return  # not one consistent similarity over the window: random readings
        # per-axis scales and rotation: A = C_uv C_vv^-1 = diag(e_x, e_y) R(-delta)
        _, _, cuv_all, cvv_all = _similarities(tot, g, ks)
        cuv, cvv = cuv_all[j], cvv_all[j]
        w = np.linalg.eigvalsh(cvv)
        if w[0] > _STEP_COND * w[1]:
            amat = cuv @ np.linalg.inv(cvv)
            ex, ey = math.hypot(*amat[0]), math.hypot(*amat[1])
            delta = 0.5 * (math.atan2(amat[0, 1], amat[0, 0]) + math.atan2(-amat[1, 0], amat[1, 1]))
            dax, day = math.log(ex), math.log(ey)
        else:  # one direction barely excited: the isotropic similarity
            dax = day = math.log1p(rel)
            delta = -ang
        self._declare_step(j + 1, dax, day, delta)
        self._ring_st[_RING_QUIET_UNTIL] = t + cfg.calib_step_window_s

    def _declare_step(self, sensor: int, dax: float, day: float, delta: float) -> None:
        """Re-initialise the sensor's calibration states at the direct estimate."""
        cfg = self.config
        idx = np.arange(S.res(sensor).start, S.res(sensor).stop)
        idx_mis = S.misalign(sensor).start
        self.x[idx[0]] += dax
        self.x[idx[1]] += day
        self.x[idx_mis] += delta
        allidx = np.append(idx, idx_mis)
        self.P[allidx, :] = 0.0
        self.P[:, allidx] = 0.0
        self.P[idx, idx] = cfg.calib_step_res_std**2
        self.P[idx_mis, idx_mis] = cfg.calib_step_misalign_std_rad**2
        self.calibration_steps += 1
        self._ring_st[_RING_LEN] = self._ring_st[_RING_HEAD] = 0.0
        self._step_szz[:] = 0.0
        self._step_zsum[:] = 0.0
        self._step_n = 0
        self._step_blocks = 0
        self._step_chunk_t0 = None
        self._slow_ratios[:] = 0.0


def _similarities(szz: np.ndarray, g: np.ndarray, ks: np.ndarray):  # noqa: ANN202
    """From the second moments of the counts: per sensor the complex similarity q (3,)
    of its measured against its predicted motion (u = q v in its complex frame), sum
    |v|^2 (3,), and the blocks sum u v^T, sum v v^T (3, 2, 2), all in mm."""
    cmp_ = (ks[:, None] * (szz @ g.T)) * ks[None, :]
    cpp = (ks[:, None] * (g @ szz @ g.T)) * ks[None, :]
    cuv = np.empty((N_SENSORS, 2, 2))
    cvv = np.empty((N_SENSORS, 2, 2))
    for i in range(N_SENSORS):
        sl = slice(2 * i, 2 * i + 2)
        cuv[i], cvv[i] = cmp_[sl, sl], cpp[sl, sl]
    den = cvv[:, 0, 0] + cvv[:, 1, 1]
    with np.errstate(invalid="ignore", divide="ignore"):
        q = (cuv[:, 0, 0] + cuv[:, 1, 1] + 1j * (cuv[:, 1, 0] - cuv[:, 0, 1])) / den
    return q, den, cuv, cvv


def _shift(x: np.ndarray, part: slice, delta: np.ndarray) -> np.ndarray:
    out = x.copy()
    out[part] += delta
    return out


def _with_pose(x: np.ndarray, pose: np.ndarray) -> np.ndarray:
    out = x.copy()
    out[S.pose] = pose
    return out


def _make_filterpy(n: int):  # noqa: ANN202 - filterpy is wrapped, never exposed
    from filterpy.kalman import ExtendedKalmanFilter

    class _Ekf(ExtendedKalmanFilter):
        fx = None

        def predict_x(self, u=0):  # noqa: ANN001, ANN202
            if self.fx is None:
                self.x = self.F @ self.x
            else:
                self.x = self.fx(self.x)

    kf = _Ekf(dim_x=n, dim_z=2 * N_SENSORS)
    return kf

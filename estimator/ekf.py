r"""The extended Kalman filter: pose, body twist and per-sensor calibration from six counts.

Symbols (state layout in :mod:`estimator.state`): pose :math:`(x, y, \varphi)` in F, body
twist :math:`\xi = (v_x, v_y, \omega)`, per sensor i the log resolution ratios
:math:`a_i = (a_{x,i}, a_{y,i})` (:math:`k_i = k_{0,i} e^{a_i}` counts/mm) and the
misalignment :math:`b_i` (:math:`\psi_i = \psi_{0,i} + b_i`); T the frame period.

Quantisation is modelled where it happens. A mouse reports the integer part of its
accumulated motion, so a frame's count is the difference of two cumulative quantisation
errors: consecutive frames' errors are anti-correlated and do not add up over a run. The
state therefore carries the count residual :math:`\rho` (6,), the predicted minus the
measured cumulative count of each axis: the frame's counts measure :math:`\rho` with
white noise of one edge (:math:`\sigma_q^2/2` and the report timing error), while the
errors that do add up (distance, scale ripple, asynchrony: :mod:`estimator.noise`) are
process noise on it.

One frame, in this order:

1. **Process**: white-noise acceleration on the twist, :math:`P_{\xi\xi} \mathrel{+}=
   \mathrm{diag}(q_v, q_v, q_\omega)\,T`; calibration random walk :math:`P_{cc}
   \mathrel{+}= \Pi Q_c \Pi\, s` (s the metres driven, :math:`\Pi` the projector that
   keeps noise out of the unobservable directions, see "Observability"); then the
   residual integrates the frame's predicted counts (exact model, DESIGN.md)
   :math:`\rho \mathrel{+}= \hat z`, :math:`\hat z_i = \mathrm{diag}(k_{x,i}, s_i
   k_{y,i})\,R(-\psi_i)\,(v + \omega J p_i)\,T`, with Jacobians
   :math:`\partial \hat z/\partial\xi = H_v T`, :math:`\partial \hat z_{x,i}/\partial
   a_{x,i} = \hat z_{x,i}`, :math:`\partial \hat z_{y,i}/\partial a_{y,i} = \hat
   z_{y,i}`, :math:`\partial \hat z_i/\partial b_i = (s_i \tfrac{k_x}{k_y}\hat z_{y,i},\
   -s_i\tfrac{k_y}{k_x}\hat z_{x,i})`, plus the process noise of :mod:`estimator.noise`.
2. **Gate before gain**: innovation :math:`y = z - \rho` and :math:`S = P_{\rho\rho} +
   R` are computed here; the gate (:mod:`estimator.gate`) tests the parity vector
   :math:`By` with :math:`BSB^\top` (twist uncertainty cancels, calibration uncertainty
   stays) and chooses the sensors.
3. **Update** with those rows only, Joseph form :math:`P = (I-KH)P(I-KH)^\top + KRK^\top`
   (H selects rows of :math:`\rho`; expanded to thin products), symmetrised; then
   :math:`\rho \mathrel{-}= z` (re-anchored on the measured counts). A sensor left out
   (isolated, coasted, absent) restarts its residual from the prior, uncorrelated: its
   sub-count phase is lost, and a fault's counts never linger in the state.
4. **Pose**: :math:`(x,y,\varphi) \leftarrow (x,y,\varphi) \oplus \exp(\xi T)` with the
   posterior twist (the frame's own motion), :math:`P \leftarrow F P F^\top`.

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
directions (:math:`\Pi = I - UU^\top`), so they receive no process noise and keep their
prior value and prior variance (the mice give them no information); the observable
combinations (resolution ratios between sensors and axes, relative misalignments) are
estimated. A gyro or an absolute fix makes them observable: :meth:`EkfOdometry.update_measurement`
takes any extra measurement (z, h, H, R) over the full state.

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
:class:`~filterpy.kalman.ExtendedKalmanFilter` (its predict and
its Joseph-form update) and is the reference the fast paths are tested against (1e-9).
"""

from __future__ import annotations

import math
from collections import deque

import numpy as np

from estimator import se2
from estimator.config import EstimatorConfig
from estimator.gate import DistanceGate, GateOutcome, ParityGate
from estimator.kinematics import Geometry
from estimator.methods import Decision, Gate, GateRecord, StepResult
from estimator.noise import FLOOR_COUNT2, PHASE_UNKNOWN_COUNT2, CountNoise
from estimator.params import RobotParams
from estimator.records import N_SENSORS, Frame, PoseSample
from estimator.state import S

try:  # the per-frame kernels (estimator._ekf_kernels); without numba, the numpy path
    from estimator import _ekf_kernels as _kern
except ImportError:  # pragma: no cover - numba missing
    _kern = None

HAVE_NUMBA = _kern is not None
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

    def calibration(self, x: np.ndarray, self_cal: bool) -> tuple[np.ndarray, np.ndarray]:
        """(counts_per_mm (3, 2), orientations_rad (3,)) at the state."""
        if not self_cal:
            return self.k0, self.psi0
        c = x[S.calib].reshape(N_SENSORS, 3)
        return self.k0 * np.exp(c[:, :2]), self.psi0 + c[:, 2]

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
        self._model = _Model(params)
        self._noise = CountNoise(cfg)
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
            c0 = np.zeros(_N_CALIB)
            c0[S.calib_res_offsets()] = cfg.res_prior_std**2
            c0[S.calib_misalign_offsets()] = cfg.misalign_prior_std_rad**2
            p0[S.calib] = c0
        self.P = np.diag(p0)
        proj = observable_projector()
        if self_calibration:
            # Hard constraint: no prior variance, no process noise along the unobservable
            # directions, so the gain never moves them (U^T K = 0, kept by Joseph form).
            self.P[S.calib, S.calib] = proj @ self.P[S.calib, S.calib] @ proj
            w, vecs = np.linalg.eigh(proj)
            v = vecs[:, w > 0.5]  # (9, 7): the observable calibration coordinates
        else:
            v = np.zeros((_N_CALIB, 0))  # calibration held: no calibration coordinates
        p0[S.residual] = 0.0
        self.P[S.residual, S.residual] = np.diag(
            np.full(2 * N_SENSORS, PHASE_UNKNOWN_COUNT2)
        )  # the sub-count phase of each axis at the start: unknown, ~U(0, 1)
        c0_ = S.calib.start
        nr = 2 * N_SENSORS
        self._reduce = np.zeros((c0_ + v.shape[1] + nr, self.n))
        self._reduce[:c0_, :c0_] = np.eye(c0_)
        self._reduce[c0_ : c0_ + v.shape[1], S.calib] = v.T
        self._reduce[c0_ + v.shape[1] :, S.residual] = np.eye(nr)
        self._q_twist = np.array(
            [cfg.accel_psd_mm2_s3, cfg.accel_psd_mm2_s3, cfg.angular_accel_psd_rad2_s3]
        )
        qc = np.zeros(_N_CALIB)
        qc[S.calib_res_offsets()] = cfg.res_walk_per_sqrt_m**2
        qc[S.calib_misalign_offsets()] = cfg.misalign_walk_rad_per_sqrt_m**2
        self._q_calib_per_m = proj @ np.diag(qc) @ proj
        self._tw_idx = np.arange(S.twist.start, S.twist.stop)
        self._rho_idx = np.arange(S.residual.start, S.residual.stop)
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
        self._step_szz = np.zeros((2 * N_SENSORS, 2 * N_SENSORS))
        self._step_n = 0
        self._step_chunk_t0: float | None = None
        self._step_chunks: deque = deque()
        self._step_n_chunks = _STEP_CHUNKS
        self._step_chunk_s = cfg.calib_step_window_s / _STEP_CHUNKS
        self._step_zsum = np.zeros(2 * N_SENSORS)
        self._step_blocks = 0
        self._step_quiet_until = -math.inf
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
        c[kn.C_QV], c[kn.C_QW] = self._q_twist[0], self._q_twist[2]
        c[kn.C_RADIUS] = self._model.mean_radius_mm
        nz = self._noise
        c[kn.C_DIST], c[kn.C_JITTER] = nz.dist, nz.jitter_s or 0.0
        c[kn.C_ASYNC], c[kn.C_INTERVAL] = nz.async_gain or 0.0, nz.interval_s
        c[kn.C_QUANT2], c[kn.C_FLOOR], c[kn.C_SCALE] = nz.quant2, FLOOR_COUNT2, nz.scale
        c[kn.C_STEP_WINDOW] = cfg.calib_step_window_s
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
            np.ascontiguousarray(
                self._gate.directions if self._gate is not None else np.zeros((3, 2)),
                dtype=float,
            ),
            c,
        )
        self._zhat_buf = np.zeros(2 * N_SENSORS)
        self._r_buf = np.zeros(2 * N_SENSORS)
        self._ratios_buf = np.zeros(N_SENSORS)
        self._out_buf = np.zeros(kn.N_OUT)
        self._prev_buf = np.zeros(2 * N_SENSORS)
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
        """Advance by one frame: process, gate, update, pose (see the module docstring)."""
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
        k, psi = self._model.calibration(self.x, self.self_calibration)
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
            cal,
            gk,
            all_present,
            have_prev,
            prev,
            *self._k_args,
            filtered,
            self._slow_ratios,
            self._zhat_buf,
            self._r_buf,
            self._ratios_buf,
            out,
        )
        if code != _kern.ACCEPTED:
            return self._step(frame, z, dt, predicted=True)
        self._prev_zhat_rate = prev
        self.last_nis = float(out[_kern.O_NIS])
        self.last_nis_dof = 2 * N_SENSORS
        steps = self.calibration_steps
        if cal and gk == 1 and all_present:
            self._watch_steps_tail(z, dt)
        if self.calibration_steps != steps:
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
        cfg_cal = self.self_calibration
        x = self.x
        k, psi = model.calibration(x, cfg_cal)
        hv = model.twist_matrix(k, psi)
        tw = x[S.twist]
        if predicted:
            r = self._r_buf.copy()
        else:
            r = self._predict(x, z, dt, k, hv, tw)
            x = self.x
        return self._gate_update(frame, z, dt, k, psi, hv, r)

    def _predict(
        self,
        x: np.ndarray,
        z: np.ndarray,
        dt: float,
        k: np.ndarray,
        hv: np.ndarray,
        tw: np.ndarray,
    ) -> np.ndarray:
        """Step 1 (process) on the numpy or filterpy path; returns the counts' variance R."""
        model = self._model
        cfg_cal = self.self_calibration
        # 1. process: twist random walk, calibration random walk (per metre driven)
        qtw = self._q_twist * dt
        qc = None
        if cfg_cal:
            dist_m = (math.hypot(tw[0], tw[1]) + abs(tw[2]) * model.mean_radius_mm) * dt
            qc = self._q_calib_per_m * (dist_m * 1e-3)
        #    then the count residual integrates the frame's counts: rho += H_v v T
        zhat_rate = hv @ tw
        zhat = zhat_rate * dt
        g = np.zeros((2 * N_SENSORS, S.motion.stop - S.motion.start))
        g[:, : S.twist.stop - S.twist.start] = hv * dt
        if cfg_cal:
            g[:, S.calib.start - S.motion.start :] = model.calib_jacobian(zhat, k)
        dz = None
        if self._prev_zhat_rate is not None:
            dz = (zhat_rate - self._prev_zhat_rate) * dt
        q_rho = self._noise.process_variance(zhat, dz, dt)
        r = self._noise.quantisation_variance(zhat, z, dt)
        if self._kf is None:
            p = self.P
            p[self._tw_idx, self._tw_idx] += qtw
            if qc is not None:
                p[S.calib, S.calib] += qc
            m, rr_ = S.motion, S.residual
            p[rr_] += g @ p[m]
            p[:, rr_] += p[:, m] @ g.T
            p[self._rho_idx, self._rho_idx] += q_rho
            x[rr_] += zhat
        else:
            self._predict_filterpy(qtw, qc, g, q_rho, zhat)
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
        if self._gate is not None:
            b = self._gate.matrix(k, psi, model.signs)
            outcome = self._gate.test(b, y, s, present)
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
            if self._kf is None:
                sinv = _inv(sr)
                self.last_nis = float(yr @ sinv @ yr)
                pc = self.P[:, idx]
                kg = pc @ sinv
                self.x = self.x + kg @ yr
                # Joseph form (I-KH)P(I-KH)^T + KRK^T with H the row selector, expanded
                # to thin products: P - K P_r. - P_.r K^T + K (P_rr + R) K^T (exact for
                # any K; the same matrix as filterpy's, tested to 1e-9).
                kp = kg @ pc.T
                pj = self.P - kp - kp.T + (kg @ sr) @ kg.T
                self.P = 0.5 * (pj + pj.T)
            else:
                self.last_nis = float(yr @ np.linalg.solve(sr, yr))
                hsel = np.zeros((idx.size, self.n))
                hsel[np.arange(idx.size), idx] = 1.0
                kf = self._kf
                kf.x, kf.P = self.x, self.P
                kf.update(
                    yr + hsel @ self.x,
                    lambda _x, h=hsel: h,
                    lambda _x, h=hsel: h @ _x,
                    R=np.diag(rr),
                )
                self.x = kf.x
                self.P = 0.5 * (kf.P + kf.P.T)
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

    def _predict_filterpy(
        self,
        qtw: np.ndarray,
        qc: np.ndarray | None,
        g: np.ndarray,
        q_rho: np.ndarray,
        zhat: np.ndarray,
    ) -> None:
        kf = self._kf
        n = self.n
        q1 = np.zeros((n, n))
        q1[self._tw_idx, self._tw_idx] = qtw
        if qc is not None:
            q1[S.calib, S.calib] = qc
        kf.x, kf.P = self.x, self.P
        kf.F, kf.Q, kf.fx = np.eye(n), q1, None
        kf.predict()
        f = np.eye(n)
        f[S.residual, S.motion] = g
        q2 = np.zeros((n, n))
        q2[self._rho_idx, self._rho_idx] = q_rho
        kf.F, kf.Q = f, q2
        kf.fx = lambda xx: _shift(xx, S.residual, zhat)
        kf.predict()
        self.x, self.P = kf.x, kf.P

    def _joseph_fast(self, h: np.ndarray, r: np.ndarray, y: np.ndarray, k: np.ndarray) -> None:
        self.x = self.x + k @ y
        a = np.eye(self.n) - k @ h
        p = a @ self.P @ a.T + (k * r) @ k.T
        self.P = 0.5 * (p + p.T)

    def _joseph(self, h: np.ndarray, r: np.ndarray, y: np.ndarray, s: np.ndarray) -> None:
        k = self.P @ h.T @ np.linalg.inv(s)
        self.x = self.x + k @ y
        a = np.eye(self.n) - k @ h
        p = a @ self.P @ a.T + k @ r @ k.T
        self.P = 0.5 * (p + p.T)

    def _propagate_pose(self, dt: float) -> None:
        x = self.x
        u = x[S.twist] * dt
        inc = se2.exp(u)
        phi = float(x[S.heading])
        c, s = math.cos(phi), math.sin(phi)
        dx, dy = float(inc[0]), float(inc[1])
        fp = np.array([[1.0, 0.0, -s * dx - c * dy], [0.0, 1.0, c * dx - s * dy], [0.0, 0.0, 1.0]])
        ej = exp_jacobian(u)
        ft = np.empty((3, 3))
        ft[0] = (c * ej[0] - s * ej[1]) * dt
        ft[1] = (s * ej[0] + c * ej[1]) * dt
        ft[2] = ej[2] * dt
        new_pose = np.array([x[0] + c * dx - s * dy, x[1] + s * dx + c * dy, phi + float(inc[2])])
        if self._kf is None:
            p = self.P
            g = fp @ p[S.pose] + ft @ p[S.twist]
            p[S.pose] = g
            col = p[:, S.pose] @ fp.T + p[:, S.twist] @ ft.T
            p[:, S.pose] = col
            self.P = 0.5 * (p + p.T)
            x[S.pose] = new_pose
        else:
            f = np.eye(self.n)
            f[S.pose, S.pose] = fp
            f[S.pose, S.twist] = ft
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
        kk, psi = self._model.calibration(self.x, True)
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
        cfg = self.config
        self._step_chunks.append((self._step_szz.copy(), self._step_blocks))
        self._step_szz[:] = 0.0
        self._step_blocks = 0
        self._step_chunk_t0 = t
        n_win = self._step_n_chunks
        while len(self._step_chunks) > n_win:
            self._step_chunks.popleft()
        if len(self._step_chunks) < n_win or t < self._step_quiet_until:
            return
        g, ks = self._step_maps()
        chunks = np.array([c_[0] for c_ in self._step_chunks])  # (n, 6, 6) block moments
        n_blocks = sum(c_[1] for c_ in self._step_chunks)
        tot = chunks.sum(axis=0)
        q, den, _, _ = _similarities(tot, g, ks)
        # enough motion: on average _STEP_MIN_RATE predicted counts per frame (smaller k)
        kmin = 1.0 / np.max(np.abs(ks).reshape(N_SENSORS, 2), axis=1)
        if np.any(den * kmin**2 < n_blocks * (_STEP_BLOCK * _STEP_MIN_RATE) ** 2):
            return
        dev = np.abs(q - 1.0)
        if dev.max() < _STEP_MIN:
            return  # smaller changes are left to the random walk
        # hypotheses: sensor j stepped by q_j; correct its counts, re-predict the others
        resid = np.full(N_SENSORS, np.inf)
        for j in range(N_SENSORS):
            corr = np.eye(2 * N_SENSORS)
            corr[2 * j : 2 * j + 2, 2 * j : 2 * j + 2] /= q[j].real**2 + q[j].imag**2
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
        if dev[j] < _STEP_NSIGMA * math.sqrt(max(pj.max(), 0.0)):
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
            delta = 0.5 * (
                math.atan2(amat[0, 1], amat[0, 0]) + math.atan2(-amat[1, 0], amat[1, 1])
            )
            dax, day = math.log(ex), math.log(ey)
        else:  # one direction barely excited: the isotropic similarity
            dax = day = math.log1p(rel)
            delta = -ang
        self._declare_step(j + 1, dax, day, delta)
        self._step_quiet_until = t + cfg.calib_step_window_s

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
        self._step_chunks.clear()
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

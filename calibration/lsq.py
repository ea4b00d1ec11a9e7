r"""Least-squares calibration over any set of runs with known ground truth.

Formulation (variable projection, random run effects)
----------------------------------------------------
Unknowns: per sensor :math:`\theta_i = (\ln k_{x,i}, \ln k_{y,i}, \psi_i, x_i, y_i)`
(15; counts per mm as logs, so that relative resolution errors are the natural unit) and,
per run r and sensor i, a scale :math:`g_{r,i}` multiplying both of that sensor's
resolutions over that run (floor height and surface change a mouse's resolution on both
axes together, run by run: without it the run-to-run spread of the thesis's Table II
would be read as information and the standard deviations would be far too small).

Per frame f of a run the body twist is unknown. Given the parameters, it is eliminated by
weighted least squares on the frame's six counts through the estimator's exact count model
(:func:`estimator.kinematics.twist_jacobian`, imported): :math:`\hat\xi_f =
\arg\min \|W_f^{1/2}(z_f - H(\theta, g_r)\,\xi)\|^2` (variable projection). The residuals are

1. the per-frame count residuals :math:`W_f^{1/2}(z_f - H\hat\xi_f)`: three parity-like
   redundancies per frame, which carry the relative geometry (ratios of resolutions,
   relative orientations, positions relative to each other in rotations);
2. per run, the known truth minus the SE(2) path integrated from :math:`\hat\xi_f`:
   translation: along-track distance, cross-track offset (the direction) and the end
   heading (unchanged); rotation: the total angle and the reference point's translation
   summed over the run in the body frame, which must vanish (this *defines* the reference
   point as the point the robot rotated about; summed in the body frame rather than
   integrated in the field frame, because a resolution drifting with the floor height
   within the run would otherwise look like an off-centre rotation); pose: the end pose.
   Each is divided by the quadrature sum of the manifest's truth uncertainty and the
   count noise propagated along the path;
3. :math:`g_{r,i}/\sigma_g` (the run effects are random with spread :math:`\sigma_g`,
   estimated from the data by iterating), and a weak prior towards the starting
   parameters (0.5 in ln k, 20 deg, 100 mm) that only keeps directions the runs do not
   determine where they started; such directions are found and named (below).

Count weights: variance :math:`c_r(\sigma_q^2 + c_d |z|)` (quantisation and distance,
as the estimator's noise model), with :math:`c_r` per run from the residuals (three
degrees of freedom per frame) and inflated by the lag-one autocorrelation of the
residuals, :math:`(1+\rho)/(1-\rho)`, since neighbouring frames share floor and timing
errors. Standard deviations: :math:`(J^\top J)^{-1}` at the optimum, times the residual
variance, marginalised over the run effects.

Gauge freedoms: from the mice alone the global scale, the common orientation and the
reference point are not observable (DESIGN.md). Here the translation runs' known distance
fixes the scale, their known direction in the body frame the common orientation, and the
rotation run fixes the reference point (the point that stays still) and, with the scale,
the radii. The minimum run set that determines all twelve (fifteen) parameters:
translation runs along at least two non-parallel directions (each sensor then sees two
independent directions, giving both of its resolutions and its orientation) plus one
rotation about the reference point (or a pose run that turns with a known end position,
not a whole number of turns). Without a rotation the positions are undetermined; with one
direction of translation each sensor's (k_x, k_y, psi) are tied together.

Undetermined parameters (data information, run effects marginalised, below 1/10 of the
tolerances 0.3 %, 0.1 deg, 0.5 mm squared) are named, held at the start in a last solve,
and returned without std. Solver: MINPACK Levenberg-Marquardt for the linear loss.

Robust loss (``loss="soft_l1"``), against wild frames (random readings, a burst of a
sensor): estimating each run's noise scale from its own residuals inside the fit lets an
outlier merely lower its run's weight, and a median inside the residual function makes trf
diverge. So: (1) two linear passes give a start; (2) a robust pass at the current solution
fixes, per run, the noise scale :math:`c_r` from the MAD of the leverage-standardised count
residuals and the correlation from residuals clipped at 3, and per count an IRLS weight
(soft_l1's :math:`\rho'`), with which each frame's twist is solved; a sensor whose two
counts the other two sensors clearly contradict is isolated in that frame first (as the
estimator's parity gate does: soft_l1 alone cannot, the frame's problem is convex and can
trade a wild sensor for a wrong rotation spread over the good ones); (3) least_squares
(trf) with soft_l1, ``f_scale`` 1 on the residuals normalised by those fixed scales (the
run effects and the prior stay quadratic: a callable loss); (2)-(3) three times, the
scales and weights refreshed only between solves. Standard deviations at the optimum with
the robust weights (Huber's: :math:`(J^\top \mathrm{diag}(\psi') J)^{-1}\,
\sum\psi^2 / (m-n) / \overline{\psi'}`), so an outlier neither tightens nor inflates them.
Deterministic: no random numbers; forward differences with fixed steps.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace

import numpy as np
from scipy.optimize import least_squares
from trimouse.calibration.manifest import Manifest, Run, iter_reports
from trimouse.devices.source_columns import frame_batches
from trimouse.estimator import kinematics
from trimouse.estimator.params import RobotParams
from trimouse.estimator.records import N_SENSORS

PER_SENSOR = ("res_x", "res_y", "psi", "x", "y")
PARAM_NAMES = tuple(f"{n}{i}" for i in range(1, N_SENSORS + 1) for n in PER_SENSOR)
N_MAIN = len(PARAM_NAMES)
# Tolerances the parameters are wanted to (relative res, rad, mm): "undetermined" means the
# runs leave a parameter (or combination) more uncertain than UNDETERMINED_FACTOR of these.
_TOL = np.array([0.003, 0.003, math.radians(0.1), 0.5, 0.5] * N_SENSORS)
UNDETERMINED_FACTOR = 10.0
_PRIOR = np.array([0.5, 0.5, math.radians(20.0), 100.0, 100.0] * N_SENSORS)
_STEP = np.array([1e-6, 1e-6, 1e-6, 1e-5, 1e-5] * N_SENSORS)
_G_STEP = 1e-6
QUANT2 = 0.41**2
DIST_NOISE = 0.005  # count^2 per count covered (estimator default)
DEFAULT_FRAME_S = 0.1


@dataclass
class RunData:
    """One run framed: counts (F, 6) raw, present mask (F, 3)."""

    run: Run
    counts: np.ndarray
    present: np.ndarray
    weights: np.ndarray = field(default_factory=lambda: np.zeros((0, 6)))
    end_std: np.ndarray = field(default_factory=lambda: np.zeros(3))
    center_std: np.ndarray = field(default_factory=lambda: np.zeros(0))
    scale_c: float = 1.0
    rho: float = 0.0
    # robust loss: per-count IRLS weights rho'(r^2) (F, 6), fixed during a solve; the
    # frame's twist is solved with weights * robust (1 for the linear loss)
    robust: np.ndarray = field(default_factory=lambda: np.ones((0, 6)))

    def twist_weights(self) -> np.ndarray:
        return self.weights * self.robust if self.robust.shape == self.weights.shape \
            else self.weights


@dataclass(frozen=True)
class RunResidual:
    name: str
    kind: str
    frames: int
    count_rms: float  # rms count residual (counts)
    end_error: tuple[float, float, float]  # truth - integrated: (x mm, y mm, phi deg)
    scale: tuple[float, float, float]  # exp(g): this run's resolution factor per sensor
    count_residuals: np.ndarray  # (F, 6) raw count residuals, for plots


@dataclass(frozen=True)
class LsqResult:
    params: RobotParams
    names: tuple[str, ...]
    values: np.ndarray  # physical: res mm/count, psi rad, x mm, y mm
    std: np.ndarray  # same units; nan where undetermined
    undetermined: tuple[str, ...]
    combinations: tuple[str, ...]
    warnings: tuple[str, ...]
    runs: tuple[RunResidual, ...]
    sigma_g: float
    cost: float
    nfev: int
    message: str


def frame_run(run: Run, frame_period_s: float) -> RunData:
    """Frame a run's reports; keep the frames where something moved (and two sensors saw)."""
    counts, present = [np.zeros((0, 6))], [np.zeros((0, 3), dtype=bool)]
    for frames in frame_batches(iter_reports(run.file), frame_period_s):
        keep = np.any(frames.counts != 0.0, axis=1) & (frames.present.sum(axis=1) >= 2)
        counts.append(frames.counts[keep])
        present.append(frames.present[keep])
    return RunData(run=run, counts=np.concatenate(counts), present=np.concatenate(present))


# ---------------------------------------------------------------------------------------
# model pieces


def _geometry(u: np.ndarray, base: RobotParams, g: np.ndarray | None = None) -> kinematics.Geometry:
    th = u[:N_MAIN].reshape(N_SENSORS, len(PER_SENSOR))
    k0 = 1.0 / base.resolutions_mm()
    k = k0 * np.exp(th[:, 0:2])
    if g is not None:
        k = k * np.exp(g)[:, None]
    return kinematics.Geometry(
        positions_mm=th[:, 3:5].copy(),
        orientations_rad=th[:, 2].copy(),
        counts_per_mm=k,
        y_signs=base.y_signs(),
    )


def integrate_path(xi: np.ndarray) -> np.ndarray:
    """Poses (F+1, 3) from per-frame increments xi (F, 3) = (v_x T, v_y T, omega T).

    The SE(2) exponential of :mod:`estimator.se2`, vectorised over frames.
    """
    th = xi[:, 2]
    small = np.abs(th) < 1e-6
    ts = np.where(small, 1.0, th)
    a = np.where(small, 1.0 - th**2 / 6.0, np.sin(ts) / ts)
    b = np.where(small, th / 2.0 - th**3 / 24.0, (1.0 - np.cos(ts)) / ts)
    ix = a * xi[:, 0] - b * xi[:, 1]
    iy = b * xi[:, 0] + a * xi[:, 1]
    phi = np.concatenate([[0.0], np.cumsum(th)])
    c, s = np.cos(phi[:-1]), np.sin(phi[:-1])
    x = np.concatenate([[0.0], np.cumsum(c * ix - s * iy)])
    y = np.concatenate([[0.0], np.cumsum(s * ix + c * iy)])
    return np.stack([x, y, phi], axis=1)


def _solve_twists(h: np.ndarray, z: np.ndarray, w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per-frame WLS twists (F, 3) and the information matrices (F, 3, 3)."""
    a = np.einsum("ci,fc,cj->fij", h, w, h)
    a = a + np.eye(3) * (1e-12 * np.trace(a, axis1=1, axis2=2)[:, None, None] + 1e-300)
    b = np.einsum("ci,fc->fi", h, w * z)
    return np.linalg.solve(a, b[:, :, None])[:, :, 0], a


def _run_residual(u: np.ndarray, g: np.ndarray, data: RunData, base: RobotParams) -> np.ndarray:
    geo = _geometry(u, base, g)
    h = kinematics.twist_jacobian(geo)
    xi, _ = _solve_twists(h, data.counts, data.twist_weights())
    count_res = (data.counts - xi @ h.T) * np.sqrt(data.weights)
    path = integrate_path(xi)
    return np.concatenate([count_res.ravel(), _truth_residual(path, xi, data)])


def _truth_residual(path: np.ndarray, xi: np.ndarray, data: RunData) -> np.ndarray:
    run = data.run
    end = path[-1]
    if run.kind == "translation":
        a = math.radians(run.direction_deg or 0.0)
        ux, uy = math.cos(a), math.sin(a)
        along = end[0] * ux + end[1] * uy
        cross = -end[0] * uy + end[1] * ux
        err = np.array([(run.distance_mm or 0.0) - along, -cross, -end[2]])
        return err / data.end_std
    if run.kind == "rotation":
        heading = np.array([math.radians(run.angle_deg or 0.0) - end[2]]) / data.end_std[2]
        return np.concatenate([heading, -xi[:, :2].sum(axis=0) / data.center_std])
    known = run.known_end_pose()
    err = np.array([known[0] - end[0], known[1] - end[1], math.radians(known[2]) - end[2]])
    return err / data.end_std


def _truth_error(path: np.ndarray, run: Run) -> tuple[float, float, float]:
    known = run.known_end_pose()
    end = path[-1]
    return (known[0] - end[0], known[1] - end[1], known[2] - math.degrees(end[2]))


class _Problem:
    """Everything the residual needs, passed to least_squares through ``args``."""

    def __init__(self, runs: list[RunData], base: RobotParams, u0: np.ndarray) -> None:
        self.runs = runs
        self.base = base
        self.u0 = u0
        self.sigma_g = 0.005
        self.prior = _PRIOR.copy()
        self.n = N_MAIN + N_SENSORS * len(runs)

    def g_of(self, u: np.ndarray, r: int) -> np.ndarray:
        start = N_MAIN + N_SENSORS * r
        return u[start : start + N_SENSORS]


def residuals(u: np.ndarray, problem: _Problem) -> np.ndarray:
    """The full residual vector (see the module docstring)."""
    parts = [
        _run_residual(u, problem.g_of(u, r), d, problem.base) for r, d in enumerate(problem.runs)
    ]
    parts.append(u[N_MAIN:] / problem.sigma_g)
    parts.append((u[:N_MAIN] - problem.u0) / problem.prior)
    return np.concatenate(parts)


def jacobian(u: np.ndarray, problem: _Problem) -> np.ndarray:
    """Forward differences, run by run (a run's residuals see only the 15 and its own g)."""
    blocks = []
    for r, d in enumerate(problem.runs):
        g = problem.g_of(u, r)
        f0 = _run_residual(u, g, d, problem.base)
        jb = np.zeros((f0.size, problem.n))
        for j in range(N_MAIN):
            du = u.copy()
            du[j] += _STEP[j]
            jb[:, j] = (_run_residual(du, g, d, problem.base) - f0) / _STEP[j]
        for i in range(N_SENSORS):
            dg = g.copy()
            dg[i] += _G_STEP
            jb[:, N_MAIN + N_SENSORS * r + i] = (
                _run_residual(u, dg, d, problem.base) - f0
            ) / _G_STEP
        blocks.append(jb)
    n_g = problem.n - N_MAIN
    jg = np.zeros((n_g, problem.n))
    jg[:, N_MAIN:] = np.eye(n_g) / problem.sigma_g
    jp = np.zeros((N_MAIN, problem.n))
    jp[:, :N_MAIN] = np.diag(1.0 / problem.prior)
    return np.vstack(blocks + [jg, jp])


# ---------------------------------------------------------------------------------------
# weights


def _set_weights(u: np.ndarray, problem: _Problem, first: bool) -> None:
    """Count weights per run from the current residuals; truth stds with propagated noise."""
    for r, d in enumerate(problem.runs):
        geo = _geometry(u, problem.base, problem.g_of(u, r))
        h = kinematics.twist_jacobian(geo)
        base_var = QUANT2 + DIST_NOISE * np.abs(d.counts)
        present = np.repeat(d.present, 2, axis=1).astype(bool)
        if not first:
            w = present / base_var
            xi, _ = _solve_twists(h, d.counts, w)
            res = (d.counts - xi @ h.T) * np.sqrt(w)
            dof = max(3 * len(d.counts), 1)
            d.scale_c = max(float(np.sum(res**2)) / dof, 1e-3)
            n = res / math.sqrt(d.scale_c)
            if len(n) > 2:
                num = float(np.sum(n[1:] * n[:-1]))
                den = float(np.sum(n * n))
                d.rho = float(np.clip(num / den if den > 0 else 0.0, 0.0, 0.9))
        inflate = d.scale_c * (1.0 + d.rho) / (1.0 - d.rho)
        d.weights = present / (base_var * inflate)
        d.robust = np.ones_like(d.weights)
        xi, info = _solve_twists(h, d.counts, d.weights)
        _set_truth_std(d, xi, info)


def _set_truth_std(d: RunData, xi: np.ndarray, info: np.ndarray) -> None:
    """The truth residuals' stds: the manifest's uncertainty and the propagated count noise."""
    cov = np.linalg.inv(info)
    path = integrate_path(xi)
    phi = path[:-1, 2]
    c, s = np.cos(phi), np.sin(phi)
    rot = np.zeros((len(phi), 3, 3))
    rot[:, 0, 0], rot[:, 0, 1], rot[:, 1, 0], rot[:, 1, 1] = c, -s, s, c
    rot[:, 2, 2] = 1.0
    lever = path[-1, :2] - path[1:, :2]
    rot[:, 0, 2] = -lever[:, 1]
    rot[:, 1, 2] = lever[:, 0]
    prop = np.einsum("fij,fjk,flk->il", rot, cov, rot)
    run = d.run
    if run.kind == "translation":
        dist = run.distance_mm or 0.0
        truth = np.array(
            [
                run.std_value("distance_std_mm"),
                dist * math.radians(run.std_value("direction_std_deg")),
                math.radians(run.std_value("heading_std_deg")),
            ]
        )
        a = math.radians(run.direction_deg or 0.0)
        ur = np.array([[math.cos(a), math.sin(a)], [-math.sin(a), math.cos(a)]])
        pxy = ur @ prop[:2, :2] @ ur.T
        prop_std = np.sqrt([pxy[0, 0], pxy[1, 1], prop[2, 2]])
    elif run.kind == "rotation":
        truth = np.array([0.0, 0.0, math.radians(run.std_value("angle_std_deg"))])
        prop_std = np.sqrt(np.maximum(np.diag(prop), 0.0))
        var_v = 0.5 * float(np.sum(cov[:, 0, 0] + cov[:, 1, 1]))
        d.center_std = np.full(2, math.sqrt(run.std_value("center_std_mm") ** 2 + var_v))
    else:
        std = run.end_pose_std()
        truth = np.array([std[0], std[1], math.radians(std[2])])
        prop_std = np.sqrt(np.maximum(np.diag(prop), 0.0))
    d.end_std = np.sqrt(truth**2 + prop_std**2)
    d.end_std = np.maximum(d.end_std, 1e-9)


# ---------------------------------------------------------------------------------------
# robust loss (soft_l1): scales fixed from a robust pass, IRLS weights in the twist solve

ROBUST_F_SCALE = 1.0  # residuals are in units of their (robustly estimated) noise
_MAD_TO_STD = 1.4826
_IRLS_ITERATIONS = 10
ISOLATE_T = 3.0  # normalised residual beyond which a count is not explained


def _soft_l1_weight(n2: np.ndarray) -> np.ndarray:
    """IRLS weight psi(r)/r of soft_l1 at squared normalised residual ``n2``."""
    return 1.0 / np.sqrt(1.0 + n2 / ROBUST_F_SCALE**2)


def _robust_twists(
    h: np.ndarray, z: np.ndarray, w: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per-frame robust twists: (xi (F, 3), weights (F, 6) of the counts in the twist
    solve, info (F, 3, 3)).

    A wild sensor (both its counts off by tens or hundreds of noise units) is not
    rejected by soft_l1 alone: the frame's soft_l1 problem is convex, and its minimum can
    trade the wild counts for a wrong rotation that spreads them over the good sensors (six
    counts, three unknowns). So, as the estimator's parity gate does, a sensor is first
    isolated where leaving it out explains the frame clearly better: the all-sensor and
    the three leave-one-sensor-out solutions are compared by their truncated quadratic
    cost sum(min(n^2, T^2)) over all six counts (the number of counts the twist explains),
    and a sensor is left out only for a gain of at least T^2 (one count). The twist is then
    the soft_l1 M-estimate (IRLS) on the counts kept; an isolated sensor's counts get
    weight zero in the twist but stay in the residuals, where soft_l1 bounds them.
    """
    t2 = ISOLATE_T**2

    def cost(xi: np.ndarray) -> np.ndarray:
        return np.sum(np.minimum((z - xi @ h.T) ** 2 * w, t2), axis=1)

    xi, _ = _solve_twists(h, z, w)
    best = cost(xi) - t2
    keep = np.ones_like(w)
    for drop in range(N_SENSORS):
        wd = w.copy()
        wd[:, 2 * drop : 2 * drop + 2] = 0.0
        ok = np.count_nonzero(wd, axis=1) >= 4  # two sensors left: one redundancy
        cand, _ = _solve_twists(h, z, wd)
        c = cost(cand)
        better = ok & (c < best)
        xi[better], best[better] = cand[better], c[better]
        keep[better] = 1.0
        keep[better, 2 * drop : 2 * drop + 2] = 0.0
    for _ in range(_IRLS_ITERATIONS + 1):
        wr = keep * _soft_l1_weight((z - xi @ h.T) ** 2 * w)
        xi, info = _solve_twists(h, z, w * wr)
    return xi, wr, info


def _set_robust_weights(u: np.ndarray, problem: _Problem) -> None:
    """Per run: noise scale from the MAD, correlation from clipped residuals, IRLS weights.

    The count residuals are standardised by their leverage (each frame's twist takes
    three of its six degrees of freedom) before the MAD. A wild frame then shows as a
    large residual instead of lowering its run's weight; the scales found here are held
    fixed during the following solve (re-estimating them inside it is what let outliers
    hide, and a median inside the residual is what made trf diverge).
    """
    for r, d in enumerate(problem.runs):
        geo = _geometry(u, problem.base, problem.g_of(u, r))
        h = kinematics.twist_jacobian(geo)
        base_var = QUANT2 + DIST_NOISE * np.abs(d.counts)
        present = np.repeat(d.present, 2, axis=1).astype(bool)
        c = 1.0
        for _ in range(3):
            w = present / (base_var * c)
            xi, wr, info = _robust_twists(h, d.counts, w)
            n = (d.counts - xi @ h.T) * np.sqrt(w)
            hat = np.einsum("ci,fij,cj->fc", h, np.linalg.inv(info), h) * w * wr
            t = n / np.sqrt(np.clip(1.0 - hat, 0.05, 1.0))
            mad = _MAD_TO_STD * float(np.median(np.abs(t[present]))) if present.any() else 1.0
            c *= max(mad, 1e-2) ** 2
        d.scale_c = max(c, 1e-3)
        w = present / (base_var * d.scale_c)
        xi, _, _ = _robust_twists(h, d.counts, w)
        n = np.clip((d.counts - xi @ h.T) * np.sqrt(w), -3.0, 3.0)
        if len(n) > 2:
            num = float(np.sum(n[1:] * n[:-1]))
            den = float(np.sum(n * n))
            d.rho = float(np.clip(num / den if den > 0 else 0.0, 0.0, 0.9))
        inflate = d.scale_c * (1.0 + d.rho) / (1.0 - d.rho)
        d.weights = present / (base_var * inflate)
        xi, d.robust, info = _robust_twists(h, d.counts, d.weights)
        _set_truth_std(d, xi, info)


def _n_data(problem: _Problem) -> int:
    """Length of the data part of the residual vector (counts and truth, all runs)."""
    n = 0
    for d in problem.runs:
        n += d.counts.size + 3  # three truth residuals per run, whatever the kind
    return n


class _RobustLoss:
    """soft_l1 on the data residuals, linear on the run effects and the prior (a callable
    loss for least_squares: rows (rho, rho', rho'') at z = f**2)."""

    def __init__(self, n_data: int) -> None:
        self.n_data = n_data

    def __call__(self, z: np.ndarray) -> np.ndarray:
        out = np.empty((3, z.size))
        zd = z[: self.n_data]
        t = 1.0 + zd
        out[0, : self.n_data] = 2.0 * (np.sqrt(t) - 1.0)
        out[1, : self.n_data] = t**-0.5
        out[2, : self.n_data] = -0.5 * t**-1.5
        out[0, self.n_data :] = z[self.n_data :]
        out[1, self.n_data :] = 1.0
        out[2, self.n_data :] = 0.0
        return out


def _robust_effective(u: np.ndarray, problem: _Problem) -> tuple[np.ndarray, np.ndarray]:
    """Jacobian and residuals whose plain formulas give the M-estimator's covariance.

    Huber's: cov = (J' diag(psi') J)^-1 * sum(psi^2) / (m - n) / mean(psi'), psi the
    soft_l1 influence of each data residual (identity for run effects and prior), at the
    optimum with the robust weights: an outlier contributes at most f_scale.
    """
    fun = residuals(u, problem)
    jac = jacobian(u, problem)
    k = _n_data(problem)
    psi = fun.copy()
    dpsi = np.ones_like(fun)
    t = 1.0 + fun[:k] ** 2
    psi[:k] = fun[:k] / np.sqrt(t)
    dpsi[:k] = t**-1.5
    return jac * np.sqrt(dpsi)[:, None], psi / math.sqrt(float(np.mean(dpsi)))


# ---------------------------------------------------------------------------------------
# the calibrator


def _u_from_params(params: RobotParams) -> np.ndarray:
    out = []
    for s in params.sensors:
        out += [0.0, 0.0, s.orientation_rad, s.x_mm, s.y_mm]
    return np.array(out, dtype=float)


def _physical(u: np.ndarray, base: RobotParams) -> np.ndarray:
    th = u[:N_MAIN].reshape(N_SENSORS, len(PER_SENSOR)).copy()
    res = base.resolutions_mm() * np.exp(-th[:, 0:2])
    th[:, 0:2] = res
    return th.ravel()


def calibrate_lsq(
    manifest: Manifest,
    *,
    loss: str = "linear",
    frame_period_s: float | None = None,
    progress: Callable[[str], None] | None = None,
    runs_data: Sequence[RunData] | None = None,
    start: RobotParams | None = None,
    tr_solver: str = "exact",
) -> LsqResult:
    """Calibrate from the manifest's runs (see the module docstring for the formulation)."""
    say = progress or (lambda _msg: None)
    base = start or manifest.params
    period = frame_period_s or max(base.estimator.frame_period_s, DEFAULT_FRAME_S)
    if runs_data is None:
        data = []
        for k, run in enumerate(manifest.runs, 1):
            say(f"framing run {k}/{len(manifest.runs)}: {run.name}")
            data.append(frame_run(run, period))
    else:
        data = [replace(d) for d in runs_data]
    data = [d for d in data if len(d.counts) > 0]
    u0 = _u_from_params(base)
    problem = _Problem(data, base, u0)
    u = np.concatenate([u0, np.zeros(problem.n - N_MAIN)])
    if loss not in ("linear", "soft_l1"):
        raise ValueError(f"unknown loss {loss!r}: linear or soft_l1")
    robust = loss != "linear"
    n_linear = 2 if robust else 4
    n_stages = n_linear + (3 if robust else 0)
    result = None
    for stage in range(n_stages):
        if stage < n_linear:
            # linear loss; the per-run scales from the residuals (robust: only the start)
            _set_weights(u, problem, first=stage == 0)
            say(f"least squares, pass {stage + 1}/{n_stages} ({problem.n} unknowns, "
                f"{len(data)} runs)")
            result = _solve(u, problem, robust=False, tr_solver=tr_solver)
        else:
            # soft_l1: scales and IRLS weights from a robust pass at the current solution,
            # held fixed during the solve (they are refreshed between passes only)
            _set_robust_weights(u, problem)
            say(f"robust least squares (soft_l1), pass {stage + 1}/{n_stages}")
            result = _solve(u, problem, robust=True, tr_solver=tr_solver)
        u = result.x
        if stage >= 1:  # re-estimate the spread of the run effects (EM-like)
            jac, fun = _effective(u, result, problem, robust and stage >= n_linear)
            cov_full = _covariance(jac, fun, problem.n)
            g = u[N_MAIN:]
            var_g = np.diag(cov_full)[N_MAIN:]
            problem.sigma_g = float(np.clip(math.sqrt(np.mean(g**2 + var_g)), 1e-4, 0.05))
    assert result is not None
    jac, fun = _effective(u, result, problem, robust)
    weak = _undetermined(jac, fun, problem)[0]
    if weak:
        # Hold what the runs do not determine at the starting value (a tight prior) and
        # solve once more for the rest, so that no wandering number is returned.
        say("holding undetermined parameters at the start: " + ", ".join(weak))
        for name in weak:
            j = PARAM_NAMES.index(name)
            problem.prior[j] = _PRIOR[j] * 1e-9
            u[j] = u0[j]
        if robust:
            _set_robust_weights(u, problem)
        result = _solve(u, problem, robust=robust, tr_solver=tr_solver)
        u = result.x
    jac, fun = _effective(u, result, problem, robust)
    return _finish(u, result, jac, fun, problem, base, loss)


def _solve(u: np.ndarray, problem: _Problem, *, robust: bool, tr_solver: str) -> object:
    if not robust:
        # MINPACK's Levenberg-Marquardt (QR) is much cheaper than trf's SVD per step on
        # these tall Jacobians.
        return least_squares(
            residuals, u, jac=jacobian, args=(problem,), method="lm", x_scale="jac",
            xtol=1e-12, ftol=1e-12, gtol=1e-10, max_nfev=50,
        )
    return least_squares(
        residuals, u, jac=jacobian, args=(problem,),
        loss=_RobustLoss(_n_data(problem)), f_scale=ROBUST_F_SCALE,
        method="trf", x_scale="jac", tr_solver=tr_solver,
        xtol=1e-10, ftol=1e-10, gtol=1e-8, max_nfev=30,
    )


def _effective(
    u: np.ndarray, result: object, problem: _Problem, robust: bool
) -> tuple[np.ndarray, np.ndarray]:
    """(Jacobian, residuals) for the covariance and the undetermined test."""
    if robust:
        return _robust_effective(u, problem)
    return result.jac, result.fun  # type: ignore[attr-defined]


def _covariance(jac: np.ndarray, fun: np.ndarray, n: int) -> np.ndarray:
    m = len(fun)
    dof = max(m - n, 1)
    s2 = float(np.sum(fun**2)) / dof
    ev, vecs = np.linalg.eigh(jac.T @ jac)
    tiny = ev <= ev[-1] * 1e-26
    inv = np.where(tiny, 0.0, 1.0 / np.where(tiny, 1.0, ev))
    return (vecs * inv) @ vecs.T * max(s2, 1e-12)


def _describe(vec: np.ndarray) -> str:
    """A null-space direction in tolerance units, as a readable combination."""
    v = vec / np.max(np.abs(vec))
    terms = []
    for j in np.argsort(-np.abs(v)):
        if abs(v[j]) < 0.25:
            break
        terms.append(f"{v[j]:+.2f}*{PARAM_NAMES[j]}")
    return " ".join(terms)


def _undetermined(
    jac: np.ndarray, fun: np.ndarray, problem: _Problem
) -> tuple[list[str], np.ndarray, list[int]]:
    """Parameters and directions the data leave more uncertain than 10x the tolerances.

    Uses the data's information alone (not the weak prior), the run effects
    marginalised (Schur complement), in units of the tolerances.
    """
    jd = jac[:-N_MAIN]
    m = len(fun)
    s2 = max(float(np.sum(fun**2)) / max(m - problem.n, 1), 1e-12)
    info = jd.T @ jd / s2
    a = info[:N_MAIN, :N_MAIN]
    b = info[:N_MAIN, N_MAIN:]
    c = info[N_MAIN:, N_MAIN:]
    schur = a - b @ np.linalg.solve(c, b.T) if c.size else a
    scaled = schur * np.outer(_TOL, _TOL)
    evals, evecs = np.linalg.eigh(0.5 * (scaled + scaled.T))
    limit = 1.0 / UNDETERMINED_FACTOR**2  # std > factor * tolerance
    weak = [k for k in range(N_MAIN) if evals[k] < limit]
    undetermined = []
    if weak:
        space = evecs[:, weak]
        undetermined = [PARAM_NAMES[j] for j in range(N_MAIN) if np.linalg.norm(space[j]) > 0.3]
    return undetermined, evecs, weak


def _finish(
    u: np.ndarray,
    result: object,
    jac: np.ndarray,
    fun: np.ndarray,
    problem: _Problem,
    base: RobotParams,
    loss: str,
) -> LsqResult:
    cov = _covariance(jac, fun, problem.n)[:N_MAIN, :N_MAIN]
    undetermined, evecs, weak = _undetermined(jac, fun, problem)
    combos = tuple(_describe(evecs[:, k]) for k in weak)
    values = _physical(u, base)
    std = np.sqrt(np.maximum(np.diag(cov), 0.0))
    # resolution std: r = r0 exp(-l) -> sigma_r = r sigma_l
    for i in range(N_SENSORS):
        for a_ in (0, 1):
            j = len(PER_SENSOR) * i + a_
            std[j] = values[j] * std[j]
    std = np.where([n in undetermined for n in PARAM_NAMES], np.nan, std)
    warnings = []
    if undetermined:
        warnings.append(
            "WARNING: the runs leave undetermined (kept at the starting value, no std): "
            + ", ".join(undetermined)
        )
        for text in combos:
            warnings.append(f"WARNING: undetermined combination: {text}")
        warnings.append("WARNING: " + MINIMUM_RUN_SET)
    kinds = {r.run.kind for r in problem.runs}
    if "rotation" not in kinds and "pose" not in kinds:
        warnings.append(
            "WARNING: no rotation run: the reference point and the sensor positions are "
            "not determined"
        )
    params = _to_params(values, std, base, undetermined)
    runs = []
    for r, d in enumerate(problem.runs):
        g = problem.g_of(u, r)
        geo = _geometry(u, base, g)
        h = kinematics.twist_jacobian(geo)
        xi, _ = _solve_twists(h, d.counts, d.twist_weights())
        res = d.counts - xi @ h.T
        path = integrate_path(xi)
        runs.append(
            RunResidual(
                name=d.run.name,
                kind=d.run.kind,
                frames=len(d.counts),
                count_rms=float(np.sqrt(np.mean(res**2))) if res.size else 0.0,
                end_error=_truth_error(path, d.run),
                scale=tuple(float(v) for v in np.exp(g)),  # type: ignore[arg-type]
                count_residuals=res,
            )
        )
    return LsqResult(
        params=params,
        names=PARAM_NAMES,
        values=values,
        std=std,
        undetermined=tuple(undetermined),
        combinations=combos,
        warnings=tuple(warnings),
        runs=tuple(runs),
        sigma_g=problem.sigma_g,
        cost=float(result.cost),  # type: ignore[attr-defined]
        nfev=int(result.nfev),  # type: ignore[attr-defined]
        message=f"{result.message} (loss {loss})",  # type: ignore[attr-defined]
    )


MINIMUM_RUN_SET = (
    "minimum run set for all parameters: translations along two non-parallel body "
    "directions (e.g. direction_deg 0 and 120) with known distance, plus one rotation "
    "about the reference point (or a pose run that turns, ending at a known position)"
)


def _to_params(
    values: np.ndarray, std: np.ndarray, base: RobotParams, undetermined: Sequence[str]
) -> RobotParams:
    sensors = []
    for i, s in enumerate(base.sensors):
        v = values[5 * i : 5 * i + 5]
        e = std[5 * i : 5 * i + 5]

        def _s(x: float) -> float | None:
            return None if not np.isfinite(x) else float(x)

        sensors.append(
            replace(
                s,
                res_x_mm=float(v[0]),
                res_y_mm=float(v[1]),
                orientation_rad=float(v[2]),
                x_mm=float(v[3]),
                y_mm=float(v[4]),
                res_x_mm_std=_s(e[0]),
                res_y_mm_std=_s(e[1]),
                orientation_rad_std=_s(e[2]),
                x_mm_std=_s(e[3]),
                y_mm_std=_s(e[4]),
            )
        )
    return replace(base, sensors=tuple(sensors), name=f"{base.name or 'robot'}-calibrated")  # type: ignore[arg-type]


def param_vector(params: RobotParams) -> np.ndarray:
    """The 15 physical values (res_x, res_y, psi, x, y per sensor) of ``params``."""
    out = []
    for s in params.sensors:
        out += [s.res_x_mm, s.res_y_mm, s.orientation_rad, s.x_mm, s.y_mm]
    return np.array(out, dtype=float)

"""The families of drives the accuracy benchmark measures, and one drive's scoring.

A family is a kind of driving (a scenario of :mod:`devices.simulator`, whose drive
families live in :mod:`devices.simulator.drives`), a floor, the mice, the frame period and
what the estimator is given (the true parameters, or the nominal ones the true robot was drawn
from). Each drive is seeded; :func:`score_drive` simulates one, frames it and replays it
through every method, and returns only numbers (no frames cross a process boundary).

The estimator's defaults are chosen on the ``agile`` family (flat floor, three 1 kHz mice,
8 ms frames) and held unchanged on every other. Floors are part of what the estimator is
told, as a user calibrating on a new floor would: the carpet, tiles and smooth families
give the simulated floor's texture noise and ripple (:data:`CARPET_FLOOR`,
:data:`TILES_FLOOR`, :data:`SMOOTH_FLOOR`: none of either);
every other family runs on the defaults, which are the simulated flat floor's
(``agile-tiles-untold`` shows the tiles drives on them).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np
from scipy.stats import chi2
from trimouse.devices.framer import frames_from_items
from trimouse.devices.simulator import SimConfig, SimulationResult, simulate
from trimouse.estimator.factory import default_gate, make_estimator
from trimouse.estimator.method_types import Decision, Method
from trimouse.estimator.params import NOMINAL_ORIENTATION_STD_RAD, NOMINAL_RES_STD_FRAC, RobotParams
from trimouse.estimator.records import Frame

METHODS = (Method.THESIS, Method.LSQ, Method.EKF)
NIS_EVERY = 25  # frames between NIS samples, so that they are nearly independent
# The simulated carpet as the [estimator] table describes a floor (devices.simulator.SURFACES)
CARPET_FLOOR = {
    "distance_noise_mm_per_sqrt_m": 5.0,
    "scale_ripple_rms": 0.03,
    "scale_ripple_length_mm": 300.0,
}
SMOOTH_FLOOR = {"distance_noise_mm_per_sqrt_m": 0.0, "scale_ripple_rms": 0.0}
TILES_FLOOR = {
    "distance_noise_mm_per_sqrt_m": 0.0,
    "scale_ripple_rms": 0.001,
    "scale_ripple_length_mm": 100.0,
}


@dataclass(frozen=True)
class Family:
    """One kind of drive: scenario names (one per drive, cycled), floor, mice, frames."""

    name: str
    scenarios: tuple[str, ...]
    surface: str = "flat"
    rates_hz: tuple[float, float, float] = (1000.0, 1000.0, 1000.0)
    frame_period_s: float = 0.008
    nominal_params: bool = False  # give the estimator the nominal, not the true, robot
    floor: dict = field(default_factory=dict)  # [estimator] keys describing the floor
    umbmark: bool = False  # cw and ccw squares: E_max applies
    exact_positions: bool = False  # the sensors sit where the parameters say (axes still off)
    mice_round_down: bool = False  # the mice round down, the estimator not told
    description: str = ""

    def scenario(self, seed: int) -> str:
        return self.scenarios[seed % len(self.scenarios)]


_UMB = ("umbmark-cw", "umbmark-ccw")
FAMILIES: dict[str, Family] = {
    f.name: f
    for f in (
        Family("agile", ("agile",),
               description="agile random drives, 120 s (the defaults are chosen here)"),
        Family("umbmark-flat", _UMB, umbmark=True, description="UMBmark 4 m squares, flat"),
        Family("umbmark-carpet", _UMB, surface="carpet", floor=CARPET_FLOOR, umbmark=True,
               description="UMBmark on carpet, true parameters"),
        Family("umbmark-carpet-nominal", _UMB, surface="carpet", floor=CARPET_FLOOR,
               umbmark=True, nominal_params=True,
               description="UMBmark on carpet, nominal parameters (resolutions off by up to 12 %)"),
        Family("umbmark-flat-nominal", _UMB, umbmark=True, nominal_params=True,
               description="UMBmark flat, nominal parameters"),
        Family("umbmark-flat-nominal-exact-positions", _UMB, umbmark=True, nominal_params=True,
               exact_positions=True,
               description="the same, the sensors mounted exactly at their nominal positions "
                           "(a diagnosis: what the mice cannot tell from a radius error)"),
        Family("agile-nominal", ("agile",), nominal_params=True,
               description="agile drives, nominal parameters: self-calibration from the start"),
        Family("long", ("long",), description="600 s agile drives with stops"),
        Family("stop-and-go", ("stop-and-go",), description="60 s, 1.5-3 m/s^2, 5-15 rad/s^2"),
        Family("holonomic", ("holonomic",), description="60 s translation-only squares"),
        Family("mixed-rates", ("agile",), rates_hz=(125.0, 500.0, 1000.0),
               description="agile drives, 125/500/1000 Hz mice"),
        Family("125hz", ("agile",), rates_hz=(125.0, 125.0, 125.0),
               description="agile drives, 125 Hz mice, 8 ms frames"),
        Family("agile-1ms", ("agile",), frame_period_s=0.001,
               description="agile drives, 1 kHz mice, 1 ms frames"),
        Family("agile-tiles", ("agile",), surface="tiles", floor=TILES_FLOOR,
               description="agile drives on a floor with a 0.1 %/100 mm ripple, no texture"),
        Family("agile-smooth", ("agile",), surface="smooth", floor=SMOOTH_FLOOR,
               description="agile drives on a floor with neither ripple nor texture: the "
                           "mice's own errors alone"),
        Family("agile-tiles-untold", ("agile",), surface="tiles",
               description="the same, the estimator not told the floor (flat defaults)"),
        Family("agile-smooth-round-down", ("agile",), surface="smooth", floor=SMOOTH_FLOOR,
               mice_round_down=True,
               description="agile-smooth with mice that round down, the estimator not told "
                           "(its default: toward zero)"),
    )
}


@dataclass(frozen=True)
class MethodScore:
    """One method on one drive."""

    ate_mm: float
    end_error_mm: float
    end_heading_error_deg: float
    return_error_mm: tuple[float, float]  # end position minus true end (UMBmark's r)
    nees: float  # final pose NEES, chi2(3) under a consistent filter
    parity_sum: float  # sum of the decimated parity statistics (chi2, 3 dof each) ...
    parity_dof: int  # ... and of their degrees of freedom
    nis_sum: float  # sum of the decimated full innovation NIS (6 dof, motion prior too) ...
    nis_dof: int  # ... and of their degrees of freedom
    alarms: int  # frames the gate did not accept (isolated or coasted)
    tested: int  # frames the gate tested (moving)


@dataclass(frozen=True)
class DriveScore:
    family: str
    seed: int
    scenario: str
    duration_s: float
    methods: dict[str, MethodScore]


def _ate_mm(traj: np.ndarray, truth: np.ndarray) -> float:
    t = truth[:, 0]
    ex = np.interp(t, traj[:, 0], traj[:, 1]) - truth[:, 1]
    ey = np.interp(t, traj[:, 0], traj[:, 2]) - truth[:, 2]
    return float(np.sqrt(np.mean(ex**2 + ey**2)))


def nominal_given(result: SimulationResult) -> RobotParams:
    """The nominal parameters as ``trimouse params nominal`` writes them: with their std."""
    out = result.nominal_params
    for i, s in enumerate(out.sensors):
        std = s.res_x_mm * NOMINAL_RES_STD_FRAC
        out = out.with_sensor(i + 1, res_x_mm_std=std, res_y_mm_std=std,
                              orientation_rad_std=NOMINAL_ORIENTATION_STD_RAD)
    return out


def drive_config(family: Family) -> SimConfig:
    config = SimConfig.for_surface(family.surface).with_rates(family.rates_hz)
    if family.exact_positions:
        config = replace(config, mount=replace(config.mount, radius_std_mm=0.0, delta_std_rad=0.0))
    if family.mice_round_down:
        config = config.with_mice(rounds_down=True)
    return config


def simulate_drive(
    family: Family, seed: int, settings: dict | None = None, config: SimConfig | None = None
) -> tuple[SimulationResult, RobotParams, list[Frame]]:
    """One seeded drive of the family (on ``config``, default :func:`drive_config`): the
    simulation, the parameters the estimators are given (the family's floor and frame
    period, then ``settings`` over them) and its frames."""
    result = simulate(family.scenario(seed), config or drive_config(family), seed)
    given = nominal_given(result) if family.nominal_params else result.true_params
    estimator = replace(result.config.nominal.estimator, frame_period_s=family.frame_period_s,
                        **{**family.floor, **(settings or {})})
    frames = list(frames_from_items(result.reports, family.frame_period_s,
                                    result.source().report_interval_s))
    return result, replace(given, estimator=estimator), frames


def score_drive(family_name: str, seed: int, settings: tuple = ()) -> DriveScore:
    """Simulate, frame and replay one seeded drive of the family through every method;
    ``settings``: (key, value) pairs of the [estimator] table over the family's own."""
    return score_family_drive(FAMILIES[family_name], seed, settings)


def score_family_drive(family: Family, seed: int, settings: tuple = (),
                       methods: tuple[Method, ...] = METHODS) -> DriveScore:
    """:func:`score_drive` for a family outside :data:`FAMILIES` (a variant of one), and
    for some of the methods."""
    scenario = family.scenario(seed)
    result, params, frames = simulate_drive(family, seed, dict(settings))
    truth = result.truth_array()
    final = result.final_pose
    scores = {}
    for method in methods:
        scores[method.value] = _score_method(method, params, frames, truth, final)
    return DriveScore(family.name, seed, scenario, result.duration_s, scores)


def _score_method(method: Method, params, frames, truth: np.ndarray,
                  final: np.ndarray) -> MethodScore:
    est = make_estimator(method, params, gate=default_gate(method))
    traj = np.empty((len(frames), 4))
    nis_sum, nis_dof, par_sum, par_dof, alarms, tested = 0.0, 0, 0.0, 0, 0, 0
    parity = method is not Method.THESIS  # the distance rule's statistic is mm, not chi2
    pose = None
    for k, f in enumerate(frames):
        res = est.update(f)
        pose = res.pose
        traj[k] = (pose.t_s, pose.x_mm, pose.y_mm, pose.phi_rad)
        rec = res.gate
        if rec is None or rec.decision is Decision.IDLE:
            continue
        tested += 1
        alarms += rec.decision is not Decision.ACCEPT
        if k % NIS_EVERY or not bool(np.all(f.present)):
            continue
        if parity and math.isfinite(rec.statistic):
            par_sum += rec.statistic
            par_dof += 3
        if method is Method.EKF and rec.decision is Decision.ACCEPT and est.last_nis_dof:
            nis_sum += est.last_nis
            nis_dof += est.last_nis_dof
    err = np.array([pose.x_mm, pose.y_mm, pose.phi_rad]) - final
    cov = pose.covariance
    nees = float("nan")
    if cov is not None and np.all(np.isfinite(cov)) and np.linalg.det(cov) > 0.0:
        nees = float(err @ np.linalg.solve(cov, err))
    return MethodScore(
        ate_mm=_ate_mm(traj, truth),
        end_error_mm=float(math.hypot(err[0], err[1])),
        end_heading_error_deg=float(math.degrees(err[2])),
        return_error_mm=(float(err[0]), float(err[1])),
        nees=nees, parity_sum=par_sum, parity_dof=par_dof, nis_sum=nis_sum, nis_dof=nis_dof,
        alarms=alarms, tested=tested,
    )


def e_max_mm(scores: list[DriveScore], method: str) -> float:
    """Borenstein's E_max: the larger distance of the cw and ccw runs' mean return error."""
    cw = [s.methods[method].return_error_mm for s in scores if s.scenario.endswith("-cw")]
    ccw = [s.methods[method].return_error_mm for s in scores if s.scenario.endswith("-ccw")]
    if not cw or not ccw:
        return float("nan")
    return float(max(np.linalg.norm(np.mean(cw, axis=0)), np.linalg.norm(np.mean(ccw, axis=0))))


def nees_bounds(n_drives: int, dof: int = 3, level: float = 0.95) -> tuple[float, float]:
    """Two-sided bounds of the mean NEES of n independent chi2(dof) samples."""
    lo, hi = chi2.ppf([(1 - level) / 2, (1 + level) / 2], dof * n_drives) / n_drives
    return float(lo), float(hi)


def nis_bounds(total_dof: int, level: float = 0.95) -> tuple[float, float]:
    """Two-sided bounds of the NIS per degree of freedom, summed over samples of total_dof."""
    lo, hi = chi2.ppf([(1 - level) / 2, (1 + level) / 2], max(total_dof, 1)) / max(total_dof, 1)
    return float(lo), float(hi)

r"""The simulated world: a three-mouse robot driven along a known path, seeded and deterministic.

This module is the *truth model*, not the filter model. It never calls
:mod:`estimator.kinematics`: the robot's rigid motion is integrated on a fine time grid,
each sensor point is placed in the field frame at every fine step, and each sensor's
displacement in its own (rotating) frame is accumulated from those fine steps. A bug in
the estimator's count model therefore cannot make the tests agree with themselves.

Symbols and conventions (DESIGN.md):
    F field frame; C body frame (origin at the reference point, y towards sensor 1)
    pose (x, y, phi) of C in F, mm and rad, phi CCW positive, not wrapped
    body twist (v_x, v_y, omega), mm/s and rad/s
    sensor i: position p_i in C, x axis at psi_i in C, resolutions r_x, r_y (mm/count)
    raw counts (as evdev gives them): (d_x / r_x, s_i d_y / r_y), s_i = -1 when flip_y

Pipeline of :func:`simulate`:

1. **Motion** (:mod:`devices.motion`). A :class:`Scenario` is a sequence of moves
   (translation, spin, arc; trapezoidal profiles under speed and acceleration limits) or
   of twist segments (ramps of the body twist under acceleration limits, then holds: the
   drive families of :mod:`devices.drives`). On the fine grid ``t_k = k dt`` (``dt`` =
   ``SimConfig.fine_step_s``, default 0.1 ms) each step's motion is the exact integral of
   the twist, so a 1000 mm run is exactly 1000 mm.
2. **Rigid motion.** The pose is integrated step by step with the SE(2) exponential of
   the step's twist (written out here, not imported). Sensor i's field position is
   :math:`P_i(t_k) = t(t_k) + R(\phi_k) p_i`; its displacement in its own frame over step k
   is the chord :math:`R(-(\bar\phi_k + \psi_i))\,(P_i(t_{k+1}) - P_i(t_k))` with
   :math:`\bar\phi_k` the step's mid heading (relative error :math:`(\omega\,dt)^2/24`,
   about 1e-9 at 90 deg/s and 0.1 ms).
3. **What the sensor sees** (each model off in :meth:`SimConfig.perfect`): true parameters
   drawn off the nominal ones (:class:`MountErrors`, :class:`Surface`); the resolution
   modulated by floor height, an Ornstein-Uhlenbeck process in the sensor's own travelled
   distance; noise as a random walk whose variance grows with distance; random readings
   above the sensor's maximum speed and in fault bursts; zero motion during lift-off and
   while unplugged; a step change of a resolution at a given time.
4. **Polling.** Each mouse is polled on its own clock (:class:`MouseConfig`: rate, phase,
   clipped gaussian jitter, USB latency, and the firmware's sensor read some way before
   the poll the report is stamped with). At each poll the sensor's accumulated count-space
   motion since its last report is split into the integer part (sent, saturated to
   ``count_limit``) and the fraction (kept), as a real sensor does; a poll with nothing to
   send produces no report.

The result (:class:`SimulationResult`) carries the reports, the true trajectory, the true
and nominal parameters, and per sensor the true travel, the sensor's own noisy count-space
travel, every poll and every fault interval, so that tests and benchmarks can score
against them.

Surface figures (:data:`SURFACES`) and where they come from:

``flat``
    per-axis resolution spread 1.5 % (1 sigma) off nominal; floor-height modulation 0.2 %
    with 500 mm correlation (a rigid mount over a flat floor: about 0.07 mm of height
    change at the thesis's ~3 %/mm of Fig. 5 / section 9); distance noise 0.5 mm per
    sqrt(m) per axis; random readings above 1016 mm/s (ADNS-3080 datasheet maximum speed,
    thesis section 4). The height modulation dominates the thesis method's UMBmark error:
    with the true parameters its return-position error is 50-230 mm per run (the thesis's
    flat E_max is 121.79 mm); 0.5 % gave 100-600 mm, too harsh for a flat floor.
``carpet``
    per-axis resolution spread 3.3 % (1 sigma: the standard deviation of the six mean
    resolutions of the thesis's Table II, 0.0280 to 0.0308 mm/count), clipped at 12 % (the
    largest spread the thesis reports, section 8); floor-height modulation 3 % (thesis
    section 9: a 1 mm spread of height on carpet gives about 3 % of resolution) with 300 mm
    correlation (so that the mean resolution of a 1000 mm calibration run varies run to run
    by about 2 %, the size of most of Table II's spreads); distance noise 5 mm per sqrt(m)
    per axis (hairy surface, wrong images "every time", section 9); random readings above
    1016 mm/s (the thesis saw random readings at 2 m/s on carpet). With the true
    parameters the thesis method's UMBmark return error is 0.5-2.9 m per run (the thesis's
    carpet E_max was 2889 mm).
``tiles``
    a hard smooth floor: the resolution spread of ``flat``, a floor-height ripple of 0.1 %
    over only 100 mm, and no texture noise (the short ripple a second, independent
    simulator of this system used; the estimator's defaults are not chosen on it).
``perfect``
    nothing: true parameters equal to nominal, no modulation, no noise, no speed limit.

Mounting errors (:data:`MOUNT_TYPICAL`, surface-independent): radius 0.5 mm, position
angle delta 0.001 rad (Table II's deltas are 0.0004 to 0.0015 rad), axis orientation
0.005 rad (a sensor glued by hand), all 1 sigma.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field, replace
from enum import Enum

import numpy as np
from trimouse.devices.drives import DRIVES
from trimouse.devices.motion import (
    MotionConfig,
    MotionPlan,
    Scenario,
    TwistPlan,
    arc,
    plan_motion,
    spin,
    translate,
)
from trimouse.devices.source import SourceBase
from trimouse.estimator.params import (
    RobotParams,
    ThesisSensor,
    ThesisView,
    from_thesis_view,
    nominal,
    to_thesis_view,
)
from trimouse.estimator.records import N_SENSORS, PoseSample, Report, SensorStatus, SourceItem

# ----------------------------------------------------------------------------------------
# Configuration: mice, surfaces, mounting, faults
# ----------------------------------------------------------------------------------------


@dataclass(frozen=True)
class MouseConfig:
    """How one mouse is polled.

    rate_hz: polls per second (125, 500, 1000 ...). phase_s: time of the first poll in
    [0, 1/rate); None draws it from the seed. jitter_s: standard deviation of each poll's
    gaussian jitter, clipped at ``jitter_clip_s`` (None: min(3 sigma, a quarter period)).
    usb_latency_s: constant delay from poll to report timestamp. count_limit: the largest
    count per axis in one report (32767 for 16-bit reports, 127 for 8-bit HID mice).
    saturation_carry: True keeps the excess of a saturated report for the next one; False
    (a sensor register overflowing) loses it, counted in ``SensorTruth.lost_counts``.
    sample_lead_max_s: the mouse's firmware reads its sensor at an instant uniform in
    this long before the poll, unsynchronised, while the report is stamped at the poll:
    each report's motion is misplaced by up to this much (0.1 ms rms about its mean at
    the default; at most a quarter period is used), which the estimator's
    ``report_jitter_s`` stands for. 0 samples at the poll (a kinder mouse than most).
    unplug_notice_s: an unplugged mouse's reports stop at once, but the host learns of
    it (ENODEV) only when the USB core sees the port change: a few ms on a root port, up
    to the hub's status interval (256 ms) behind a hub; measured on the QEMU rig, 85 ms
    from the last report. Meanwhile the mouse is silent while the others move.
    """

    rate_hz: float = 1000.0
    phase_s: float | None = None
    jitter_s: float = 50e-6
    jitter_clip_s: float | None = None
    usb_latency_s: float = 0.0
    count_limit: int = 32767
    saturation_carry: bool = False
    sample_lead_max_s: float = 0.35e-3
    unplug_notice_s: float = 0.03

    @property
    def period_s(self) -> float:
        return 1.0 / self.rate_hz


@dataclass(frozen=True)
class MountErrors:
    """Spread (1 sigma) of the true geometry about the nominal: radius (mm), position angle
    delta (rad, the thesis's), and the axis orientation beyond the thesis model (rad)."""

    radius_std_mm: float = 0.0
    delta_std_rad: float = 0.0
    axis_std_rad: float = 0.0


MOUNT_TYPICAL = MountErrors(radius_std_mm=0.5, delta_std_rad=0.001, axis_std_rad=0.005)


@dataclass(frozen=True)
class Surface:
    """Figures of one floor (see the module docstring for their sources).

    res_std_frac: per-axis spread of the true resolution about nominal (1 sigma), clipped at
    ``res_clip_frac``. height_std_frac / height_corr_mm: stationary standard deviation and
    correlation length (in the sensor's own travelled distance) of the multiplicative
    floor-height modulation of both axes' resolution. noise_mm2_per_mm: variance growth of
    the per-axis random walk in sensor-frame mm per mm travelled. max_speed_mm_s: above
    this speed the sensor gives random readings (None: never).
    """

    name: str
    res_std_frac: float = 0.0
    res_clip_frac: float = 0.12
    height_std_frac: float = 0.0
    height_corr_mm: float = 300.0
    noise_mm2_per_mm: float = 0.0
    max_speed_mm_s: float | None = None


SURFACES: dict[str, Surface] = {
    "perfect": Surface("perfect"),
    "flat": Surface("flat", res_std_frac=0.015, height_std_frac=0.002, height_corr_mm=500.0,
                    noise_mm2_per_mm=0.5**2 / 1000.0, max_speed_mm_s=1016.0),
    "tiles": Surface("tiles", res_std_frac=0.015, height_std_frac=0.001, height_corr_mm=100.0,
                     max_speed_mm_s=1016.0),
    "carpet": Surface("carpet", res_std_frac=0.033, height_std_frac=0.03, height_corr_mm=300.0,
                      noise_mm2_per_mm=5.0**2 / 1000.0, max_speed_mm_s=1016.0),
}


@dataclass(frozen=True)
class Interval:
    """An explicitly placed event on sensor ``sensor`` (1-3) over ``[t_start_s, t_end_s)``."""

    sensor: int
    t_start_s: float
    t_end_s: float


@dataclass(frozen=True)
class ResolutionStep:
    """From ``t_s`` on, sensor ``sensor``'s resolutions (mm/count) are multiplied by
    ``1 + fraction`` (e.g. 0.08: the floor changed, each count is now 8 % longer)."""

    sensor: int
    t_s: float
    fraction: float


@dataclass(frozen=True)
class FaultConfig:
    """Faults: random ones by rate (Poisson per sensor, exponential durations) and placed ones.

    burst_*: random readings (a sensor-frame velocity drawn gaussian with std
    ``random_speed_mm_s`` per axis, held for ``random_block_s``). liftoff_*: zero counts.
    """

    burst_rate_hz: float = 0.0
    burst_mean_s: float = 0.05
    liftoff_rate_hz: float = 0.0
    liftoff_mean_s: float = 0.1
    random_speed_mm_s: float = 500.0
    random_block_s: float = 0.002
    bursts: tuple[Interval, ...] = ()
    liftoffs: tuple[Interval, ...] = ()
    unplugs: tuple[Interval, ...] = ()
    resolution_steps: tuple[ResolutionStep, ...] = ()
    sensors: tuple[int, ...] = (1, 2, 3)  # sensors the random (rate-driven) faults hit


def _default_nominal() -> RobotParams:
    # Thesis section 8 / Table II: radius about 60 mm, ADNS-3080 set to 400 CPI.
    return nominal(60.0, 400.0, name="thesis-nominal")


@dataclass(frozen=True)
class SimConfig:
    """Everything but the seed. Defaults: the ``flat`` surface, typical mounting errors,
    three 1 kHz mice with 50 us jitter, no faults."""

    nominal: RobotParams = field(default_factory=_default_nominal)
    surface: Surface = SURFACES["flat"]
    mount: MountErrors = MOUNT_TYPICAL
    mice: tuple[MouseConfig, MouseConfig, MouseConfig] = (MouseConfig(),) * 3
    motion: MotionConfig = MotionConfig()
    faults: FaultConfig = FaultConfig()
    fine_step_s: float = 1e-4
    truth_rate_hz: float = 100.0
    robot_seed: int | None = None  # None: the true robot is drawn from the run's seed

    @classmethod
    def perfect(cls, **changes: object) -> SimConfig:
        """Ideal sensors and mounting (true = nominal); USB timing still realistic."""
        return replace(cls(surface=SURFACES["perfect"], mount=MountErrors()), **changes)

    @classmethod
    def for_surface(cls, name: str, **changes: object) -> SimConfig:
        """The named surface (see :data:`SURFACES`) with typical mounting."""
        if name not in SURFACES:
            raise ValueError(f"unknown surface {name!r}; known: {', '.join(SURFACES)}")
        if name == "perfect":
            return cls.perfect(**changes)
        return replace(cls(surface=SURFACES[name]), **changes)

    def with_rates(self, rates_hz: Sequence[float] | float) -> SimConfig:
        """A copy with the mice polled at ``rates_hz`` (one rate or one per sensor)."""
        rates = [float(rates_hz)] * 3 if np.isscalar(rates_hz) else [float(r) for r in rates_hz]
        if len(rates) != N_SENSORS or min(rates) <= 0.0:
            raise ValueError(f"need three positive rates, got {rates_hz}")
        mice = tuple(replace(m, rate_hz=r) for m, r in zip(self.mice, rates, strict=True))
        return replace(self, mice=mice)

    def with_mice(self, **changes: object) -> SimConfig:
        """A copy with the same change to all three mice (e.g. ``jitter_s=0``)."""
        return replace(self, mice=tuple(replace(m, **changes) for m in self.mice))


# ----------------------------------------------------------------------------------------
# Result
# ----------------------------------------------------------------------------------------


class FaultKind(Enum):
    BURST = "burst"          # random readings
    OVERSPEED = "overspeed"  # random readings above the maximum speed
    LIFTOFF = "liftoff"      # zero counts
    UNPLUG = "unplug"        # no reports, SensorStatus connected=False
    RESOLUTION_STEP = "resolution_step"  # t_end_s is the end of the run


@dataclass(frozen=True)
class FaultInterval:
    sensor: int
    t_start_s: float
    t_end_s: float
    kind: FaultKind


@dataclass(frozen=True)
class SensorTruth:
    """Ground truth of one sensor (``sensor`` 1-3) over the run.

    true_travel_mm (2,): geometric travel in the sensor's own frame (right-handed, mm).
    measured_counts (2,): the sensor's own count-space travel, raw count units (with
    flip_y, resolution, height modulation, noise and faults applied): what an ideal
    integer-remainder readout would have sent.
    reported_counts (2,) int: sum of the reports. lost_counts (2,) int: lost to saturation.
    poll_times_s (M,): every poll (also those with nothing to send), on the report clock
    minus the USB latency. poll_counts (M, 2) int: what each poll sent (zero: no report).
    poll_true_travel_mm (M, 2): the cumulative true travel at each poll.
    poll_sample_times_s (M,): when the firmware read the sensor for each poll (up to
    ``MouseConfig.sample_lead_max_s`` before it); poll_measured_counts (M, 2): the
    cumulative measured count-space travel at those instants, what the poll reports from.
    """

    sensor: int
    true_travel_mm: np.ndarray
    measured_counts: np.ndarray
    reported_counts: np.ndarray
    lost_counts: np.ndarray
    poll_times_s: np.ndarray
    poll_counts: np.ndarray
    poll_true_travel_mm: np.ndarray
    poll_measured_counts: np.ndarray
    poll_sample_times_s: np.ndarray
    report_interval_s: float
    usb_latency_s: float
    faults: tuple[FaultInterval, ...]


@dataclass(frozen=True)
class SimulationResult:
    """One simulated run. ``reports`` are time-ordered Report and SensorStatus items;
    ``truth`` the true pose at ``SimConfig.truth_rate_hz`` plus the final pose."""

    scenario: Scenario
    config: SimConfig
    seed: int
    plan: MotionPlan | TwistPlan
    reports: list[SourceItem]
    truth: list[PoseSample]
    true_params: RobotParams
    nominal_params: RobotParams
    sensors: tuple[SensorTruth, SensorTruth, SensorTruth]
    duration_s: float

    @property
    def fault_intervals(self) -> list[FaultInterval]:
        return sorted((f for s in self.sensors for f in s.faults),
                      key=lambda f: (f.t_start_s, f.sensor))

    def truth_array(self) -> np.ndarray:
        """Shape (N, 4): t_s, x_mm, y_mm, phi_rad."""
        return np.array([[p.t_s, p.x_mm, p.y_mm, p.phi_rad] for p in self.truth])

    @property
    def final_pose(self) -> np.ndarray:
        p = self.truth[-1]
        return np.array([p.x_mm, p.y_mm, p.phi_rad])

    def source(self, *, announce_intervals: bool = True) -> SimulatorSource:
        return SimulatorSource(self, announce_intervals=announce_intervals)


class SimulatorSource(SourceBase):
    """A :class:`devices.source.ReportSource` over a simulated run.

    ``announce_intervals`` True gives each mouse's configured report interval in
    ``report_interval_s`` (as known hardware would); False leaves it to be measured.
    """

    def __init__(self, result: SimulationResult, *, announce_intervals: bool = True) -> None:
        self.result = result
        if announce_intervals:
            self.report_interval_s = tuple(s.report_interval_s for s in result.sensors)  # type: ignore[assignment]
        else:
            self.report_interval_s = (None, None, None)

    @classmethod
    def run(cls, scenario: Scenario | str, config: SimConfig | None = None, seed: int = 0,
            **kwargs: bool) -> SimulatorSource:
        return cls(simulate(scenario, config, seed), **kwargs)

    def __iter__(self) -> Iterator[SourceItem]:
        return iter(self.result.reports)


# ----------------------------------------------------------------------------------------
# Scenarios
# ----------------------------------------------------------------------------------------

ScenarioBuilder = Callable[[RobotParams, np.random.Generator], Scenario]
UMBMARK_SIDE_MM = 4000.0


def _umbmark(direction: int) -> ScenarioBuilder:
    def build(nominal_params: RobotParams, rng: np.random.Generator) -> Scenario:
        turn = direction * math.pi / 2.0
        moves = []
        for _ in range(4):
            moves += [translate(UMBMARK_SIDE_MM), spin(turn)]
        name = "umbmark-ccw" if direction > 0 else "umbmark-cw"
        return Scenario(name, tuple(moves), description=(
            "UMBmark (Borenstein): 4 m x 4 m square along body +x, 90 deg turns on the spot "
            + ("counter-clockwise" if direction > 0 else "clockwise") + ", back to the start"))
    return build


def _calib_trans(sensor: int) -> ScenarioBuilder:
    def build(nominal_params: RobotParams, rng: np.random.Generator) -> Scenario:
        psi = nominal_params.sensors[sensor - 1].orientation_rad
        return Scenario(f"calib-trans-{sensor}", (translate(1000.0, psi),), description=(
            f"thesis calibration: 1000 mm along sensor {sensor}'s nominal x axis "
            f"({math.degrees(psi):.1f} deg in the body frame), its y axis perpendicular"))
    return build


def _calib_rotation(nominal_params: RobotParams, rng: np.random.Generator) -> Scenario:
    return Scenario("calib-rotation", (spin(5 * 2 * math.pi),),
                    description="thesis calibration: 5 x 360 deg CCW about the reference point")


def _straight(nominal_params: RobotParams, rng: np.random.Generator) -> Scenario:
    return Scenario("straight", (translate(2000.0),), description="2000 mm along body +x")


def _spin(nominal_params: RobotParams, rng: np.random.Generator) -> Scenario:
    return Scenario("spin", (spin(4 * math.pi),), description="two CCW turns on the spot")


def _arc(nominal_params: RobotParams, rng: np.random.Generator) -> Scenario:
    return Scenario("arc", (arc(1000.0, math.pi),),
                    description="half circle of radius 1000 mm, CCW, along body +x")


def _stand(nominal_params: RobotParams, rng: np.random.Generator) -> Scenario:
    return Scenario("stand", (), lead_in_s=1.0, lead_out_s=1.0,
                    description="the robot stands still for 2 s")


def _random(nominal_params: RobotParams, rng: np.random.Generator) -> Scenario:
    moves = []
    for _ in range(12):
        kind = rng.choice(["translate", "spin", "arc"], p=[0.45, 0.2, 0.35])
        pause = float(rng.uniform(0.0, 0.4))
        direction = float(rng.uniform(-math.pi, math.pi))
        if kind == "translate":
            moves.append(translate(float(rng.uniform(200.0, 1500.0)), direction,
                                   pause_after_s=pause))
        elif kind == "spin":
            moves.append(spin(float(rng.choice([-1, 1]) * rng.uniform(0.3, 3.0)),
                              pause_after_s=pause))
        else:
            moves.append(arc(float(rng.uniform(250.0, 2000.0)),
                             float(rng.choice([-1, 1]) * rng.uniform(0.3, 2.5)), direction,
                             pause_after_s=pause))
    return Scenario("random", tuple(moves), description="12 random translations, spins, arcs")


SCENARIOS: dict[str, ScenarioBuilder] = {
    "umbmark-cw": _umbmark(-1),
    "umbmark-ccw": _umbmark(+1),
    "straight": _straight,
    "spin": _spin,
    "arc": _arc,
    "random": _random,
    "stand": _stand,
    "calib-trans-1": _calib_trans(1),
    "calib-trans-2": _calib_trans(2),
    "calib-trans-3": _calib_trans(3),
    "calib-rotation": _calib_rotation,
    **DRIVES,
}


def scenario_names() -> list[str]:
    return list(SCENARIOS)


def build_scenario(name: str, nominal_params: RobotParams, seed: int = 0) -> Scenario:
    """The registered scenario ``name`` (``random`` draws its moves from ``seed``)."""
    if name not in SCENARIOS:
        raise KeyError(f"unknown scenario {name!r}; known: {', '.join(SCENARIOS)}")
    return SCENARIOS[name](nominal_params, _streams(seed)["scenario"])


# ----------------------------------------------------------------------------------------
# The simulation
# ----------------------------------------------------------------------------------------

_STREAMS = ("scenario", "robot", "phase", "jitter", "height", "noise", "random", "faults",
            "lead")


def _streams(seed: int) -> dict[str, np.random.Generator]:
    """Independent generators per purpose, so switching one model on moves no other."""
    children = np.random.SeedSequence(seed).spawn(len(_STREAMS))
    return {name: np.random.default_rng(c) for name, c in zip(_STREAMS, children, strict=True)}


def draw_true_params(nom: RobotParams, mount: MountErrors, surface: Surface,
                     rng: np.random.Generator) -> RobotParams:
    """The true robot: the nominal one with mounting and resolution errors drawn from rng."""
    view = to_thesis_view(nom)
    sensors, remainders = [], []
    for ts, rem in zip(view.sensors, view.axis_remainder_rad, strict=True):
        dr, dd, da = rng.normal(size=3)
        res = rng.normal(size=2) * surface.res_std_frac
        res = np.clip(res, -surface.res_clip_frac, surface.res_clip_frac)
        sensors.append(ThesisSensor(
            radius_mm=float(ts.radius_mm + mount.radius_std_mm * dr),
            delta_rad=float(ts.delta_rad + mount.delta_std_rad * dd),
            res_x_mm=float(ts.res_x_mm * (1.0 + res[0])),
            res_y_mm=float(ts.res_y_mm * (1.0 + res[1])),
        ))
        remainders.append(float(rem + mount.axis_std_rad * da))
    true = from_thesis_view(ThesisView(tuple(sensors), tuple(remainders)),  # type: ignore[arg-type]
                            flip_y=True, estimator=nom.estimator, name="simulated-true")
    # keep each sensor's own flip_y
    return replace(true, sensors=tuple(replace(s, flip_y=n.flip_y)
                                       for s, n in zip(true.sensors, nom.sensors, strict=True)))


def _integrate_pose(plan: MotionPlan | TwistPlan, n_steps: int,
                    dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Poses (n+1, 3) on the fine grid by the SE(2) exponential of each step's mean twist."""
    t = np.arange(n_steps + 1) * dt
    xi = plan.increments(t)  # twist * dt per step, body frame
    theta = xi[:, 2]
    small = np.abs(theta) < 1e-6
    th = np.where(small, 1.0, theta)
    a = np.where(small, 1.0 - theta**2 / 6.0, np.sin(th) / th)
    b = np.where(small, theta / 2.0, (1.0 - np.cos(th)) / th)
    inc_x = a * xi[:, 0] - b * xi[:, 1]
    inc_y = b * xi[:, 0] + a * xi[:, 1]
    phi = np.concatenate([[0.0], np.cumsum(theta)])
    c, s_ = np.cos(phi[:-1]), np.sin(phi[:-1])
    x = np.concatenate([[0.0], np.cumsum(c * inc_x - s_ * inc_y)])
    y = np.concatenate([[0.0], np.cumsum(s_ * inc_x + c * inc_y)])
    return t, np.stack([x, y, phi], axis=1)


def _sensor_steps(pose: np.ndarray, p: np.ndarray, psi: float) -> np.ndarray:
    """Displacement of the sensor at p (body) over each fine step, in its own frame (n, 2)."""
    c, s = np.cos(pose[:, 2]), np.sin(pose[:, 2])
    px = pose[:, 0] + c * p[0] - s * p[1]
    py = pose[:, 1] + s * p[0] + c * p[1]
    dx, dy = np.diff(px), np.diff(py)
    ang = 0.5 * (pose[:-1, 2] + pose[1:, 2]) + psi
    ca, sa = np.cos(ang), np.sin(ang)
    return np.stack([ca * dx + sa * dy, -sa * dx + ca * dy], axis=1)


def _ou_in_distance(dist_mm: np.ndarray, std: float, corr_mm: float,
                    rng: np.random.Generator) -> np.ndarray:
    """A stationary Ornstein-Uhlenbeck process (std, correlation length) at distances."""
    if std <= 0.0:
        return np.zeros_like(dist_mm)
    spacing = min(1.0, corr_mm / 20.0)
    n = int(math.ceil((dist_mm[-1] if dist_mm.size else 0.0) / spacing)) + 2
    rho = math.exp(-spacing / corr_mm)
    eps = rng.normal(size=n) * std * math.sqrt(1.0 - rho * rho)
    eps[0] = rng.normal() * std
    from scipy.signal import lfilter

    grid = lfilter([1.0], [1.0, -rho], eps)
    return np.interp(dist_mm, np.arange(n) * spacing, grid)


def _poisson_intervals(rate_hz: float, mean_s: float, duration_s: float, sensor: int,
                       rng: np.random.Generator) -> list[Interval]:
    if rate_hz <= 0.0:
        return []
    n = rng.poisson(rate_hz * duration_s)
    starts = np.sort(rng.uniform(0.0, duration_s, size=n))
    lengths = rng.exponential(mean_s, size=n)
    return [Interval(sensor, float(a), float(min(a + d, duration_s)))
            for a, d in zip(starts, lengths, strict=True)]


def _mask(t_mid: np.ndarray, intervals: Sequence[Interval], sensor: int) -> np.ndarray:
    m = np.zeros(t_mid.size, dtype=bool)
    for iv in intervals:
        if iv.sensor == sensor:
            m |= (t_mid >= iv.t_start_s) & (t_mid < iv.t_end_s)
    return m


def _runs(t_mid: np.ndarray, mask: np.ndarray, dt: float) -> list[tuple[float, float]]:
    """Contiguous True runs of mask as (t_start, t_end)."""
    if not mask.any():
        return []
    d = np.diff(np.concatenate([[0], mask.astype(np.int8), [0]]))
    starts, ends = np.flatnonzero(d == 1), np.flatnonzero(d == -1)
    return [(float(t_mid[a] - dt / 2), float(t_mid[b - 1] + dt / 2))
            for a, b in zip(starts, ends, strict=True)]


def _poll_times(mouse: MouseConfig, duration_s: float, rng_phase: np.random.Generator,
                rng_jitter: np.random.Generator) -> np.ndarray:
    period = mouse.period_s
    phase = rng_phase.uniform(0.0, period) if mouse.phase_s is None else mouse.phase_s
    n = int(math.floor((duration_s - phase) / period)) + 1
    t = phase + np.arange(max(n, 0)) * period
    clip = mouse.jitter_clip_s
    if clip is None:
        clip = min(3.0 * mouse.jitter_s, 0.25 * period)
    if mouse.jitter_s > 0.0:
        t = t + np.clip(rng_jitter.normal(size=t.size) * mouse.jitter_s, -clip, clip)
    return t[(t >= 0.0) & (t <= duration_s)]


def _readout(q_at_polls: np.ndarray, limit: int, carry: bool) -> tuple[np.ndarray, np.ndarray]:
    """Integer reports from cumulative count-space travel at each poll; fraction kept.

    Returns (counts (M, 2) int, lost (2,) int).
    """
    q = q_at_polls.tolist()
    out = np.zeros((len(q), 2), dtype=np.int64)
    sent = [0.0, 0.0]  # position of the readout (integer-valued)
    lost = [0, 0]
    for k, row in enumerate(q):
        for ax in (0, 1):
            whole = int(row[ax] - sent[ax])  # integer part, toward zero; fraction stays
            n = max(-limit, min(limit, whole))
            out[k, ax] = n
            if carry:
                sent[ax] += n
            else:
                sent[ax] += whole
                lost[ax] += whole - n
    return out, np.array(lost, dtype=np.int64)


def _plugged_readout(q_polls: np.ndarray, sampled: np.ndarray, unplugs: list[Interval],
                     t_grid: np.ndarray, q_cum: np.ndarray,
                     mouse: MouseConfig) -> tuple[np.ndarray, np.ndarray]:
    """:func:`_readout` per stretch between unplugs: a mouse plugged back starts afresh,
    so the motion it had not reported when pulled, and its sub-count remainder, are gone."""
    returns = sorted(iv.t_end_s for iv in unplugs)
    edges = [0, *np.searchsorted(sampled, returns), len(sampled)]
    parts, lost = [], np.zeros(2, dtype=np.int64)
    for j in range(len(edges) - 1):
        a, b = edges[j], edges[j + 1]
        q = q_polls[a:b]
        if j > 0:  # the cumulative travel as the fresh mouse counts it, from its return
            q = q - np.array([np.interp(returns[j - 1], t_grid, q_cum[:, ax]) for ax in (0, 1)])
        c, n_lost = _readout(q, mouse.count_limit, mouse.saturation_carry)
        parts.append(c)
        lost += n_lost
    return np.concatenate(parts) if parts else np.zeros((0, 2), dtype=np.int64), lost


def simulate(scenario: Scenario | str, config: SimConfig | None = None,
             seed: int = 0) -> SimulationResult:
    """Simulate ``scenario`` (a :class:`Scenario` or a registered name) under ``config``.

    Deterministic in (scenario, config, seed).
    """
    config = config or SimConfig()
    rngs = _streams(seed)
    if isinstance(scenario, str):
        scenario = build_scenario(scenario, config.nominal, seed)
    robot_rng = (rngs["robot"] if config.robot_seed is None
                 else _streams(config.robot_seed)["robot"])
    true_params = draw_true_params(config.nominal, config.mount, config.surface, robot_rng)

    plan = plan_motion(scenario, config.motion)
    dt = config.fine_step_s
    n_steps = int(math.ceil(plan.duration_s / dt))
    duration = n_steps * dt
    t_grid, pose = _integrate_pose(plan, n_steps, dt)
    t_mid = t_grid[:-1] + 0.5 * dt

    faults = config.faults
    surface = config.surface
    sensors = []
    timelines: list[tuple[np.ndarray, int, np.ndarray, float]] = []
    statuses: list[SensorStatus] = []
    for i in range(N_SENSORS):
        sid = i + 1
        sp = true_params.sensors[i]
        mouse = config.mice[i]
        steps_mm = _sensor_steps(pose, np.array([sp.x_mm, sp.y_mm]), sp.orientation_rad)
        step_len = np.hypot(steps_mm[:, 0], steps_mm[:, 1])
        dist = np.cumsum(step_len) - 0.5 * step_len  # travelled distance at each step's middle
        meas = steps_mm.copy()
        noise = rngs["noise"].normal(size=meas.shape)  # drawn always: streams stay aligned
        if surface.noise_mm2_per_mm > 0.0:
            meas += noise * np.sqrt(surface.noise_mm2_per_mm * step_len)[:, None]
        factor = 1.0 + _ou_in_distance(dist, surface.height_std_frac, surface.height_corr_mm,
                                       rngs["height"])
        fault_list: list[FaultInterval] = []
        for st in faults.resolution_steps:
            if st.sensor == sid:
                factor = np.where(t_mid >= st.t_s, factor * (1.0 + st.fraction), factor)
                fault_list.append(FaultInterval(sid, st.t_s, duration, FaultKind.RESOLUTION_STEP))

        # random readings: a sensor-frame velocity held per block, gaussian per axis
        n_blocks = int(duration / faults.random_block_s) + 2
        block_dir = rngs["random"].normal(size=(n_blocks, 2))
        block = (t_mid / faults.random_block_s).astype(np.int64)
        fault_rng = rngs["faults"]
        random_hit = sid in faults.sensors
        bursts = list(faults.bursts) + (_poisson_intervals(
            faults.burst_rate_hz, faults.burst_mean_s, duration, sid, fault_rng)
            if random_hit else [])
        liftoffs = list(faults.liftoffs) + (_poisson_intervals(
            faults.liftoff_rate_hz, faults.liftoff_mean_s, duration, sid, fault_rng)
            if random_hit else [])
        burst_mask = _mask(t_mid, bursts, sid)
        speed = step_len / dt
        over_mask = (np.zeros_like(burst_mask) if surface.max_speed_mm_s is None
                     else speed > surface.max_speed_mm_s)
        meas[over_mask] = block_dir[block[over_mask]] * (speed[over_mask] * dt)[:, None]
        meas[burst_mask] = block_dir[block[burst_mask]] * (faults.random_speed_mm_s * dt)
        lift_mask = _mask(t_mid, liftoffs, sid)
        unplug_mask = _mask(t_mid, faults.unplugs, sid)
        meas[lift_mask | unplug_mask] = 0.0
        for iv in bursts:
            if iv.sensor == sid:
                fault_list.append(FaultInterval(sid, iv.t_start_s, iv.t_end_s, FaultKind.BURST))
        for a, b in _runs(t_mid, over_mask, dt):
            fault_list.append(FaultInterval(sid, a, b, FaultKind.OVERSPEED))
        for iv in liftoffs:
            if iv.sensor == sid:
                fault_list.append(FaultInterval(sid, iv.t_start_s, iv.t_end_s, FaultKind.LIFTOFF))
        for iv in faults.unplugs:
            if iv.sensor == sid:
                fault_list.append(FaultInterval(sid, iv.t_start_s, iv.t_end_s, FaultKind.UNPLUG))
                lost_at = iv.t_start_s + mouse.usb_latency_s + mouse.unplug_notice_s
                statuses.append(SensorStatus(lost_at, sid, False,
                                             reason="unplugged (simulated)"))
                statuses.append(SensorStatus(iv.t_end_s + mouse.usb_latency_s, sid, True,
                                             reason="plugged back (simulated)"))

        counts_inc = meas / (np.array([sp.res_x_mm, sp.res_y_mm])[None, :] * factor[:, None])
        counts_inc[:, 1] *= sp.y_sign
        q_cum = np.vstack([np.zeros((1, 2)), np.cumsum(counts_inc, axis=0)])
        true_cum = np.vstack([np.zeros((1, 2)), np.cumsum(steps_mm, axis=0)])

        polls = _poll_times(mouse, duration, rngs["phase"], rngs["jitter"])
        # at most a quarter period, so that the sensor reads stay in poll order; drawn for
        # every poll before the unplugged ones go, so an unplug changes nothing else
        lead_max = min(mouse.sample_lead_max_s, 0.25 * mouse.period_s)
        lead = rngs["lead"].uniform(0.0, lead_max, polls.size)
        plugged = ~_mask(polls, faults.unplugs, sid)
        polls, lead = polls[plugged], lead[plugged]
        sampled = np.maximum(polls - lead, 0.0)
        q_polls = np.stack([np.interp(sampled, t_grid, q_cum[:, a]) for a in (0, 1)], axis=1)
        tr_polls = np.stack([np.interp(polls, t_grid, true_cum[:, a]) for a in (0, 1)], axis=1)
        counts, lost = _plugged_readout(
            q_polls, sampled, [iv for iv in faults.unplugs if iv.sensor == sid], t_grid, q_cum,
            mouse,
        )
        timelines.append((polls + mouse.usb_latency_s, sid, counts, mouse.usb_latency_s))
        sensors.append(SensorTruth(
            sensor=sid, true_travel_mm=true_cum[-1].copy(), measured_counts=q_cum[-1].copy(),
            reported_counts=counts.sum(axis=0), lost_counts=lost, poll_times_s=polls,
            poll_counts=counts, poll_true_travel_mm=tr_polls, poll_measured_counts=q_polls,
            poll_sample_times_s=sampled,
            report_interval_s=mouse.period_s, usb_latency_s=mouse.usb_latency_s,
            faults=tuple(sorted(fault_list, key=lambda f: f.t_start_s)),
        ))

    reports = _merge(timelines, statuses)
    stride = max(int(round(1.0 / (config.truth_rate_hz * dt))), 1)
    idx = np.arange(0, n_steps + 1, stride)
    if idx[-1] != n_steps:
        idx = np.append(idx, n_steps)
    truth = [PoseSample(float(t_grid[k]), float(pose[k, 0]), float(pose[k, 1]), float(pose[k, 2]))
             for k in idx]
    return SimulationResult(
        scenario=scenario, config=config, seed=seed, plan=plan, reports=reports, truth=truth,
        true_params=true_params, nominal_params=config.nominal,
        sensors=tuple(sensors),  # type: ignore[arg-type]
        duration_s=duration,
    )


def _merge(timelines: list[tuple[np.ndarray, int, np.ndarray, float]],
           statuses: list[SensorStatus]) -> list[SourceItem]:
    """All non-empty reports and the status changes, in time order (status first on ties)."""
    ts, sids, dxs, dys = [], [], [], []
    for times, sid, counts, _ in timelines:
        keep = np.any(counts != 0, axis=1)
        ts.append(times[keep])
        sids.append(np.full(int(keep.sum()), sid))
        dxs.append(counts[keep, 0])
        dys.append(counts[keep, 1])
    t = np.concatenate(ts)
    sid = np.concatenate(sids)
    order = np.lexsort((sid, t))
    dx, dy = np.concatenate(dxs)[order], np.concatenate(dys)[order]
    items: list[SourceItem] = [
        Report(tt, ss, xx, yy)
        for tt, ss, xx, yy in zip(t[order].tolist(), sid[order].tolist(), dx.tolist(),
                                  dy.tolist(), strict=True)
    ]
    if statuses:
        statuses = sorted(statuses, key=lambda s: (s.t_s, s.sensor))
        merged: list[SourceItem] = []
        j = 0
        for item in items:
            while j < len(statuses) and statuses[j].t_s <= item.t_s:
                merged.append(statuses[j])
                j += 1
            merged.append(item)
        merged.extend(statuses[j:])
        items = merged
    return items

"""The simulator (devices/simulator.py): the world every later accuracy figure is measured in.

GIVEN / WHEN / THEN, seeded, no timing. The closed forms here are written from the geometry,
not from :mod:`estimator.kinematics`; that module appears only as the thing checked
against the simulator's own fine integration.
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
from trimouse.devices.simulator import (
    MOUNT_TYPICAL,
    SURFACES,
    FaultConfig,
    FaultKind,
    Interval,
    MotionConfig,
    MountErrors,
    MouseConfig,
    ResolutionStep,
    Scenario,
    SimConfig,
    SimulationResult,
    SimulatorSource,
    arc,
    build_scenario,
    draw_true_params,
    simulate,
    spin,
    translate,
)
from trimouse.devices.source import ReportSource
from trimouse.estimator import kinematics
from trimouse.estimator.params import to_thesis_view
from trimouse.estimator.records import Report, SensorStatus

MIXED = (125.0, 500.0, 1000.0)


def _res(result: SimulationResult, sensor: int) -> np.ndarray:
    sp = result.true_params.sensors[sensor - 1]
    return np.array([sp.res_x_mm, sp.res_y_mm])


def _raw(result: SimulationResult, sensor: int, travel_mm: np.ndarray) -> np.ndarray:
    """Sensor-frame mm -> raw counts by the true parameters (flip_y on y)."""
    sp = result.true_params.sensors[sensor - 1]
    return np.asarray(travel_mm) / _res(result, sensor) * np.array([1.0, sp.y_sign])


def _report_sums(result: SimulationResult) -> np.ndarray:
    sums = np.zeros((3, 2), dtype=np.int64)
    for item in result.reports:
        if isinstance(item, Report):
            sums[item.sensor - 1] += (item.dx, item.dy)
    return sums


def _rotate(angle: float, v: np.ndarray) -> np.ndarray:
    c, s = math.cos(angle), math.sin(angle)
    return np.array([c * v[0] - s * v[1], s * v[0] + c * v[1]])


# ---------------------------------------------------------------------------- counts


@pytest.mark.parametrize("scenario", ["straight", "spin", "arc", "random", "calib-trans-2"])
def test_sum_of_counts_is_true_travel_over_resolution(scenario: str) -> None:
    # GIVEN ideal sensors but a mis-mounted robot, mixed 125/500/1000 Hz mice with jitter
    config = SimConfig.perfect(mount=SimConfig().mount).with_rates(MIXED)
    # WHEN the scenario is simulated
    result = simulate(scenario, config, seed=3)
    sums = _report_sums(result)
    for truth in result.sensors:
        expected = _raw(result, truth.sensor, truth.true_travel_mm)
        # THEN each sensor's reports sum to its true travel / resolution within +-1 count
        assert np.all(np.abs(sums[truth.sensor - 1] - expected) < 1.0), (truth.sensor, expected)
        assert np.array_equal(truth.reported_counts, sums[truth.sensor - 1])
    assert result.true_params != result.nominal_params


def test_with_noise_models_on_the_counts_sum_to_the_sensors_own_noisy_travel() -> None:
    # GIVEN the carpet (spread, height modulation, distance noise) and fault bursts
    config = SimConfig.for_surface("carpet", faults=FaultConfig(burst_rate_hz=0.5))
    # WHEN an arc is simulated
    result = simulate("arc", config, seed=11)
    sums = _report_sums(result)
    for truth in result.sensors:
        # THEN the reports sum to the simulator's recorded noisy travel within +-1 count ...
        assert np.all(np.abs(sums[truth.sensor - 1] - truth.measured_counts) < 1.0)
        # ... which is not the ideal travel: the models did something
        ideal = _raw(result, truth.sensor, truth.true_travel_mm)
        assert np.max(np.abs(truth.measured_counts - ideal)) > 10.0


def test_saturation_clips_each_report_and_counts_what_it_lost() -> None:
    # GIVEN 125 Hz mice whose reports saturate at 40 counts, driven at 600 mm/s (75 counts/poll)
    config = SimConfig.perfect(motion=MotionConfig(speed_mm_s=600.0)).with_rates(125.0)
    config = config.with_mice(count_limit=40)
    # WHEN a straight run is simulated
    result = simulate("straight", config, seed=1)
    for truth in result.sensors:
        # THEN no report exceeds the limit, and sent + lost is the travel within +-1
        assert np.abs(truth.poll_counts).max() == 40
        assert np.all(np.abs(truth.reported_counts + truth.lost_counts
                             - truth.measured_counts) < 1.0)
    assert np.abs(result.sensors[0].lost_counts).sum() > 1000
    # AND with carry the excess is sent later instead (given time to drain): nothing is lost
    scenario = Scenario("long stop", (translate(2000.0),), lead_out_s=3.0)
    carried = simulate(scenario, config.with_mice(saturation_carry=True), seed=1)
    for truth in carried.sensors:
        assert np.all(truth.lost_counts == 0)
        assert np.all(np.abs(truth.reported_counts - truth.measured_counts) < 1.0)


# ---------------------------------------------------------------------------- timing


def test_rates_phases_and_jitter_are_as_configured() -> None:
    # GIVEN mice at 125, 500 and 1000 Hz with set phases and 50 us jitter, clipped at 150 us
    config = SimConfig.perfect().with_rates(MIXED)
    phases = (0.0031, 0.0007, 0.0004)
    config = replace(config, mice=tuple(replace(m, phase_s=p, jitter_s=50e-6)
                                        for m, p in zip(config.mice, phases, strict=True)))
    # WHEN a spin is simulated (every sensor moves all the time)
    result = simulate("spin", config, seed=5)
    for truth, rate, phase in zip(result.sensors, MIXED, phases, strict=True):
        period = 1.0 / rate
        polls = truth.poll_times_s
        # THEN the polls are on the mouse's own grid, off it by no more than the jitter clip
        k = np.round((polls - phase) / period)
        offset = polls - (phase + k * period)
        assert np.abs(offset).max() <= 150e-6 + 1e-12
        assert 30e-6 < offset.std() < 70e-6
        assert np.median(np.diff(polls)) == pytest.approx(period, rel=0.02)
        # AND each report's time is a poll time (no USB latency configured)
        times = np.array([r.t_s for r in result.reports
                          if isinstance(r, Report) and r.sensor == truth.sensor])
        assert np.isin(times, polls).all()
    # AND the reports are in time order
    times = [r.t_s for r in result.reports]
    assert times == sorted(times)


def test_usb_latency_shifts_report_times() -> None:
    config = SimConfig.perfect().with_mice(usb_latency_s=250e-6, jitter_s=0.0)
    result = simulate("straight", config, seed=2)
    truth = result.sensors[0]
    times = np.array([r.t_s for r in result.reports if isinstance(r, Report) and r.sensor == 1])
    assert np.isin(np.round(times - 250e-6, 12), np.round(truth.poll_times_s, 12)).all()


def test_a_standing_robot_sends_no_reports() -> None:
    # GIVEN a robot that stands still, on carpet with every noise model on
    # WHEN it is simulated
    result = simulate("stand", SimConfig.for_surface("carpet").with_rates(MIXED), seed=0)
    # THEN no mouse sends anything, though each was polled
    assert result.reports == []
    assert all(t.poll_times_s.size > 100 for t in result.sensors)


def test_mice_are_silent_in_the_pauses_between_moves() -> None:
    # GIVEN two moves separated by a 1 s standstill
    scenario = Scenario("two", (translate(300.0, pause_after_s=1.0), spin(1.0)))
    result = simulate(scenario, SimConfig.perfect().with_rates(MIXED), seed=4)
    stop, start = result.plan.t_stop_s[0], result.plan.t_start_s[1]
    for truth in result.sensors:
        polls = truth.poll_times_s
        sent = np.any(truth.poll_counts != 0, axis=1)
        # THEN no poll whose whole window lies in the standstill sends a report
        window_in_pause = (polls[1:] <= start) & (polls[:-1] >= stop)
        assert window_in_pause.sum() > 50
        assert not sent[1:][window_in_pause].any()


# ---------------------------------------------------------------------------- closed forms


def test_pure_spin_moves_each_sensor_tangentially_by_radius_times_angle() -> None:
    # GIVEN a mis-mounted robot spinning 4 pi about its reference point
    result = simulate("spin", SimConfig.perfect(mount=SimConfig().mount), seed=8)
    angle = 4.0 * math.pi
    assert result.final_pose[2] == pytest.approx(angle, abs=1e-9)
    for truth, sp in zip(result.sensors, result.true_params.sensors, strict=True):
        radius = math.hypot(sp.x_mm, sp.y_mm)
        # the tangent (CCW) at the sensor, seen in the sensor's frame
        tangent = math.atan2(sp.y_mm, sp.x_mm) + math.pi / 2.0 - sp.orientation_rad
        expected = radius * angle * np.array([math.cos(tangent), math.sin(tangent)])
        # THEN its travel in its own frame is Ra * angle along that tangent
        np.testing.assert_allclose(truth.true_travel_mm, expected, rtol=0, atol=1e-6 * radius)


def test_straight_line_travel_is_the_displacement_rotated_into_the_sensor() -> None:
    # GIVEN a 1000 mm run along sensor 3's nominal x axis
    result = simulate("calib-trans-3", SimConfig.perfect(mount=SimConfig().mount), seed=9)
    psi3 = result.nominal_params.sensors[2].orientation_rad
    displacement = 1000.0 * np.array([math.cos(psi3), math.sin(psi3)])
    np.testing.assert_allclose(result.final_pose[:2], displacement, atol=1e-9)
    for truth, sp in zip(result.sensors, result.true_params.sensors, strict=True):
        # THEN each sensor travels d = R(-psi) * displacement
        np.testing.assert_allclose(truth.true_travel_mm, _rotate(-sp.orientation_rad, displacement),
                                   atol=1e-8)


def test_arc_ends_where_the_circle_says() -> None:
    # GIVEN a quarter circle of radius 800 mm turning left, moving along body +x
    scenario = Scenario("q", (arc(800.0, math.pi / 2.0),))
    result = simulate(scenario, SimConfig.perfect(), seed=0)
    # THEN it ends at (R, R) heading +90 deg
    np.testing.assert_allclose(result.final_pose, [800.0, 800.0, math.pi / 2.0], atol=1e-7)


def test_umbmark_square_returns_to_the_start() -> None:
    result = simulate("umbmark-cw", SimConfig.perfect(), seed=0)
    np.testing.assert_allclose(result.final_pose, [0.0, 0.0, -2.0 * math.pi], atol=1e-7)
    corners = result.truth_array()
    assert corners[:, 2].min() == pytest.approx(-4000.0, abs=1e-6)  # clockwise: to -y
    assert corners[:, 1].max() == pytest.approx(4000.0, abs=1e-6)
    assert corners[-1, 0] == pytest.approx(result.duration_s)


def test_profiles_respect_speed_and_acceleration_limits() -> None:
    motion = MotionConfig(speed_mm_s=350.0, accel_mm_s2=400.0, turn_rate_deg_s=60.0,
                          turn_accel_deg_s2=120.0)
    result = simulate("random", SimConfig.perfect(motion=motion), seed=13)
    t = np.arange(0.0, result.duration_s, 1e-3)
    twist = result.plan.twist_at(t)
    speed = np.hypot(twist[:, 0], twist[:, 1])
    assert speed.max() <= 350.0 + 1e-9
    assert np.abs(twist[:, 2]).max() <= math.radians(60.0) + 1e-9
    accel = np.abs(np.diff(speed)) / 1e-3
    assert accel.max() <= 400.0 * 1.01


# ---------------------------------------------------------------------------- cross-check


@pytest.mark.parametrize("scenario", ["arc", "random"])
def test_kinematics_model_agrees_with_the_simulator_on_constant_twist(scenario: str) -> None:
    # GIVEN ideal sensors on a mis-mounted robot, the model fed with the TRUE parameters
    result = simulate(scenario, SimConfig.perfect(mount=SimConfig().mount).with_rates(MIXED),
                      seed=21)
    geometry = kinematics.Geometry.from_params(result.true_params)
    checked = 0
    for t_from, t_to, twist in result.plan.cruise_windows():
        for truth in result.sensors:
            polls = truth.poll_sample_times_s  # the instants the sensor was read
            inside = np.flatnonzero((polls >= t_from) & (polls <= t_to))
            if inside.size < 3:
                continue
            rows = slice(2 * truth.sensor - 2, 2 * truth.sensor)
            # WHEN the model predicts the counts over each poll window of the cruise
            per_second = kinematics.predicted_counts(geometry, twist, 1.0)[rows]
            windows = np.diff(polls[inside])
            pred = windows[:, None] * per_second[None, :]
            # THEN the simulator's count-space travel matches to integration accuracy ...
            got = np.diff(truth.poll_measured_counts[inside], axis=0)
            np.testing.assert_allclose(got, pred, rtol=1e-6, atol=1e-6)
            # ... and its integer reports are the prediction within quantisation
            assert np.all(np.abs(truth.poll_counts[inside[1:]] - pred) < 2.0)
            checked += windows.size
    assert checked > 1000


# ---------------------------------------------------------------------------- determinism


def test_same_seed_same_run_different_seed_different_run() -> None:
    config = SimConfig.for_surface("carpet", faults=FaultConfig(burst_rate_hz=1.0))
    a = simulate("straight", config, seed=7)
    b = simulate("straight", config, seed=7)
    c = simulate("straight", config, seed=8)
    assert a.reports == b.reports
    assert a.true_params == b.true_params
    assert a.fault_intervals == b.fault_intervals
    assert a.reports != c.reports
    assert a.true_params != c.true_params


def test_robot_seed_keeps_the_robot_and_changes_the_run() -> None:
    config = SimConfig.for_surface("flat", robot_seed=42)
    a, b = simulate("straight", config, seed=1), simulate("straight", config, seed=2)
    assert a.true_params == b.true_params
    assert a.reports != b.reports


def test_random_scenario_depends_on_the_seed() -> None:
    nominal = SimConfig().nominal
    assert build_scenario("random", nominal, 1) == build_scenario("random", nominal, 1)
    assert build_scenario("random", nominal, 1) != build_scenario("random", nominal, 2)


# ---------------------------------------------------------------------------- faults


def _counts_in(result: SimulationResult, sensor: int, t0: float, t1: float) -> np.ndarray:
    truth = result.sensors[sensor - 1]
    mask = (truth.poll_times_s > t0) & (truth.poll_times_s <= t1)
    return truth.poll_counts[mask]


def _ideal_in(result: SimulationResult, sensor: int, t0: float, t1: float) -> np.ndarray:
    truth = result.sensors[sensor - 1]
    mask = (truth.poll_times_s > t0) & (truth.poll_times_s <= t1)
    travel = np.diff(truth.poll_true_travel_mm, axis=0, prepend=np.zeros((1, 2)))[mask]
    return _raw(result, sensor, travel)


def test_fault_burst_gives_random_readings_where_configured() -> None:
    # GIVEN a burst of random readings on sensor 2 over [2.0, 2.4) s of a straight run
    faults = FaultConfig(bursts=(Interval(2, 2.0, 2.4),))
    # (each sensor read at its poll, so that the healthy ones match the truth at the poll)
    config = SimConfig.perfect(faults=faults).with_mice(sample_lead_max_s=0.0)
    result = simulate("straight", config, seed=3)
    # THEN sensor 2's counts there are far from its true motion, and sensors 1, 3 are exact
    err = _counts_in(result, 2, 2.0, 2.4) - _ideal_in(result, 2, 2.0, 2.4)
    assert np.abs(err).sum(axis=0).min() > 200
    for sensor in (1, 3):
        err = _counts_in(result, sensor, 2.0, 2.4) - _ideal_in(result, sensor, 2.0, 2.4)
        assert np.abs(err).max() < 2.0
    # AND outside the burst sensor 2 is exact again (per poll, within quantisation)
    err = _counts_in(result, 2, 2.5, 4.0) - _ideal_in(result, 2, 2.5, 4.0)
    assert np.abs(err).max() < 2.0
    # AND the burst is recorded for scoring
    assert [(f.sensor, f.kind) for f in result.fault_intervals] == [(2, FaultKind.BURST)]


def test_random_bursts_by_rate_are_recorded_and_hit_only_chosen_sensors() -> None:
    faults = FaultConfig(burst_rate_hz=2.0, burst_mean_s=0.05, sensors=(1,))
    result = simulate("straight", SimConfig.perfect(faults=faults), seed=5)
    kinds = {(f.sensor, f.kind) for f in result.fault_intervals}
    assert kinds == {(1, FaultKind.BURST)}
    assert len(result.fault_intervals) >= 3


def test_liftoff_gives_zero_counts_while_the_others_move() -> None:
    faults = FaultConfig(liftoffs=(Interval(1, 2.0, 3.0),))
    result = simulate("straight", SimConfig.perfect(faults=faults), seed=3)
    assert not _counts_in(result, 1, 2.0 + 1e-3, 3.0).any()
    assert np.abs(_counts_in(result, 2, 2.0, 3.0)).sum() > 1000
    assert result.fault_intervals[0].kind is FaultKind.LIFTOFF


def test_over_speed_gives_random_readings_only_above_the_maximum_speed() -> None:
    # GIVEN a flat floor (random readings above 1016 mm/s) and a straight run at 1200 mm/s
    config = SimConfig.for_surface("flat", mount=SimConfig.perfect().mount,
                                   motion=MotionConfig(speed_mm_s=1200.0, accel_mm_s2=1000.0))
    config = replace(config, surface=replace(SURFACES["flat"], res_std_frac=0.0,
                                             height_std_frac=0.0, noise_mm2_per_mm=0.0))
    config = config.with_mice(sample_lead_max_s=0.0)  # read at the poll: exact below 1016
    result = simulate("straight", config, seed=6)
    over = [f for f in result.fault_intervals if f.kind is FaultKind.OVERSPEED]
    # THEN every sensor has one over-speed interval, starting where the ramp passes 1016 mm/s
    assert sorted(f.sensor for f in over) == [1, 2, 3]
    t_pass = result.plan.t_start_s[0] + 1016.0 / 1000.0
    for f in over:
        assert f.t_start_s == pytest.approx(t_pass, abs=1e-3)
        err = _counts_in(result, f.sensor, f.t_start_s, f.t_end_s) - _ideal_in(
            result, f.sensor, f.t_start_s, f.t_end_s)
        assert np.abs(err).mean() > 5.0
        before = _counts_in(result, f.sensor, 0.0, f.t_start_s - 0.01) - _ideal_in(
            result, f.sensor, 0.0, f.t_start_s - 0.01)
        assert np.abs(before).max() < 2.0
    # AND at 400 mm/s nothing is random
    slow = simulate("straight", replace(config, motion=MotionConfig()), seed=6)
    assert slow.fault_intervals == []


def test_unplug_gives_status_changes_and_no_reports_meanwhile() -> None:
    faults = FaultConfig(unplugs=(Interval(3, 2.0, 2.5),))
    result = simulate("straight", SimConfig.perfect(faults=faults), seed=3)
    status = [s for s in result.reports if isinstance(s, SensorStatus)]
    # the host learns of the unplug when the USB core sees the port change, later
    notice = MouseConfig().unplug_notice_s
    assert notice > 0.0
    assert [(s.t_s, s.sensor, s.connected) for s in status] == [
        (pytest.approx(2.0 + notice), 3, False),
        (2.5, 3, True),
    ]
    during = [r for r in result.reports if isinstance(r, Report) and r.sensor == 3
              and 2.0 <= r.t_s < 2.5]
    assert during == []
    after = [r for r in result.reports if isinstance(r, Report) and r.sensor == 3 and r.t_s > 2.5]
    assert after
    times = [r.t_s for r in result.reports]
    assert times == sorted(times)


def test_resolution_step_changes_the_counts_per_mm_from_its_time_on() -> None:
    # GIVEN sensor 1's resolution 8 % coarser from t = 2.5 s (in the cruise)
    faults = FaultConfig(resolution_steps=(ResolutionStep(1, 2.5, 0.08),))
    result = simulate("straight", SimConfig.perfect(faults=faults), seed=3)
    def scale(t0: float, t1: float) -> float:  # sensor 1 travels along its x axis
        return _counts_in(result, 1, t0, t1)[:, 0].sum() / _ideal_in(result, 1, t0, t1)[:, 0].sum()

    # THEN the counts per true mm drop by 1/1.08 from then on
    assert scale(1.5, 2.5) == pytest.approx(1.0, abs=1e-3)
    assert scale(2.5, 3.5) == pytest.approx(1.0 / 1.08, abs=1e-3)
    assert [f.kind for f in result.fault_intervals] == [FaultKind.RESOLUTION_STEP]


# ---------------------------------------------------------------------------- surface models


def test_floor_height_modulation_is_correlated_along_the_path() -> None:
    # GIVEN the carpet's height modulation alone (3 %, 300 mm correlation), a 2000 mm run
    surface = replace(SURFACES["carpet"], res_std_frac=0.0, noise_mm2_per_mm=0.0)
    config = SimConfig.perfect(surface=surface)
    result = simulate("straight", config, seed=17)
    # WHEN the local scale (reported counts / ideal counts) is taken over 25 mm windows
    truth = result.sensors[0]  # sensor 1 travels along its x axis
    travel = truth.poll_true_travel_mm[:, 0]
    edges = np.arange(100.0, travel[-1] - 100.0, 25.0)
    idx = np.searchsorted(travel, edges)
    counts = np.cumsum(truth.poll_counts[:, 0])[idx]
    ideal = travel[idx] / _res(result, 1)[0]
    scale = np.diff(counts) / np.diff(ideal) - 1.0
    # THEN it varies by about the configured 3 % and is strongly correlated window to window
    assert 0.005 < scale.std() < 0.08
    z = scale - scale.mean()
    lag1 = float(np.dot(z[:-1], z[1:]) / np.dot(z, z))
    assert lag1 > 0.8  # exp(-25/300) = 0.92; white noise would give ~0


def test_distance_noise_variance_grows_with_distance() -> None:
    # GIVEN only the distance noise (variance 0.01 mm^2 per mm per axis), a 2000 mm run
    q = 0.01
    config = SimConfig.perfect(surface=replace(SURFACES["perfect"], noise_mm2_per_mm=q))
    result = simulate("straight", config, seed=19)
    truth = result.sensors[0]  # sensor 1 travels along its x axis: y sees only the noise
    res_y = _res(result, 1)[1]
    error_mm = -truth.poll_measured_counts[:, 1] * res_y - truth.poll_true_travel_mm[:, 1]
    travel = np.hypot(*truth.poll_true_travel_mm.T)
    for window_mm in (10.0, 40.0):
        idx = np.searchsorted(travel, np.arange(0.0, travel[-1], window_mm))
        steps = np.diff(error_mm[idx])
        # THEN the error over disjoint windows is a random walk: std sqrt(q * window)
        assert steps.std() == pytest.approx(math.sqrt(q * window_mm), rel=0.25)


def test_true_parameters_are_drawn_off_nominal_within_the_surface_spread() -> None:
    carpet = SURFACES["carpet"]
    nominal = SimConfig().nominal
    ratios, remainders = [], []
    for seed in range(100):
        true = draw_true_params(nominal, MOUNT_TYPICAL, carpet, np.random.default_rng(seed))
        ratios += [s.res_x_mm / n.res_x_mm - 1.0 for s, n in
                   zip(true.sensors, nominal.sensors, strict=True)]
        remainders += list(to_thesis_view(true).axis_remainder_rad)
    ratios = np.array(ratios)
    assert np.abs(ratios).max() <= carpet.res_clip_frac + 1e-12
    assert ratios.std() == pytest.approx(carpet.res_std_frac, rel=0.2)
    assert np.std(remainders) == pytest.approx(MOUNT_TYPICAL.axis_std_rad, rel=0.2)
    perfect = draw_true_params(nominal, MountErrors(), SURFACES["perfect"],
                               np.random.default_rng(0))
    assert perfect.sensors == nominal.sensors


# ---------------------------------------------------------------------------- source


def test_simulator_source_is_a_report_source() -> None:
    result = simulate("straight", SimConfig().with_rates(MIXED), seed=0)
    with SimulatorSource(result) as source:
        assert isinstance(source, ReportSource)
        assert source.report_interval_s == pytest.approx((1 / 125, 1 / 500, 1 / 1000))
        items = list(source)
    assert items == result.reports
    assert SimulatorSource(result, announce_intervals=False).report_interval_s == (None,) * 3


# ---------------------------------------------------------------------------- command


def test_simulate_command_writes_the_run_and_its_truth(tmp_path, capsys) -> None:
    from trimouse.devices.reports_csv import ReportsCsvSource
    from trimouse.devices.tum import read_tum
    from trimouse.estimator.params_toml import load_params

    from trimouse.cli import main

    # GIVEN the command for sensor 1's calibration run, mixed mice on carpet, a burst
    out = tmp_path / "run"
    argv = ["simulate", "calib-trans-1", "--out", str(out), "--surface", "carpet",
            "--seed", "4", "--rates", "125,500,1000", "--burst", "2:1.0:1.2"]
    # WHEN it runs
    assert main(argv) == 0
    # THEN it wrote the four files, which read back as the Python API's run
    config = SimConfig.for_surface("carpet", faults=FaultConfig(bursts=(Interval(2, 1.0, 1.2),)))
    expected = simulate("calib-trans-1", config.with_rates(MIXED), seed=4)
    with ReportsCsvSource(out / "reports.csv") as source:
        reports = [r for r in source if isinstance(r, Report)]
    assert [(r.sensor, r.dx, r.dy) for r in reports] == [
        (r.sensor, r.dx, r.dy) for r in expected.reports if isinstance(r, Report)]
    truth = read_tum(out / "truth.tum")
    np.testing.assert_allclose(truth[-1, 1:], expected.final_pose, atol=1e-3)
    true_params = load_params(out / "params.toml")
    np.testing.assert_allclose(true_params.resolutions_mm(),
                               expected.true_params.resolutions_mm(), rtol=1e-12)
    assert load_params(out / "params_nominal.toml").positions_mm() == pytest.approx(
        expected.nominal_params.positions_mm())
    assert (out / "simulation.json").exists()
    assert "calib-trans-1" in capsys.readouterr().out


@pytest.mark.parametrize("bad", [["--rates", "125,500"], ["--burst", "4:1:2"],
                                 ["--unplug", "1:2:1"], ["--res-step", "1:x:0.1"]])
def test_simulate_command_refuses_bad_options_with_status_2(tmp_path, bad, capsys) -> None:
    from trimouse.cli import main

    out = tmp_path / "run"
    assert main(["simulate", "straight", "--out", str(out), *bad]) == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and "Traceback" not in err
    assert not out.exists()

"""The simulator's counts and polling (devices/simulator/): what the mice send, and when.

GIVEN / WHEN / THEN, seeded, no timing.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from simulated_counts import MIXED, raw_counts, report_sums
from trimouse.devices.simulator import (
    FaultConfig,
    MotionConfig,
    Scenario,
    SimConfig,
    simulate,
    spin,
    translate,
)
from trimouse.estimator.records import Report


@pytest.mark.parametrize("scenario", ["straight", "spin", "arc", "random", "calib-trans-2"])
def test_sum_of_counts_is_true_travel_over_resolution(scenario: str) -> None:
    # GIVEN ideal sensors but a mis-mounted robot, mixed 125/500/1000 Hz mice with jitter
    config = SimConfig.perfect(mount=SimConfig().mount).with_rates(MIXED)
    # WHEN the scenario is simulated
    result = simulate(scenario, config, seed=3)
    sums = report_sums(result)
    for truth in result.sensors:
        expected = raw_counts(result, truth.sensor, truth.true_travel_mm)
        # THEN each sensor's reports sum to its true travel / resolution within +-1 count
        assert np.all(np.abs(sums[truth.sensor - 1] - expected) < 1.0), (truth.sensor, expected)
        assert np.array_equal(truth.reported_counts, sums[truth.sensor - 1])
    assert result.true_params != result.nominal_params


def test_with_noise_models_on_the_counts_sum_to_the_sensors_own_noisy_travel() -> None:
    # GIVEN the carpet (spread, height modulation, distance noise) and fault bursts
    config = SimConfig.for_surface("carpet", faults=FaultConfig(burst_rate_hz=0.5))
    # WHEN an arc is simulated
    result = simulate("arc", config, seed=11)
    sums = report_sums(result)
    for truth in result.sensors:
        # THEN the reports sum to the simulator's recorded noisy travel within +-1 count ...
        assert np.all(np.abs(sums[truth.sensor - 1] - truth.measured_counts) < 1.0)
        # ... which is not the ideal travel: the models did something
        ideal = raw_counts(result, truth.sensor, truth.true_travel_mm)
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

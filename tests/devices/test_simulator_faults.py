"""The simulator's faults (devices/simulator/faults.py): random readings, lift-off, unplug,
over-speed and resolution steps, each where it is configured and nowhere else.

GIVEN / WHEN / THEN, seeded, no timing.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from simulated_counts import counts_in, ideal_in
from trimouse.devices.simulator import (
    SURFACES,
    FaultConfig,
    FaultKind,
    Interval,
    MotionConfig,
    MouseConfig,
    ResolutionStep,
    SimConfig,
    simulate,
)
from trimouse.estimator.records import Report, SensorStatus


def test_fault_burst_gives_random_readings_where_configured() -> None:
    # GIVEN a burst of random readings on sensor 2 over [2.0, 2.4) s of a straight run
    faults = FaultConfig(bursts=(Interval(2, 2.0, 2.4),))
    # (each sensor read at its poll, so that the healthy ones match the truth at the poll)
    config = SimConfig.perfect(faults=faults).with_mice(sample_lead_max_s=0.0)
    result = simulate("straight", config, seed=3)
    # THEN sensor 2's counts there are far from its true motion, and sensors 1, 3 are exact
    err = counts_in(result, 2, 2.0, 2.4) - ideal_in(result, 2, 2.0, 2.4)
    assert np.abs(err).sum(axis=0).min() > 200
    for sensor in (1, 3):
        err = counts_in(result, sensor, 2.0, 2.4) - ideal_in(result, sensor, 2.0, 2.4)
        assert np.abs(err).max() < 2.0
    # AND outside the burst sensor 2 is exact again (per poll, within quantisation)
    err = counts_in(result, 2, 2.5, 4.0) - ideal_in(result, 2, 2.5, 4.0)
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
    assert not counts_in(result, 1, 2.0 + 1e-3, 3.0).any()
    assert np.abs(counts_in(result, 2, 2.0, 3.0)).sum() > 1000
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
        err = counts_in(result, f.sensor, f.t_start_s, f.t_end_s) - ideal_in(
            result, f.sensor, f.t_start_s, f.t_end_s)
        assert np.abs(err).mean() > 5.0
        before = counts_in(result, f.sensor, 0.0, f.t_start_s - 0.01) - ideal_in(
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
        return counts_in(result, 1, t0, t1)[:, 0].sum() / ideal_in(result, 1, t0, t1)[:, 0].sum()

    # THEN the counts per true mm drop by 1/1.08 from then on
    assert scale(1.5, 2.5) == pytest.approx(1.0, abs=1e-3)
    assert scale(2.5, 3.5) == pytest.approx(1.0 / 1.08, abs=1e-3)
    assert [f.kind for f in result.fault_intervals] == [FaultKind.RESOLUTION_STEP]

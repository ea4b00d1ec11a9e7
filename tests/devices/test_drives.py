"""Twist schedules and the drive families (devices/simulator/motion.py and drives.py)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from trimouse.devices.simulator import FaultKind, SimConfig, build_scenario, simulate
from trimouse.devices.simulator.drives import DRIVES, SENSOR_SPEED_LIMIT_MM_S, capped
from trimouse.devices.simulator.motion import Scenario, TwistSegment, plan_twist_segments
from trimouse.estimator.params import nominal

NOMINAL = nominal(60.0, 400.0)


def test_twist_schedule_ramps_within_its_limits_and_holds() -> None:
    # GIVEN a ramp to 600 mm/s forward at 1500 mm/s^2, a blend into a turn, a stop
    plan = plan_twist_segments(
        (TwistSegment((600.0, 0.0, 0.0), 1.0, 1500.0, 4.0),
         TwistSegment((300.0, 0.0, 2.0), 0.5, 1500.0, 4.0),
         TwistSegment((0.0, 0.0, 0.0), 0.2, 1500.0, 4.0)), 0.3, 0.3)
    t = np.arange(0.0, plan.duration_s, 1e-3)
    tw = plan.twist_at(t)
    # THEN the ramps take limit-bound times: 0.4 s to 600 mm/s; the blend is bound by the
    # turn (2 rad/s at 4 rad/s^2: 0.5 s), the stop by the turn again
    np.testing.assert_allclose(plan.t_s, [0.3, 0.7, 1.7, 2.2, 2.7, 3.2, 3.4], atol=1e-12)
    assert np.abs(np.diff(tw[:, 0])).max() <= 1500.0 * 1e-3 + 1e-9
    assert np.abs(np.diff(tw[:, 2])).max() <= 4.0 * 1e-3 + 1e-9
    assert not tw[t < 0.3].any() and not tw[-1].any()
    assert plan.duration_s == pytest.approx(3.7)


def test_twist_schedule_increments_are_the_integral_of_its_twist() -> None:
    plan = plan_twist_segments(
        (TwistSegment((500.0, -200.0, 1.5), 0.7, 900.0, 3.0),
         TwistSegment((0.0, 0.0, 0.0), 0.0, 900.0, 3.0)), 0.1, 0.1)
    grid = np.linspace(0.0, plan.duration_s, 401)
    inc = plan.increments(grid)
    # an independent integral: the midpoint rule on a grid 1000 times finer
    fine = np.linspace(0.0, plan.duration_s, 400 * 1000 + 1)
    mid = plan.twist_at(0.5 * (fine[1:] + fine[:-1])) * np.diff(fine)[:, None]
    ref = mid.reshape(400, 1000, 3).sum(axis=1)
    np.testing.assert_allclose(inc, ref, atol=1e-6)


def test_a_schedule_must_end_at_rest() -> None:
    with pytest.raises(ValueError, match="end at rest"):
        plan_twist_segments((TwistSegment((100.0, 0.0, 0.0), 1.0, 500.0, 1.0),), 0.0, 0.0)
    with pytest.raises(ValueError, match="moves or of twist segments"):
        Scenario("both", (object(),), segments=(TwistSegment((0, 0, 0), 0, 1, 1),))  # type: ignore[arg-type]


def test_capped_keeps_every_sensor_point_below_the_limit() -> None:
    pos = NOMINAL.positions_mm()
    for tw in ([2000.0, 0.0, 0.0], [900.0, 300.0, 3.0], [0.0, 0.0, 40.0], [100.0, 0.0, 0.1]):
        out = capped(np.array(tw), pos)
        jp = np.stack([-pos[:, 1], pos[:, 0]], axis=1)
        speed = np.hypot(out[0] + out[2] * jp[:, 0], out[1] + out[2] * jp[:, 1])
        assert speed.max() <= SENSOR_SPEED_LIMIT_MM_S + 1e-9
        # the direction of the twist is kept; a slow one is left alone
        np.testing.assert_allclose(np.cross(out, np.array(tw)), 0.0, atol=1e-6)
        if np.max(np.hypot(tw[0] + tw[2] * jp[:, 0], tw[1] + tw[2] * jp[:, 1])) < 950.0:
            np.testing.assert_array_equal(out, tw)


@pytest.mark.parametrize("name", sorted(DRIVES))
def test_drive_families_are_seeded_and_end_at_rest(name: str) -> None:
    a = build_scenario(name, NOMINAL, seed=3)
    b = build_scenario(name, NOMINAL, seed=3)
    c = build_scenario(name, NOMINAL, seed=4)
    assert a == b and a != c
    assert a.segments and not a.moves
    assert a.segments[-1].twist == (0.0, 0.0, 0.0)
    target = {"agile": 120.0, "long": 600.0}.get(name, 60.0)
    plan = plan_twist_segments(a.segments, a.lead_in_s, a.lead_out_s)
    assert target <= plan.duration_s <= target + 15.0


def test_stop_and_go_moves_are_hard_and_short() -> None:
    # GIVEN a stop-and-go drive, THEN its moves accelerate at 1.5-3 m/s^2 and cover
    # 50-400 mm each, and every move and turn ends in a full stop
    scen = build_scenario("stop-and-go", NOMINAL, seed=5)
    plan = plan_twist_segments(scen.segments, scen.lead_in_s, scen.lead_out_s)
    moves = [s for s in scen.segments if s.label == "move"]
    assert moves and all(1500.0 <= s.accel_mm_s2 <= 3000.0 for s in moves)
    labels = [s.label for s in scen.segments]
    assert all(labels[i + 1] == "stop" for i, lab in enumerate(labels) if lab in ("move", "turn"))
    t = np.arange(0.0, plan.duration_s, 1e-3)
    speed = np.hypot(*plan.twist_at(t)[:, :2].T)
    still = speed < 1e-9
    starts = np.flatnonzero(still[:-1] & ~still[1:])
    ends = np.flatnonzero(~still[:-1] & still[1:])
    lengths = [speed[a:b].sum() * 1e-3 for a, b in zip(starts, ends, strict=False) if b > a]
    assert lengths and min(lengths) >= 49.0 and max(lengths) <= 401.0


def test_holonomic_drive_never_turns() -> None:
    scen = build_scenario("holonomic", NOMINAL, seed=2)
    assert all(s.twist[2] == 0.0 for s in scen.segments)


def test_an_agile_drive_gives_no_random_readings_on_the_flat_floor() -> None:
    # GIVEN an agile drive simulated on the flat floor, whose sensors give random
    # readings above 1016 mm/s, THEN no sensor ever goes that fast: the family is fault-free
    result = simulate("agile", SimConfig.for_surface("flat"), seed=1)
    assert not [f for f in result.fault_intervals if f.kind is FaultKind.OVERSPEED]
    final = result.final_pose
    assert math.hypot(*final[:2]) > 100.0  # it did go somewhere

"""The simulator (devices/simulator/) is deterministic in its seeds, and only in them."""

from __future__ import annotations

from trimouse.devices.simulator import (
    FaultConfig,
    SimConfig,
    build_scenario,
    simulate,
)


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

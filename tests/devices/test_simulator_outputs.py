"""What a simulated run gives out: its report source, and the files of ``trimouse simulate``."""

from __future__ import annotations

import numpy as np
import pytest
from simulated_counts import MIXED
from trimouse.devices.simulator import (
    FaultConfig,
    Interval,
    SimConfig,
    SimulatorSource,
    simulate,
)
from trimouse.devices.source import ReportSource
from trimouse.estimator.records import Report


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

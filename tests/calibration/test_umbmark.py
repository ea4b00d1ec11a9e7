"""UMBmark (Borenstein and Feng): centres of gravity and E_max, and the command."""

from __future__ import annotations

import math
from pathlib import Path

import pytest
from conftest import run_trimouse
from figures import assert_figure
from trimouse.calibration.umbmark import return_error, umbmark_from_errors

from trimouse.umbmark_plot import plot_umbmark


def test_e_max_against_hand_calculation() -> None:
    cw = [(10.0, -4.0), (12.0, -6.0), (8.0, -5.0), (11.0, -3.0), (9.0, -7.0)]
    ccw = [(-2.0, 1.0), (-1.0, 3.0), (-3.0, 2.0), (0.0, 2.0), (-4.0, 2.0)]
    result = umbmark_from_errors(cw, ccw)
    # by hand: cw c.g. = (50/5, -25/5) = (10, -5), r = sqrt(125) = 11.180;
    # ccw c.g. = (-10/5, 10/5) = (-2, 2), r = sqrt(8) = 2.828; E_max = 11.180
    assert result.cg_cw == pytest.approx((10.0, -5.0))
    assert result.cg_ccw == pytest.approx((-2.0, 2.0))
    assert result.r_cg_cw == pytest.approx(math.sqrt(125.0))
    assert result.r_cg_ccw == pytest.approx(math.sqrt(8.0))
    assert result.e_max_mm == pytest.approx(11.18034, abs=1e-5)


def test_return_error_is_estimate_minus_truth() -> None:
    assert return_error((5.0, -2.0, 6.3), (1.0, 1.0, 6.28)) == (4.0, -3.0)


def test_needs_both_directions() -> None:
    with pytest.raises(ValueError):
        umbmark_from_errors([(1.0, 1.0)], [])


def test_plot_written(tmp_path: Path) -> None:
    result = umbmark_from_errors([(1.0, 2.0), (2.0, 1.0)], [(-1.0, 0.5), (-2.0, 0.0)])
    out = tmp_path / "umb.png"
    plot_umbmark(result, out)
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def _small_square(out: Path, direction: int, seed: int) -> None:
    from trimouse.devices import simulator as sim
    from trimouse.devices.reports_csv import write_reports_csv
    from trimouse.devices.tum import write_tum
    from trimouse.estimator.params_toml import save_params

    moves = []
    for _ in range(4):
        moves += [sim.translate(400.0, pause_after_s=0.1),
                  sim.spin(direction * math.pi / 2, pause_after_s=0.1)]
    scenario = sim.Scenario("square", tuple(moves), lead_in_s=0.1, lead_out_s=0.1)
    config = sim.SimConfig(robot_seed=7)
    result = sim.simulate(scenario, config, seed)
    out.mkdir(parents=True)
    write_reports_csv(out / "reports.csv", result.reports)
    write_tum(out / "truth.tum", result.truth)
    save_params(out / "params.toml", result.nominal_params)


def test_cli_umbmark_on_small_squares(tmp_path: Path) -> None:
    _small_square(tmp_path / "cw", -1, 1)
    _small_square(tmp_path / "ccw", +1, 2)
    plot = tmp_path / "plot.png"
    proc = run_trimouse("umbmark", tmp_path / "cw", tmp_path / "ccw", "--params",
                        tmp_path / "cw" / "params.toml", "--method", "thesis", "--plot", plot)
    assert proc.returncode == 0, proc.stderr
    assert "E_max" in proc.stdout and "centre of gravity cw" in proc.stdout
    assert_figure(plot, ["return error x (mm)", "return error y (mm)"])


def test_cli_umbmark_missing_run_exit_2(tmp_path: Path, nominal_params_file: Path) -> None:
    proc = run_trimouse("umbmark", tmp_path / "nothing", "--params", nominal_params_file)
    assert proc.returncode == 2 and "no such file" in proc.stderr

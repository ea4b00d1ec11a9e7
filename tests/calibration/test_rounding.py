"""Which way the mice round, measured from a drive's reversals (calibration/rounding.py),
and ``trimouse params rounding``.

The measurement is checked on counts made here, independently of the simulator: a rigid
motion's exact axis travel, read by a mouse written in this file whose dead band is any
value (1 toward zero, 0 rounding down, 0.5 between), then on the simulator's drives and
through the command."""

from __future__ import annotations

import tomllib
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from conftest import run_trimouse
from trimouse.calibration.rounding import (
    DOWN,
    TOWARD_ZERO,
    UNDECIDED,
    Rounding,
    measure_rounding,
)
from trimouse.estimator.kinematics import Geometry, twist_jacobian
from trimouse.estimator.params import RobotParams, nominal
from trimouse.estimator.params_toml import load_params
from trimouse.estimator.records import FrameBatch

POLL_S = 0.001
FRAME_POLLS = 8


def _twist(t: np.ndarray) -> np.ndarray:
    """(T, 3) a body twist (mm/s, mm/s, rad/s) whose components reverse at unrelated times."""
    return np.column_stack([
        300.0 * np.sin(2 * np.pi * 0.31 * t) + 80.0 * np.sin(2 * np.pi * 1.3 * t),
        250.0 * np.sin(2 * np.pi * 0.23 * t + 1.0),
        2.0 * np.sin(2 * np.pi * 0.17 * t + 2.0) + 0.8 * np.sin(2 * np.pi * 0.9 * t),
    ])


def _mouse(travel: np.ndarray, dead_band: float) -> np.ndarray:
    """Cumulative reports of a mouse whose remainder stays in [0, 1) moving up and in
    [-dead_band, 1 - dead_band) after moving down (1: truncation toward zero; 0: floor)."""
    reported = np.empty_like(travel)
    c = 0.0
    for k, x in enumerate(travel):
        rest = x - c
        if rest >= 1.0:
            c += np.floor(rest)
        elif rest < -dead_band:
            c += np.floor(rest + dead_band)
        reported[k] = c
    return reported


def _drive(params: RobotParams, dead_band: float, seconds: float = 60.0,
           phase_seed: int = 0) -> FrameBatch:
    """Frames of 8 polls of three mice on a rigid body, none of the floor's noise."""
    t = np.arange(int(seconds / POLL_S)) * POLL_S
    pose_travel = np.cumsum(_twist(t), axis=0) * POLL_S  # the body twist's integral
    hv = twist_jacobian(Geometry.from_params(params))
    phases = np.random.default_rng(phase_seed).uniform(0.0, 1.0, 6)
    travel = pose_travel @ hv.T + phases  # (T, 6) counts, rigid by construction
    reported = np.column_stack([_mouse(travel[:, a], dead_band) for a in range(6)])
    at_frame_ends = reported[FRAME_POLLS - 1::FRAME_POLLS]
    counts = np.diff(at_frame_ends, axis=0, prepend=0.0)
    n = counts.shape[0]
    t_end = (np.arange(n) + 1) * FRAME_POLLS * POLL_S
    return FrameBatch(t_end - FRAME_POLLS * POLL_S, t_end, counts, np.ones((n, 3), bool),
                      np.full((n, 3), FRAME_POLLS, np.int64), np.full((n, 3), POLL_S))


@pytest.fixture(scope="module")
def params() -> RobotParams:
    return nominal(60.0, 400.0)


@pytest.mark.parametrize(("dead_band", "named"), [(1.0, TOWARD_ZERO), (0.0, DOWN),
                                                   (0.5, UNDECIDED)])
def test_the_slope_is_the_mice_dead_band(params: RobotParams, dead_band: float,
                                         named: Rounding) -> None:
    m = measure_rounding([_drive(params, dead_band)], params)
    assert m.reversals_used >= 50
    assert m.dead_band_counts == pytest.approx(dead_band, abs=0.12)
    assert m.std_counts < 0.06
    assert m.rounding == named  # 0.5 is neither rounding: both are rejected
    assert m.setting == {TOWARD_ZERO: 1.0, DOWN: 0.0, UNDECIDED: None}[named]


def test_drives_pool_and_a_sensor_absent_breaks_no_window(params: RobotParams) -> None:
    one = measure_rounding([_drive(params, 1.0, 30.0)], params)
    two = measure_rounding([_drive(params, 1.0, 30.0), _drive(params, 1.0, 30.0, 1)], params)
    assert two.reversals_used > 1.5 * one.reversals_used
    assert two.std_counts < one.std_counts
    batch = _drive(params, 1.0, 30.0)
    gap = np.zeros(len(batch), bool)
    gap[::40] = True  # sensor 2 drops out of one frame in 40
    batch.present[gap, 1] = False
    batch.counts[gap, 2:4] = 0.0
    holed = measure_rounding([batch], params)
    assert 0 < holed.reversals_used < one.reversals_used
    # a window over a lost frame would miss sensor 2's counts there: tens of counts off
    assert holed.dead_band_counts == pytest.approx(1.0, abs=0.15)
    assert holed.rounding == TOWARD_ZERO


def test_a_floor_whose_texture_hides_a_count_is_undecided(params: RobotParams) -> None:
    carpet = replace(params, estimator=replace(params.estimator,
                                               distance_noise_mm_per_sqrt_m=50.0))
    m = measure_rounding([_drive(params, 1.0, 30.0)], carpet)
    assert m.reversals_seen > 50 and m.reversals_used == 0
    assert m.rounding == UNDECIDED and m.setting is None
    assert "undecided" in m.summary() and "texture" in m.summary()


@pytest.mark.parametrize(("flag", "value"), [((), 1.0), (("--round-down",), 0.0)])
def test_command_measures_the_simulated_mice(tmp_path: Path, flag: tuple, value: float
                                             ) -> None:
    """GIVEN an agile drive on the smooth floor with the simulator's mice (toward zero) or
    mice that round down; WHEN ``trimouse params rounding`` reads it; THEN it names the
    rounding and writes the parameters with the setting, the input untouched."""
    sim = tmp_path / "sim"
    done = run_trimouse("simulate", "agile", "--surface", "smooth", "--seed", "3",
                        "--out", sim, *flag)
    assert done.returncode == 0, done.stderr
    given = (sim / "params.toml").read_bytes()
    out = tmp_path / "measured.toml"
    done = run_trimouse("params", "rounding", sim / "reports.csv", "--params",
                        sim / "params.toml", "--out", out)
    assert done.returncode == 0, done.stderr
    assert done.stdout.startswith(f"rounding: {(TOWARD_ZERO if value else DOWN).value} (")
    assert f"reversal_dead_band_counts = {value:g}" in done.stdout
    assert ("set it to 0" in done.stderr) == (value == 0.0)
    assert load_params(out).estimator.reversal_dead_band_counts == value
    assert tomllib.loads(out.read_text())["robot"] == tomllib.loads(given.decode())["robot"]
    assert (sim / "params.toml").read_bytes() == given


def test_command_undecided_writes_nothing(tmp_path: Path, nominal_params_file: Path) -> None:
    log = tmp_path / "still.csv"
    log.write_text("t,sensor,dx,dy\n" + "".join(f"{0.001 * k:.3f},{1 + k % 3},0,0\n"
                                                 for k in range(300)))
    out = tmp_path / "out.toml"
    done = run_trimouse("params", "rounding", log, "--params", nominal_params_file,
                        "--out", out)
    assert done.returncode == 0
    assert done.stdout.startswith("rounding: undecided (no reversal usable of 0 seen")
    assert f"{out} not written" in done.stderr
    assert not out.exists()


def test_command_bad_log_is_one_line_exit_2(tmp_path: Path, nominal_params_file: Path) -> None:
    log = tmp_path / "bad.csv"
    log.write_text("t,sensor,dx,dy\n0.001,1,0,0\n0.002,7,1,0\n")
    done = run_trimouse("params", "rounding", log, "--params", nominal_params_file)
    assert done.returncode == 2
    assert "bad.csv:3: sensor:" in done.stderr
    assert len(done.stderr.strip().splitlines()) == 1 and "Traceback" not in done.stderr

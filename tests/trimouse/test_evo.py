"""evo, the odometry-scoring tool robot builders use, reads trimouse's TUM files and the
simulator's truth, matches every estimated pose to a true one of the same time, and gives
trimouse's own ATE; the README's evo commands run as written."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest
from conftest import run_trimouse
from trimouse.estimator.params_toml import load_params

evo_sync = pytest.importorskip("evo.core.sync", reason="evo is in the test extra")
from evo.core import metrics  # noqa: E402
from evo.tools import file_interface  # noqa: E402

README = (Path(__file__).resolve().parents[2] / "README.md").read_text()
SAME_TIME_S = 1e-6  # TUM times are written to the nanosecond


def _simulate(out: Path, *flags: str) -> None:
    result = run_trimouse("simulate", "arc", "--out", out, *flags)
    assert result.returncode == 0, result.stderr


def _matched(truth: Path, estimate: Path) -> tuple:
    ref = file_interface.read_tum_trajectory_file(str(truth))
    est = file_interface.read_tum_trajectory_file(str(estimate))
    ref_matched, est_matched = evo_sync.associate_trajectories(ref, est, max_diff=SAME_TIME_S)
    return est.num_poses, ref_matched, est_matched


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """An arc simulated and replayed by the EKF, as the README's 'Studying a run' does."""
    run = tmp_path_factory.mktemp("evo") / "run"
    _simulate(run)
    result = run_trimouse(
        "replay", run / "reports.csv", "--params", run / "params.toml", "--out", run / "ekf.tum"
    )
    assert result.returncode == 0, result.stderr
    return run


def test_evo_matches_every_estimated_pose_and_gives_trimouses_ate(run_dir: Path) -> None:
    n_estimated, ref, est = _matched(run_dir / "truth.tum", run_dir / "ekf.tum")
    assert n_estimated > 1000 and est.num_poses == n_estimated

    ape = metrics.APE(metrics.PoseRelation.translation_part)
    ape.process_data((ref, est))
    evo_ate_mm = 1000.0 * ape.get_statistic(metrics.StatisticsType.rmse)

    # trimouse's own ATE: tune-gate's, at the false-alarm probability replay used
    pfa = load_params(run_dir / "params.toml").estimator.gate_false_alarm_prob
    table = run_dir / "gate.csv"
    result = run_trimouse(
        "tune-gate", run_dir / "reports.csv", "--params", run_dir / "params.toml",
        "--pfa", repr(pfa), "--csv", table,
    )  # fmt: skip
    assert result.returncode == 0, result.stderr
    header, row = table.read_text().splitlines()
    trimouse_ate_mm = float(dict(zip(header.split(","), row.split(","), strict=True))["ate_mm"])
    assert trimouse_ate_mm > 0.5  # a real error, not two empty paths
    assert evo_ate_mm == pytest.approx(trimouse_ate_mm, abs=1e-3)


def test_a_truth_at_another_rate_than_the_frames_leaves_poses_unmatched(
    run_dir: Path, tmp_path: Path
) -> None:
    _simulate(tmp_path / "run100", "--truth-rate", "100")
    n_estimated, _, est = _matched(tmp_path / "run100" / "truth.tum", run_dir / "ekf.tum")
    # 10 ms truth against 8 ms frames: only every fifth frame's time is a truth time
    assert est.num_poses == pytest.approx(n_estimated / 5, abs=2)


def test_a_truth_rate_that_misses_the_simulator_grid_is_refused(tmp_path: Path) -> None:
    result = run_trimouse("simulate", "arc", "--out", tmp_path / "r", "--truth-rate", "300")
    assert result.returncode == 2
    assert result.stderr.strip().splitlines() == [
        "trimouse simulate: <input>: --truth-rate: 1 / 300 Hz is not a whole number of the "
        "simulator's 0.1 ms steps"
    ]
    assert not (tmp_path / "r").exists()


def test_the_readmes_evo_commands_run(run_dir: Path) -> None:
    commands = [
        line.split("#")[0].split() for line in README.splitlines() if line.startswith("    evo_")
    ]
    assert {c[0] for c in commands} >= {"evo_ape", "evo_rpe"}
    for command in commands:
        argv = [str(Path(sys.executable).parent / command[0]), *command[1:]]
        result = subprocess.run(
            argv, cwd=run_dir.parent, capture_output=True, text=True, timeout=120
        )
        assert result.returncode == 0, (command, result.stderr)
        assert "rmse" in result.stdout, result.stdout

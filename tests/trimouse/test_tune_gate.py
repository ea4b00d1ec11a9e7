"""``trimouse tune-gate LOG...``: the false-alarm probability swept over simulated labelled
logs, replays shared where exact, the thesis's rule beside, a recommendation, the curves,
and the same results from a real Dask cluster."""

from __future__ import annotations

import csv
import math
from pathlib import Path

import pytest
from conftest import run_trimouse
from trimouse.estimator.params_toml import load_params

BURST = (2, 0.5, 0.7)  # sensor, start s, end s
LIFTOFF = (1, 1.2, 1.3)


@pytest.fixture(scope="module")
def drives(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    """A 1 m run of one robot with a burst on sensor 2 and a lift-off of sensor 1, and a
    fault-free run of the same robot."""
    root = tmp_path_factory.mktemp("drives")
    faulty, clean = root / "faulty", root / "clean"
    for out, seed, faults in (
        (faulty, "1", ["--burst", "{}:{}:{}".format(*BURST),
                       "--liftoff", "{}:{}:{}".format(*LIFTOFF)]),
        (clean, "2", []),
    ):  # fmt: skip
        made = run_trimouse("simulate", "straight", "--out", out, "--robot-seed", "0",
                            "--seed", seed, *faults)  # fmt: skip
        assert made.returncode == 0, made.stderr
    return faulty, clean


def _rows(path: Path) -> list[dict[str, str]]:
    with path.open() as handle:
        return list(csv.DictReader(handle))


def _tune(*args: object) -> tuple[str, list[dict[str, str]]]:
    out = Path(str(args[-1]))
    result = run_trimouse("tune-gate", *args[:-1], "--csv", out)
    assert result.returncode == 0, result.stderr
    return result.stdout, _rows(out)


def _scores(row: dict[str, str]) -> dict[str, str]:
    """A row without the fields that say how it was found (its probability, its replays)."""
    return {k: v for k, v in row.items() if k not in ("pfa", "replayed_logs")}


def test_sweep_scores_the_labelled_frames_and_recommends_by_its_stated_rule(
    drives: tuple[Path, Path], tmp_path: Path
) -> None:
    faulty, clean = drives
    logs = (faulty / "reports.csv", clean / "reports.csv")
    stdout, rows = _tune(*logs, "--params", faulty / "params.toml", "--pfa", "1e-6,1e-2",
                         "--mm", "0.1,0.5,5", tmp_path / "t.csv")  # fmt: skip
    parity = rows
    assert [float(r["pfa"]) for r in rows] == [1e-6, 1e-2]
    # the faulty frames are those the simulation.json's intervals cover, whatever the gate
    period = load_params(faulty / "params.toml").estimator.frame_period_s
    labelled = (BURST[2] - BURST[1] + LIFTOFF[2] - LIFTOFF[1]) / period
    for row in rows:
        assert abs(int(row["fault_frames"]) - labelled) <= 4, row
        guard = int(row["guard_frames"])
        assert 4 <= guard <= 6  # 20 ms after each of the two faults: 2 or 3 frames of 8 ms
        assert int(row["fault_frames"]) + int(row["clean_frames"]) + guard == int(row["moving"])
        assert int(row["detected"]) <= int(row["fault_frames"])
        assert float(row["ate_mm"]) > 0.0  # truth.tum beside each log
    # a lower threshold alarms at least as often on the fault-free frames
    assert int(parity[1]["false_alarms"]) >= int(parity[0]["false_alarms"])
    # the thesis's distance rule at each --mm limit: its own limit named, and a wider limit
    # alarming less (each row its own replays at that limit)
    rules = {x.split()[0]: x for x in stdout.splitlines() if x.lstrip().startswith("±")}
    assert list(rules) == ["±0.1", "±0.5", "±5"], stdout
    assert rules["±0.5"].endswith("(the thesis's rule, its limit)")
    assert rules["±5"].endswith("(the thesis's rule)")
    # its alarm rate, isolations, coast, detection, named, false alarms, ATE, end, replays
    values = {mm: x.split("(")[0].split()[2:] for mm, x in rules.items()}
    thesis = values["±0.5"]
    assert len(thesis) == 9 and 0.0 <= float(thesis[3]) <= 1.0 and float(thesis[6]) > 0.0
    assert float(values["±0.1"][0]) > float(values["±0.5"][0]) > float(values["±5"][0])
    assert "6 for the distance rule" in stdout  # 2 logs x 3 limits
    # the recommendation follows the rule it prints
    (line,) = [x for x in stdout.splitlines() if x.startswith("recommended: ")]
    chosen = float(line.split("=")[1].split(":")[0])
    ok = [
        float(r["pfa"]) for r in parity
        if int(r["false_alarms"]) / int(r["clean_frames"]) <= 1.5 * float(r["pfa"])
        and int(r["detected"]) / int(r["fault_frames"]) >= 0.99
    ]  # fmt: skip
    assert ok and chosen == max(ok), (ok, stdout)
    assert "the largest probability whose false-alarm rate" in line


def test_a_row_taken_from_a_shared_replay_is_what_its_own_replay_gives(
    drives: tuple[Path, Path], tmp_path: Path
) -> None:
    faulty, _ = drives
    log, params = faulty / "reports.csv", faulty / "params.toml"
    # 1e-6 and 2e-6: thresholds no tested frame of this run falls between (exact from one
    # replay); 1e-2: a threshold some fault-free frames exceed (its own replay)
    stdout, rows = _tune(log, "--params", params, "--pfa", "1e-6,2e-6,1e-2", tmp_path / "a.csv")
    assert [r["replayed_logs"] for r in rows[:3]] == ["1", "0", "1"], stdout
    assert "0.01: re-run" in stdout and "2e-06: re-run" not in stdout
    for i, p in ((1, "2e-6"), (2, "1e-2")):
        _, alone = _tune(log, "--params", params, "--pfa", p, tmp_path / f"{p}.csv")
        assert alone[0]["replayed_logs"] == "1"
        assert _scores(alone[0]) == _scores(rows[i])
    # the shared row differs from the re-run one: the sharing is not vacuous
    assert _scores(rows[1]) != _scores(rows[2])


def test_plot_writes_the_roc_and_error_curves_as_png_and_svg_with_units(
    drives: tuple[Path, Path], tmp_path: Path
) -> None:
    faulty, _ = drives
    prefix = tmp_path / "curves" / "gate"
    result = run_trimouse("tune-gate", faulty / "reports.csv", "--params", faulty / "params.toml",
                          "--pfa", "1e-4,1e-2", "--plot", prefix)  # fmt: skip
    assert result.returncode == 0, result.stderr
    for kind, labels in (
        ("roc", ["false-alarm rate (alarms per fault-free moving frame)",
                 "detection rate (% of faulty frames)", "thesis's distance rule (labels: mm)",
                 "±0.5"]),
        ("error", ["false-alarm probability per frame", "position error (mm)"]),
    ):  # fmt: skip
        assert Path(f"{prefix}_{kind}.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
        svg = Path(f"{prefix}_{kind}.svg").read_text()
        for label in labels:
            assert label in svg, (kind, label)


def test_several_logs_with_one_truth_are_refused(drives: tuple[Path, Path]) -> None:
    faulty, clean = drives
    result = run_trimouse("tune-gate", faulty / "reports.csv", clean / "reports.csv",
                          "--params", faulty / "params.toml", "--truth",
                          faulty / "truth.tum")  # fmt: skip
    assert result.returncode == 2
    assert result.stderr.strip().splitlines() == [
        "trimouse tune-gate: --truth: one trajectory for several logs (put a truth.tum "
        "beside each)"
    ]


def test_a_dask_cluster_gives_what_the_local_processes_give(
    drives: tuple[Path, Path], tmp_path: Path
) -> None:
    distributed = pytest.importorskip("dask.distributed")
    faulty, clean = drives
    args = [faulty / "reports.csv", clean / "reports.csv", "--params", faulty / "params.toml",
            "--pfa", "1e-6,1e-3,1e-2"]  # fmt: skip
    local_out, local = _tune(*args, "--jobs", "2", tmp_path / "local.csv")
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                  dashboard_address=":0") as cluster:  # fmt: skip
        dask_out, on_dask = _tune(*args, "--scheduler", cluster.scheduler_address,
                                  tmp_path / "dask.csv")  # fmt: skip
    assert on_dask == local and len(local) == 3
    assert dask_out == local_out
    assert not math.isnan(float(local[0]["ate_mm"]))


def test_a_scheduler_that_is_not_there_is_refused_in_one_line(
    drives: tuple[Path, Path],
) -> None:
    pytest.importorskip("dask.distributed")
    faulty, _ = drives
    result = run_trimouse("tune-gate", faulty / "reports.csv", "--params",
                          faulty / "params.toml", "--scheduler", "tcp://127.0.0.1:9")  # fmt: skip
    assert result.returncode == 2
    (line,) = result.stderr.strip().splitlines()
    assert line.startswith("trimouse tune-gate: --scheduler: no Dask scheduler at tcp://127.0.0.1:9")

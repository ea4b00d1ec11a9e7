"""The gate sweep's branches: each probability's row is what its own replay gives, in
process and by ``trimouse replay`` with that probability; a forked estimator steps as a
fresh one at its probability, and the copy leaves the original alone."""

from __future__ import annotations

import json
import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from conftest import run_trimouse
from trimouse.devices.tum import read_tum
from trimouse.estimator.params_toml import load_params, save_params
from trimouse.estimator.step_batch import run_batch

from trimouse.estimator_fork import copy_estimator, set_false_alarm_prob
from trimouse.gate_labels import LabelledLog, ReplayJob
from trimouse.gate_scores import Rows, replay
from trimouse.gate_sweep import first_differences, frame_rows, sweep_log

PROBABILITIES = (1e-6, 1e-5, 1e-4, 1e-3, 3e-3, 1e-2)


@pytest.fixture(scope="module")
def labelled(tmp_path_factory: pytest.TempPathFactory) -> list[Path]:
    """Two 2 m runs of one robot with random-reading bursts (2 Hz per sensor)."""
    root = tmp_path_factory.mktemp("labelled")
    runs = []
    for seed in ("1", "2"):
        out = root / f"run{seed}"
        made = run_trimouse("simulate", "straight", "--out", out, "--robot-seed", "0",
                            "--seed", seed, "--faults", "2")  # fmt: skip
        assert made.returncode == 0, made.stderr
        runs.append(out)
    return runs


def _job(run: Path, method: str = "ekf", pfa: float = 1e-6) -> ReplayJob:
    return ReplayJob(str(run / "reports.csv"), str(run / "params.toml"), method, "parity", pfa,
                     str(run / "truth.tum"), 0.02)  # fmt: skip


@pytest.mark.parametrize(("method", "probabilities", "logs"),
                         [("ekf", PROBABILITIES, 2), ("lsq", (1e-6, 2e-6, 1e-2), 1)])
def test_every_row_of_the_sweep_is_what_a_fresh_replay_at_its_probability_gives(
    labelled: list[Path], method: str, probabilities: tuple[float, ...], logs: int
) -> None:
    branches, forks = [], []
    for run in labelled[:logs]:
        job = _job(run, method)
        # chunks of 32 frames: many checks, so forks inside and at the edges of chunks
        found = sweep_log(job, probabilities, chunk_frames=32)
        for p in probabilities:
            alone = replay(replace(job, pfa=p))
            assert replace(found.scores[p], replayed_logs=1) == alone, (run, p)
        branches.append(found.replays)
        forks += found.disagreements.values()
        assert found.frames_stepped <= len(probabilities) * found.frames
    # not vacuous: probabilities shared a replay on some log, and forked mid-log
    assert min(branches) < len(probabilities) and max(branches) > 1, branches
    assert forks and min(forks) > 0


def _same(a: object, b: object, where: str) -> None:
    """``a`` and ``b`` equal to the bit, attribute by attribute (NaN equal to NaN)."""
    assert type(a) is type(b), where
    if isinstance(a, np.ndarray):
        assert a.dtype == b.dtype and a.shape == b.shape, where  # type: ignore[union-attr]
        assert np.array_equal(a, b, equal_nan=a.dtype.kind == "f"), where  # type: ignore[arg-type]
        assert a.flags.writeable == b.flags.writeable, where  # type: ignore[union-attr]
    elif isinstance(a, float):
        assert a == b or (math.isnan(a) and math.isnan(b)), where  # type: ignore[arg-type]
    elif isinstance(a, tuple | list):
        assert len(a) == len(b), where  # type: ignore[arg-type]
        for i, (x, y) in enumerate(zip(a, b, strict=True)):  # type: ignore[call-overload]
            _same(x, y, f"{where}[{i}]")
    elif isinstance(a, dict):
        assert a.keys() == b.keys(), where  # type: ignore[union-attr]
        for key in a:
            _same(a[key], b[key], f"{where}[{key!r}]")  # type: ignore[index]
    elif type(a).__module__.startswith("trimouse.") and hasattr(a, "__dict__"):
        _same(vars(a), vars(b), where)
    else:
        assert a == b, where


def _state(estimator: object) -> dict[str, object]:
    """The estimator's attributes, the EKF batch path's scratch arrays left out (written
    before they are read in every call: what they hold between calls is no state)."""
    state = dict(vars(estimator))
    if "_batch_constants" in state:
        state["_batch_constants"] = state["_batch_constants"][0]  # type: ignore[index]
    return state


@pytest.mark.parametrize("method", ["ekf", "lsq"])
def test_a_forked_estimator_is_a_fresh_one_at_its_probability_and_its_original_untouched(
    labelled: list[Path], method: str
) -> None:
    log = LabelledLog.read(_job(labelled[0], method))
    frames = log.frames[0]
    start = float(frames.t_start_s[0])
    low, high = 1e-6, 1e-2
    fork_at = 20  # the drive's first frames: no statistic between the two thresholds yet
    before = frame_rows(frames, slice(0, fork_at))
    after = frame_rows(frames, slice(fork_at, None))
    original, fresh = log.estimator(low, start), log.estimator(high, start)
    rows = Rows.of(run_batch(original, before))
    assert not first_differences(rows, low, [high]), "the two part before the fork"
    _same(replace(Rows.of(run_batch(fresh, before)), threshold=rows.threshold), rows, "rows")
    forked = copy_estimator(original)
    set_false_alarm_prob(forked, high)
    _same(_state(forked), _state(fresh), "state at the fork")
    forked_rows, fresh_rows = run_batch(forked, after), run_batch(fresh, after)
    _same(vars(forked_rows), vars(fresh_rows), "rows after the fork")
    _same(_state(forked), _state(fresh), "state at the end")
    # they do part after the fork (the test is not vacuous), and the original, stepped
    # after its copy, is what a fresh one at its probability gives
    assert first_differences(Rows.of(fresh_rows), high, [low])
    untouched = log.estimator(low, start)
    run_batch(untouched, before)
    _same(vars(run_batch(original, after)), vars(run_batch(untouched, after)), "original")


def _gate_log_counts(path: Path) -> dict[str, object]:
    decisions, sensors = [], []
    for line in path.read_text().splitlines():
        row = json.loads(line)
        decisions.append(row["decision"])
        sensors.append(row["sensor"])
    alarm = [d in ("isolate", "coast") for d in decisions]
    return {
        "moving": sum(d != "idle" for d in decisions),
        "alarms": sum(alarm),
        "coast": decisions.count("coast"),
        "isolated": [sum(d == "isolate" and s == j for d, s in zip(decisions, sensors,
                                                                    strict=True))
                     for j in (1, 2, 3)],
    }  # fmt: skip


def test_the_command_s_table_is_what_trimouse_replay_gives_at_each_probability(
    labelled: list[Path], tmp_path: Path
) -> None:
    run = labelled[0]
    table = tmp_path / "sweep.csv"
    pfas = "3e-6,1e-5,1e-2"  # one branch, one sharing it, one forked mid-log
    swept = run_trimouse("tune-gate", run / "reports.csv", "--params", run / "params.toml",
                         "--pfa", pfas, "--csv", table)  # fmt: skip
    assert swept.returncode == 0, swept.stderr
    header, *lines = table.read_text().splitlines()
    rows = [dict(zip(header.split(","), line.split(","), strict=True)) for line in lines]
    assert [r["replayed_logs"] for r in rows] == ["1", "0", "1"], swept.stdout
    truth = read_tum(run / "truth.tum")
    for row in rows:
        params = tmp_path / f"params-{row['pfa']}.toml"
        base = load_params(run / "params.toml")
        tuned = replace(base.estimator, gate_false_alarm_prob=float(row["pfa"]))
        save_params(params, replace(base, estimator=tuned))
        out, gate_log = tmp_path / f"{row['pfa']}.tum", tmp_path / f"{row['pfa']}.jsonl"
        alone = run_trimouse("replay", run / "reports.csv", "--params", params, "--out", out,
                             "--gate-log", gate_log)  # fmt: skip
        assert alone.returncode == 0, alone.stderr
        counts = _gate_log_counts(gate_log)
        assert counts == {
            "moving": int(row["moving"]),
            "alarms": int(row["alarms"]),
            "coast": int(row["coast"]),
            "isolated": [int(row[f"isolated_{j}"]) for j in (1, 2, 3)],
        }, row
        poses = read_tum(out)
        t = poses[:, 0]
        err = np.hypot(poses[:, 1] - np.interp(t, truth[:, 0], truth[:, 1]),
                       poses[:, 2] - np.interp(t, truth[:, 0], truth[:, 2]))  # fmt: skip
        assert math.sqrt(np.mean(err**2)) == pytest.approx(float(row["ate_mm"]), abs=1e-5)

"""Several logs in one ``trimouse replay``: one file per log in the ``--out`` directory
(and in the sidecars' directories), replayed in processes, each file what a replay of
that log alone writes; a bad log refused as alone, the other logs' files whole."""

from __future__ import annotations

from pathlib import Path

import pytest
from conftest import run_trimouse
from trimouse.devices.reports_csv import write_reports_csv
from trimouse.devices.simulator import SimConfig, simulate
from trimouse.estimator.params_toml import save_params


def _logs(tmp_path: Path, n: int) -> tuple[list[Path], Path]:
    logs = []
    for seed in range(n):
        result = simulate("arc", SimConfig.for_surface("flat"), seed)
        log = tmp_path / f"drive{seed}.csv"
        write_reports_csv(log, result.reports)
        logs.append(log)
    params = tmp_path / "params.toml"
    save_params(params, result.true_params)
    return logs, params


def test_several_logs_give_the_files_each_alone_gives(tmp_path: Path) -> None:
    # GIVEN three simulated drives
    logs, params = _logs(tmp_path, 3)
    # WHEN they are replayed in one command, in two processes, with the gate log
    out, gates = tmp_path / "out", tmp_path / "gates"
    result = run_trimouse(
        "replay", *logs, "--params", params, "--out", out, "--gate-log", gates, "--jobs", "2"
    )
    assert result.returncode == 0, result.stderr
    # THEN each log has its trajectory and gate log, as its own replay writes them
    for log in logs:
        alone, alone_gates = tmp_path / f"{log.stem}.alone.tum", tmp_path / f"{log.stem}.g"
        single = run_trimouse(
            "replay", log, "--params", params, "--out", alone, "--gate-log", alone_gates
        )
        assert single.returncode == 0, single.stderr
        assert (out / f"{log.stem}.tum").read_text() == alone.read_text()
        assert (gates / f"{log.stem}.gates.jsonl").read_text() == alone_gates.read_text()
        # and its summary line names it
        assert f"{log}: " in result.stderr


def test_a_bad_log_among_several_is_refused_and_the_others_written_whole(tmp_path: Path) -> None:
    logs, params = _logs(tmp_path, 2)
    bad = tmp_path / "bad.csv"
    bad.write_text("t,sensor,dx,dy\n0.001,1,3,-2\n0.002,4,1,0\n")
    out = tmp_path / "out"
    result = run_trimouse("replay", logs[0], bad, "--params", params, "--out", out)
    assert result.returncode == 2
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and f"{bad}:3: sensor:" in lines[0], result.stderr
    assert "Traceback" not in result.stderr
    assert not (out / "bad.tum").exists()
    assert not any(p.name.startswith(".") for p in out.iterdir())  # no temporaries left


def test_logs_of_the_same_name_are_refused_before_any_work(tmp_path: Path) -> None:
    logs, params = _logs(tmp_path, 1)
    other = tmp_path / "sub"
    other.mkdir()
    twin = other / logs[0].name
    twin.write_bytes(logs[0].read_bytes())
    out = tmp_path / "out"
    result = run_trimouse("replay", logs[0], twin, "--params", params, "--out", out)
    assert result.returncode == 2
    assert "several logs named drive0" in result.stderr and "Traceback" not in result.stderr
    assert not out.exists()


def test_several_logs_on_a_dask_cluster_give_the_local_pools_files(tmp_path: Path) -> None:
    distributed = pytest.importorskip("dask.distributed", reason="dask is in the test extra")
    # GIVEN two simulated drives replayed by two local processes
    logs, params = _logs(tmp_path, 2)
    local = tmp_path / "local"
    result = run_trimouse("replay", *logs, "--params", params, "--out", local, "--jobs", "2")
    assert result.returncode == 0, result.stderr
    # WHEN the same logs are replayed on a real two-worker cluster
    on_dask = tmp_path / "dask"
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                  dashboard_address=":0") as cluster:  # fmt: skip
        result = run_trimouse("replay", *logs, "--params", params, "--out", on_dask,
                              "--scheduler", cluster.scheduler_address)  # fmt: skip
    assert result.returncode == 0, result.stderr
    # THEN the files are the same, character for character
    for log in logs:
        name = f"{log.stem}.tum"
        assert (on_dask / name).read_text() == (local / name).read_text()


def test_a_replay_scheduler_that_is_not_there_is_one_line_and_exit_2(tmp_path: Path) -> None:
    pytest.importorskip("dask.distributed", reason="dask is in the test extra")
    logs, params = _logs(tmp_path, 1)
    result = run_trimouse("replay", *logs, "--params", params, "--out", tmp_path / "t.tum",
                          "--scheduler", "tcp://127.0.0.1:9")  # fmt: skip
    assert result.returncode == 2
    (line,) = result.stderr.strip().splitlines()
    assert "--scheduler" in line and "no Dask scheduler at tcp://127.0.0.1:9" in line
    assert not (tmp_path / "t.tum").exists()

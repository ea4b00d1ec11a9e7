"""The motion run read back: each run's recording, its replay on the host, the live
trajectory and pose lines, their errors against the truth and against the run's
baseline, and the figures written to ``errors.json`` in the workdir."""

from __future__ import annotations

import json
import subprocess
from pathlib import Path

import numpy as np
from trimouse.devices.recording import RecordingSource
from trimouse.devices.simulator import SimulationResult
from trimouse.devices.tum import read_tum
from trimouse.estimator.records import Report

from .disturbance import late_deliveries
from .guest_files import MOUSE_OF_SENSOR
from .motion_plan import METHOD, slowed_reports
from .motion_scenario import RUNS
from .pose_errors import host_replay, pose_errors, shift_reports
from .prerequisites import REPO, guest_python
from .timeline import shift_at


def analyse_motion_run(r: dict, work: Path) -> dict:
    """Add to the scenario's ``r`` what the tests check: per run its recording's items,
    gaps and statistics, late deliveries, replay, live trajectory and poses, their errors,
    and the baseline; ``host_errors``, the stall-free host replay's (informational)."""
    result = r["result"]
    r["work"] = work
    # the same time-scaled reports replayed directly on the host, as simulated (no stalls):
    # an informational figure only (see the rig replay accuracy test)
    reports = slowed_reports(result)
    r["host_errors"] = pose_errors(host_replay(reports, result), result, 0.0)
    r["first_sim_t"] = reports[0].t_s
    figures: dict = {"stall_free_host": r["host_errors"].tolist()}
    for name, _ in RUNS:
        _read_back(r[name], work, name)
        figures[name] = _errors(r[name], result, reports[0].t_s)
    (work / "errors.json").write_text(json.dumps(figures, indent=1) + "\n")
    return r


def _read_back(run: dict, work: Path, name: str) -> None:
    """The run's recording, its replay, its live TUM and pose lines, into ``run``."""
    src = RecordingSource(work / f"{name}.mcap")
    items = list(src)
    run["items"], run["gaps"], run["truncated"] = items, src.gaps, src.truncated
    run["stats"] = src.stats
    stamped: dict[str, list[float]] = {m: [] for m in MOUSE_OF_SENSOR.values()}
    for i in items:
        if isinstance(i, Report):
            stamped[MOUSE_OF_SENSOR[i.sensor]].append(i.t_s)
    run["late"] = late_deliveries(run["log"], stamped)
    run["replay"], _ = replay_recording(work, name)
    run["live"] = read_tum(work / f"{name}.tum")
    run["poses"] = live_poses(work, name)


def _errors(run: dict, result: SimulationResult, first_report_s: float) -> dict:
    """The run's replay and live errors on its time line, and its baseline: the same
    reports with this run's time-line shifts, i.e. the motion this run injected (every
    mouse present), replayed on the host. Returns the run's figures."""
    shifts = run["log"].shifts
    first = next(i.t_s for i in run["items"] if isinstance(i, Report))
    run["offset_s"] = off = first - (first_report_s + shift_at(0.0, shifts))
    run["errors"] = pose_errors(run["replay"], result, off, shifts)
    run["live_errors"] = pose_errors(run["live"], result, off, shifts)
    shifted, _ = shift_reports(result, shifts)
    run["baseline"] = pose_errors(host_replay(shifted, result), result, 0.0, shifts)
    return {
        "late_deliveries": run["late"],
        "shifts": shifts,
        "rig": run["errors"].tolist(),
        "live": run["live_errors"].tolist(),
        "baseline": run["baseline"].tolist(),
    }


def replay_recording(work: Path, name: str) -> tuple[np.ndarray, subprocess.CompletedProcess]:
    """``trimouse replay`` of the run's recording on the host: its TUM rows."""
    out = work / f"{name}.replay.tum"
    proc = subprocess.run(
        [guest_python(), "-m", "trimouse", "replay", str(work / f"{name}.mcap")]
        + ["--params", str(work / "params.toml"), "--out", str(out), "--method", METHOD.value],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode == 0, proc.stderr
    return read_tum(out), proc


def live_poses(work: Path, name: str) -> np.ndarray:
    """The live JSON lines: rows (arrival time in the guest, pose t, x, y, phi_deg)."""
    rows = []
    for line in (work / f"{name}.out").read_text().splitlines():
        stamp, _, body = line.partition(" ")
        p = json.loads(body)
        rows.append((float(stamp), p["t"], p["x_mm"], p["y_mm"], p["phi_deg"]))
    return np.array(rows)


def totals(items: list) -> dict[int, list[int]]:
    """The counts of ``items``' reports per sensor."""
    out = {s: [0, 0] for s in (1, 2, 3)}
    for i in items:
        if isinstance(i, Report):
            out[i.sensor][0] += i.dx
            out[i.sensor][1] += i.dy
    return out


def sent(r: dict, name: str) -> dict[int, list[int]]:
    """The counts the run ``name`` injected, per sensor."""
    return {s: r[name]["log"].sent[m] for s, m in MOUSE_OF_SENSOR.items()}

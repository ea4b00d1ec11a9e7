"""Counts no robot can make (a sensor at 1000 m/s) are faults: left out per sensor, the frame
coasted when no sensor is left, counted, and reported by ``trimouse replay``; the same on
the per-frame and the batch path, for every method."""

from __future__ import annotations

import json
import math
from functools import cache
from pathlib import Path

import numpy as np
import pytest
from conftest import run_trimouse
from trimouse.devices.reports_csv import write_reports_csv
from trimouse.devices.simulator import SimConfig, simulate
from trimouse.devices.source import ListSource
from trimouse.estimator.factory import default_gate
from trimouse.estimator.method_types import Decision, Gate, Method
from trimouse.estimator.params import RobotParams, nominal
from trimouse.estimator.params_toml import load_params, save_params
from trimouse.estimator.plausibility import PlausibilityScreen, _screen_rows, screen_rows
from trimouse.estimator.records import Frame, Report

from trimouse.pipeline import ReplaySummary, replay_steps, stream_steps

HOSTILE_S = (2.0, 2.3)  # 0.3 s of the straight drive's cruise at 400 mm/s
TO_1000_M_S = 2500  # 400 mm/s of a sensor read as 1000 m/s


@cache
def _straight_drive() -> tuple[tuple, RobotParams]:
    result = simulate("straight", SimConfig.for_surface("flat"), 1)
    return tuple(result.reports), result.true_params


def _hostile(sensors: tuple[int, ...], factor: int = TO_1000_M_S) -> list:
    """The straight drive with these sensors' counts multiplied for 0.3 s."""
    items, _ = _straight_drive()
    t0, t1 = HOSTILE_S
    return [
        Report(it.t_s, it.sensor, it.dx * factor, it.dy * factor)
        if isinstance(it, Report) and it.sensor in sensors and t0 <= it.t_s < t1
        else it
        for it in items
    ]


def _end(steps: list) -> tuple[float, float, float]:
    pose = steps[-1].pose
    return pose.x_mm, pose.y_mm, math.degrees(pose.phi_rad)


def _both_paths(log: list, method: Method, gate: Gate) -> tuple[list, ReplaySummary]:
    """The streaming steps (and their summary), checked equal to the batch path's."""
    _, params = _straight_drive()
    summary, batch_summary = ReplaySummary(), ReplaySummary()
    ref = list(stream_steps(ListSource(log), params, method, gate, summary=summary))
    got = list(replay_steps(ListSource(log), params, method, gate, summary=batch_summary))
    assert len(got) == len(ref)
    for a, b in zip(got, ref, strict=True):
        assert a.pose[:4] == b.pose[:4]
        if b.gate is not None:
            assert json.dumps(a.gate.to_json_dict()) == json.dumps(b.gate.to_json_dict())
    for name in ("implausible_frames", "implausible_by_sensor", "implausible_coasted"):
        assert getattr(batch_summary, name) == getattr(summary, name), name
    return ref, summary


# --- the screen itself ------------------------------------------------------------------


def test_the_screen_takes_a_sensor_at_the_limit_and_leaves_one_beyond_it():
    # GIVEN 1 mm/count on every axis, 10 ms frames, a limit of 1000 mm/s (10 mm a frame)
    mm = np.ones(6)
    counts = np.array(
        [
            [6.0, 8.0, 0.0, 0.0, -10.0, 0.0],  # 10 mm exactly, nothing, 10 mm
            [6.0, 8.001, 0.0, 0.0, 0.0, -10.001],  # just beyond, twice
            [np.nan, 0.0, np.inf, 0.0, 1.0, 1.0],  # not finite: not plausible either
        ]
    )
    for screen in (screen_rows, _screen_rows):  # compiled and interpreted alike
        bad = np.zeros((3, 3), dtype=bool)
        # WHEN screened THEN the limit itself passes, a hair beyond it does not
        assert screen(counts, np.full(3, 0.01), mm, 1000.0, bad) == 2
        assert bad.tolist() == [[False, False, False], [True, False, True], [True, True, False]]


def test_a_frame_left_with_one_sensor_is_coasted():
    # GIVEN 400 CPI mice and 8 ms frames (10 m/s: 80 mm, 1260 counts a frame)
    screen = PlausibilityScreen(nominal(60.0, 400.0))
    wild = [[3000.0, 0.0], [5.0, -3.0], [2.0, 4.0]]
    frame = Frame(0.0, 0.008, np.array(wild), np.ones(3, dtype=bool))
    # WHEN sensor 1 is beyond the limit THEN the frame goes on without it
    kept = screen.frame(frame)
    assert kept.bad.tolist() == [True, False, False]
    assert kept.frame.present.tolist() == [False, True, True]
    assert kept.frame.counts.tolist() == [[0.0, 0.0], [5.0, -3.0], [2.0, 4.0]]
    # WHEN sensor 2 is unplugged besides THEN sensor 3 alone is not used: the frame coasts
    silent = np.array([wild[0], [0.0, 0.0], wild[2]])  # an unplugged sensor reads zero
    unplugged = Frame(0.0, 0.008, silent, np.array([True, False, True]))
    coasted = screen.frame(unplugged)
    assert coasted.bad.tolist() == [True, False, False]
    assert not coasted.frame.present.any() and not coasted.frame.counts.any()
    assert (screen.frames, screen.by_sensor.tolist(), screen.coasted) == (2, [2, 0, 0], 1)
    # and a plausible frame is used as it is
    assert screen.frame(Frame(0.0, 0.008, np.array(wild[1:] + wild[1:2]), np.ones(3, bool))) is None


def test_max_sensor_speed_is_a_parameter_read_from_the_toml(tmp_path):
    # GIVEN a parameters file with a limit of 300 mm/s, WHEN the 400 mm/s drive is replayed
    items, params = _straight_drive()
    path = tmp_path / "params.toml"
    save_params(path, params)
    path.write_text(path.read_text() + "max_sensor_speed_mm_s = 300.0\n")  # into [estimator]
    slow = load_params(path)
    assert slow.estimator.max_sensor_speed_mm_s == 300.0
    summary = ReplaySummary()
    list(replay_steps(ListSource(list(items)), slow, Method.EKF, Gate.PARITY, summary=summary))
    # THEN its cruise is implausible, and with the default limit nothing is
    assert summary.implausible_frames > 0.5 * summary.moving_frames
    default = ReplaySummary()
    list(replay_steps(ListSource(list(items)), params, Method.EKF, Gate.PARITY, summary=default))
    assert default.implausible_frames == 0


# --- the named case: one sensor, then all three, at 1000 m/s for 0.3 s -------------------


@pytest.mark.parametrize("method", list(Method))
def test_one_sensor_at_1000_m_s_is_left_out_and_named(method):
    # GIVEN the straight drive, clean and with sensor 2 reading 1000 m/s for 0.3 s
    gate = default_gate(method)
    clean, _ = _both_paths(list(_straight_drive()[0]), method, gate)
    steps, summary = _both_paths(_hostile((2,)), method, gate)
    # THEN every frame of the 0.3 s leaves sensor 2 out, and says so
    marked = [s.gate for s in steps if s.gate.decision is Decision.IMPLAUSIBLE]
    assert 37 <= len(marked) <= 39 and all(r.sensor == 2 for r in marked)
    assert all(r.detail["implausible"] == [2] for r in marked)
    assert summary.implausible_frames == len(marked)
    assert summary.implausible_by_sensor == [0, len(marked), 0]
    assert summary.implausible_coasted == 0
    # and the estimate ends where the clean one does, within 3 mm and 0.2 deg
    x, y, phi = _end(steps)
    x0, y0, phi0 = _end(clean)
    assert math.hypot(x - x0, y - y0) < 3.0 and abs(phi - phi0) < 0.2


@pytest.mark.parametrize("method", list(Method))
def test_all_three_at_1000_m_s_coast(method):
    # GIVEN the straight drive with every sensor reading 1000 m/s for 0.3 s
    gate = default_gate(method)
    clean, _ = _both_paths(list(_straight_drive()[0]), method, gate)
    steps, summary = _both_paths(_hostile((1, 2, 3)), method, gate)
    # THEN those frames are coasted and counted
    assert 37 <= summary.implausible_coasted == summary.implausible_frames <= 40
    x, y, phi = _end(steps)
    x0, y0, phi0 = _end(clean)
    assert all(map(math.isfinite, (x, y, phi)))
    if method is Method.EKF:  # the motion model carries the 0.3 s: a few mm
        assert math.hypot(x - x0, y - y0) < 5.0 and abs(phi - phi0) < 0.2
    else:  # thesis and lsq hold the pose: the 0.3 s of 400 mm/s missing, the heading kept
        assert 100.0 < x0 - x < 140.0 and abs(y - y0) < 5.0 and abs(phi - phi0) < 0.5


def test_the_ekf_without_a_gate_is_screened_too():
    # GIVEN no gate (so no gate records), WHEN sensor 1 reads 1000 m/s
    steps, summary = _both_paths(_hostile((1,)), Method.EKF, Gate.NONE)
    clean, _ = _both_paths(list(_straight_drive()[0]), Method.EKF, Gate.NONE)
    # THEN it is still left out and counted, and the heading stays
    assert steps[-1].gate is None
    assert 37 <= summary.implausible_by_sensor[0] == summary.implausible_frames <= 39
    assert abs(_end(steps)[2] - _end(clean)[2]) < 0.2


# --- the command ------------------------------------------------------------------------


def _write_log(tmp_path: Path, items: list, params: RobotParams) -> tuple[Path, Path]:
    log, p = tmp_path / "reports.csv", tmp_path / "params.toml"
    write_reports_csv(log, items)
    save_params(p, params)
    return log, p


def test_replay_reports_the_implausible_frames_on_stderr_and_in_the_gate_log(tmp_path):
    # GIVEN two reports CSVs of the drive: clean, and with sensor 3 at 1000 m/s for 0.3 s
    items, params = _straight_drive()
    clean, p = _write_log(tmp_path, list(items), params)
    hostile = tmp_path / "hostile.csv"
    write_reports_csv(hostile, _hostile((3,)))
    before = hostile.read_bytes()
    out, gates = tmp_path / "tum", tmp_path / "gates"
    # WHEN both are replayed
    result = run_trimouse("replay", clean, hostile, "--params", p, "--out", out,
                          "--gate-log", gates, "--jobs", "1")  # fmt: skip
    # THEN exit 0, one line names the hostile log, its frames and the sensor; the log is
    # untouched, and the clean log has no such line
    assert result.returncode == 0, result.stderr
    assert "Traceback" not in result.stderr
    lines = [s for s in result.stderr.splitlines() if s.startswith("trimouse replay: ")]
    assert len(lines) == 1 and lines[0].startswith(f"trimouse replay: {hostile}: ")
    assert f"{clean}: " in result.stderr  # its summary, and no line of implausible counts
    rows = [json.loads(s) for s in (gates / "hostile.gates.jsonl").read_text().splitlines()]
    marked = [r for r in rows if r["decision"] == "implausible"]
    assert f"{len(marked)} frames had implausible counts (sensor 3: {len(marked)};" in lines[0]
    assert 37 <= len(marked) <= 39 and {r["sensor"] for r in marked} == {3}
    assert all(r["implausible"] == [3] for r in marked)
    assert hostile.read_bytes() == before
    # and every pose is finite
    rows = (out / "hostile.tum").read_text().split()
    assert len(rows) > 700 * 8 and all(math.isfinite(float(v)) for v in rows)


def test_a_log_implausible_as_a_whole_is_called_so(tmp_path):
    # GIVEN the drive's counts with parameters of 4 CPI instead of 400 (every count 100x
    # too long: 40 m/s), WHEN replayed
    items, _ = _straight_drive()
    log, p = _write_log(tmp_path, list(items), nominal(60.0, 4.0))
    out = tmp_path / "traj.tum"
    result = run_trimouse("replay", log, "--params", p, "--out", out, "--method", "lsq")
    # THEN it runs (exit 0) and says the log as a whole is implausible
    assert result.returncode == 0, result.stderr
    assert "trimouse replay: the log is implausible as a whole" in result.stderr
    assert out.exists()


def test_a_limit_that_is_not_positive_is_refused(tmp_path):
    _, params = _straight_drive()
    log, p = _write_log(tmp_path, list(_straight_drive()[0])[:50], params)
    assert p.read_text().rstrip().splitlines()[-1].startswith("[estimator]")
    p.write_text(p.read_text() + "max_sensor_speed_mm_s = 0\n")  # into [estimator]
    out = tmp_path / "t.tum"
    result = run_trimouse("replay", log, "--params", p, "--out", out)
    assert result.returncode == 2
    assert "max_sensor_speed_mm_s" in result.stderr and "Traceback" not in result.stderr
    assert len(result.stderr.strip().splitlines()) == 1 and not out.exists()

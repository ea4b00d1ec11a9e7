"""Named cases of hostile values: numbers without bounds, degenerate geometry, parsing that
was too lenient, calibration that dropped or trusted too much, and flags named as typed.
Each is refused with exit 2 and one line naming the file (line, key) or the flag, the
value and the range, before any output; or taken with a warning where it is valid."""

from __future__ import annotations

import json
import math
import random
import re
from pathlib import Path

import numpy as np
import pytest
from calibration_set import write_calibration_set
from conftest import run_trimouse
from hostile import assert_well_behaved, digest, run_cli
from trimouse.devices.reports_csv import ReportsCsvSource
from trimouse.devices.reports_csv_columns import read_columns
from trimouse.devices.tum import NonFiniteOutput, tum_line, tum_rows
from trimouse.estimator.config import describe_settings, format_range, setting_range
from trimouse.estimator.errors import InputError
from trimouse.estimator.params import nominal
from trimouse.estimator.params_toml import load_params, params_to_toml, parse_params, save_params
from trimouse.estimator.records import PoseSample

from trimouse import cli
from trimouse.sidecars import write_covariance_rows


def _nominal_text() -> str:
    return params_to_toml(nominal(60.0, 400.0))


def _moving_log(path: Path, seconds: float = 1.0, *, burst: bool = False) -> Path:
    """Three mice of a robot driving straight, 500 Hz each; ``burst``: sensor 2 reads at
    random for a while (the gate isolates and coasts)."""
    rng = random.Random(1)
    rows = ["t,sensor,dx,dy"]
    for k in range(1, int(seconds / 0.002)):
        sensor = 1 + k % 3
        dx, dy = ((20, 0), (-10, 17), (-10, -17))[sensor - 1]
        if burst and sensor == 2 and 300 < k < 400:
            dx, dy = rng.randint(-100, 100), rng.randint(-100, 100)
        rows.append(f"{0.002 * k:.3f},{sensor},{dx},{dy}")
    path.write_text("\n".join(rows) + "\n")
    return path


@pytest.fixture
def log(tmp_path: Path) -> Path:
    return _moving_log(tmp_path / "reports.csv")


def _refused(outcome, *words: str) -> str:
    assert outcome.code == 2, outcome
    assert "Traceback" not in outcome.stderr
    [line] = outcome.stderr.strip().splitlines()
    for word in words:
        assert word in line, line
    return line


# --- 3. numbers without bounds -----------------------------------------------------------


@pytest.mark.parametrize("value", ["1e9", "1e-9", "10", "0", "-0.008", "nan", "inf", "1_0"])
def test_replay_refuses_a_frame_period_outside_its_range(tmp_path, log, value):
    params = tmp_path / "p.toml"
    params.write_text(_nominal_text())
    out = tmp_path / "out.tum"
    outcome = run_cli("replay", log, "--params", params, "--out", out, "--frame-period-s", value)
    line = _refused(outcome, "--frame-period-s")
    assert format_range("frame_period_s") in line or "not a" in line
    assert not out.exists()


def test_the_frame_period_range_is_stated_and_bounds_the_work():
    low, high = setting_range("frame_period_s")
    assert (low, high) == (1e-4, 1.0)
    assert format_range("frame_period_s") == "0.0001..1 s"


@pytest.mark.parametrize("name", [name for name, *_ in describe_settings()])
def test_every_estimator_key_beyond_its_range_is_refused_naming_key_value_range(name):
    low, high = setting_range(name)
    beyond = high * 10 + 1 if isinstance(high, float) else int(high) * 10 + 1
    text = _nominal_text() + f"{name} = {beyond!r}\n"
    with pytest.raises(InputError) as caught:
        parse_params(text, "p.toml")
    message = str(caught.value)
    assert f"estimator.{name}" in message and repr(beyond) in message
    assert format_range(name) in message
    below = low - 1 if low == 0 or isinstance(low, int) else low / 10
    assert "outside its range" in str(_refusal(_nominal_text() + f"{name} = {below!r}\n"))


def _refusal(text: str) -> InputError:
    with pytest.raises(InputError) as caught:
        parse_params(text, "p.toml")
    return caught.value


def test_a_frame_period_of_1e_minus_9_in_the_file_is_refused_with_its_line(tmp_path, log):
    params = tmp_path / "p.toml"
    params.write_text(_nominal_text() + "frame_period_s = 1e-9\n")
    outcome = run_cli("replay", log, "--params", params, "--out", tmp_path / "o.tum")
    line = _refused(outcome, f"{params}:", "estimator.frame_period_s", "1e-09", "0.0001..1 s")
    assert re.search(rf"{re.escape(str(params))}:\d+:", line)


def test_a_report_interval_of_more_than_1000_frames_is_refused_in_the_file_and_the_flag(
    tmp_path, log
):
    # a silent mouse's frames stay open for 1.5 report intervals: 15,000 frames of 0.1 ms
    params = tmp_path / "p.toml"
    params.write_text(_nominal_text() + "report_interval_s = 1.0\n")
    out = tmp_path / "o.tum"
    outcome = run_cli("replay", log, "--params", params, "--out", out, "--frame-period-s", "1e-4")
    _refused(outcome, "--frame-period-s", "report_interval_s = 1.0", "1000 frames")
    params.write_text(_nominal_text() + "report_interval_s = 1.0\nframe_period_s = 1e-4\n")
    outcome = run_cli("replay", log, "--params", params, "--out", out)
    _refused(outcome, f"{params}:", "estimator", "1000 frames")
    assert not out.exists()


@pytest.mark.parametrize("value", ["1e-7", "0", "-1", "0.001", "2"])
def test_calibrate_refuses_a_frame_period_outside_its_range(tmp_path, value):
    manifest = write_calibration_set(tmp_path / "cal")
    outcome = run_cli("calibrate", manifest, "--out", tmp_path / "p.toml",
                      "--frame-period-s", value)  # fmt: skip
    _refused(outcome, "--frame-period-s", "0.01..1 s")
    assert not (tmp_path / "p.toml").exists()


@pytest.mark.parametrize("flag,value", [("--rate", "1e7"), ("--rate", "-5"), ("--rate", "0"),
                                        ("--rates", "125,500,1e7"), ("--rates", "1,2")])
def test_simulate_refuses_rates_outside_1_to_20000_hz_naming_the_flag_typed(tmp_path, flag,
                                                                           value):  # fmt: skip
    outcome = run_cli("simulate", "straight", "--out", tmp_path / "s", flag, value)
    line = _refused(outcome, f"argument {flag}:")
    if flag == "--rate":
        assert "--rates" not in line and "1..20000 Hz" in line
    assert not (tmp_path / "s").exists()


def test_the_flag_is_named_as_the_user_typed_it_by_the_real_command(tmp_path):
    result = run_trimouse("simulate", "straight", "--out", tmp_path / "s", "--rate", "-5")
    assert result.returncode == 2
    [line] = result.stderr.strip().splitlines()
    assert "argument --rate: -5 is outside its range 1..20000 Hz" in line
    assert "--rates" not in line


def test_a_frame_period_as_long_as_the_log_is_taken_with_a_warning(tmp_path):
    log = _moving_log(tmp_path / "short.csv", seconds=0.9)
    params = tmp_path / "p.toml"
    params.write_text(_nominal_text())
    out = tmp_path / "o.tum"
    outcome = run_cli("replay", log, "--params", params, "--out", out, "--frame-period-s", "1")
    assert outcome.code == 0
    assert re.search(r"warning: .*short.csv: its motion falls in [12] frame\(s\) of 1 s",
                     outcome.stderr)  # fmt: skip
    # and the usual frames give a path and no warning
    outcome = run_cli("replay", log, "--params", params, "--out", out)
    assert outcome.code == 0 and "warning" not in outcome.stderr
    assert len(out.read_text().splitlines()) > 50


@pytest.mark.parametrize("t", ["1e308", "-1e308", "1e11", "Infinity"])
def test_an_implausible_time_is_refused_at_its_line_by_both_readers(tmp_path, t):
    path = tmp_path / "r.csv"
    path.write_text(f"t,sensor,dx,dy\n0.1,1,2,3\n{t},2,1,0\n")
    messages = set()
    with pytest.raises(InputError) as streaming:
        list(ReportsCsvSource(path))
    messages.add(str(streaming.value))
    with pytest.raises(InputError) as columnar:
        list(read_columns(path))
    messages.add(str(columnar.value))
    [message] = messages
    assert message.startswith(f"{path}:3: t: ")
    params = tmp_path / "p.toml"
    params.write_text(_nominal_text())
    outcome = run_cli("replay", path, "--params", params, "--out", tmp_path / "o.tum")
    _refused(outcome, f"{path}:3: t:")


def test_the_pose_writers_refuse_nan_and_infinity():
    with pytest.raises(NonFiniteOutput):
        tum_line(PoseSample(0.1, math.nan, 0.0, 0.0))
    with pytest.raises(NonFiniteOutput):
        list(tum_rows(np.array([0.1, 0.2]), np.array([[0.0, 0.0, 0.0], [0.0, math.inf, 0.0]])))
    cov = np.zeros((2, 3, 3))
    cov[1, 0, 1] = math.nan  # a covariance partly unknown is no covariance
    with pytest.raises(NonFiniteOutput):
        write_covariance_rows(open("/dev/null", "w"), np.array([0.1, 0.2]), cov)


def test_the_gate_log_is_strict_json_where_the_filter_coasts(tmp_path):
    log = _moving_log(tmp_path / "r.csv", burst=True)
    params = tmp_path / "p.toml"
    params.write_text(_nominal_text())
    gates = tmp_path / "g.jsonl"
    outcome = run_cli("replay", log, "--params", params, "--out", tmp_path / "o.tum",
                      "--gate-log", gates)  # fmt: skip
    assert outcome.code == 0 and "coast" in outcome.stderr

    def refuse(word: str) -> None:
        raise AssertionError(f"{word} in the gate log")

    records = [json.loads(line, parse_constant=refuse) for line in gates.read_text().splitlines()]
    assert any(r["decision"] == "coast" and r["nis"] is None for r in records)


def test_replay_refuses_a_covariance_for_the_thesis_method(tmp_path, log):
    params = tmp_path / "p.toml"
    params.write_text(_nominal_text())
    outcome = run_cli("replay", log, "--params", params, "--out", tmp_path / "o.tum",
                      "--method", "thesis", "--covariance", tmp_path / "c.csv")  # fmt: skip
    _refused(outcome, "--covariance", "no covariance")
    assert not (tmp_path / "o.tum").exists() and not (tmp_path / "c.csv").exists()


# --- 4. degenerate geometry --------------------------------------------------------------


def _with_positions(positions: list[tuple[float, float]]) -> str:
    params = nominal(60.0, 400.0)
    for i, (x, y) in enumerate(positions, 1):
        params = params.with_sensor(i, x_mm=x, y_mm=y)
    return params_to_toml(params)


COINCIDENT = [(0.0, 60.0), (0.0, 60.0), (51.96, -30.0)]
COLLINEAR = [(-60.0, 0.0), (0.0, 0.0), (60.0, 0.0)]


@pytest.mark.parametrize("method", ["ekf", "lsq", "thesis"])
@pytest.mark.parametrize("case,positions,words", [
    ("coincident", COINCIDENT, ("sensor[2]", "coincident", "condition number")),
    ("collinear", COLLINEAR, ("collinear", "condition number")),
])  # fmt: skip
def test_degenerate_geometry_is_refused_where_parameters_are_loaded(tmp_path, log, method, case,
                                                                    positions, words):  # fmt: skip
    params = tmp_path / "p.toml"
    params.write_text(_with_positions(positions))
    inputs = digest([params, log])
    out = tmp_path / "o.tum"
    outcome = run_cli("replay", log, "--params", params, "--out", out, "--method", method)
    line = _refused(outcome, f"{params}:", "degenerate geometry", *words)
    assert_well_behaved(outcome, inputs, [out])
    assert not out.exists()
    # the same check for simulate --params, before any simulating
    outcome = run_cli("simulate", "straight", "--out", tmp_path / "s", "--params", params)
    assert _refused(outcome) == line.replace("replay", "simulate", 1)
    assert not (tmp_path / "s").exists()


def test_a_sensor_at_the_reference_point_is_refused_for_every_method():
    message = str(_refusal(_with_positions([(0.0, 0.0), (-51.96, -30.0), (51.96, -30.0)])))
    assert "sensor[1]" in message and "at the reference point" in message


def test_nearly_coincident_sensors_are_refused_and_a_small_rig_is_not():
    refused = _with_positions([(0.0, 60.0), (1.0, 60.0), (51.96, -30.0)])
    assert "coincident" in str(_refusal(refused))
    small = params_to_toml(nominal(5.0, 400.0))  # the shape matters, not the size
    assert parse_params(small).sensors[0].y_mm == 5.0


# --- 6. parsing that is too lenient ------------------------------------------------------


@pytest.mark.parametrize("row,field,word", [
    ("0.2,1,1_0,0", "dx", "not an integer count: '1_0'"),
    ("0.2,1,\u0661\u0662,0", "dx", "not an integer count"),
    ("0.2,1,3,\u0663", "dy", "not an integer count"),
    ("0.2,1,3,4,5", "row", "row has 5 fields, the header 4"),
    ("1_0.2,1,3,4", "t", "not a number"),
    ("\u0661.5,1,3,4", "t", "not a number"),
])  # fmt: skip
def test_both_readers_take_ascii_decimal_only_and_rows_as_wide_as_the_header(
    tmp_path, row, field, word
):
    path = tmp_path / "r.csv"
    path.write_text(f"t,sensor,dx,dy\n0.1,1,2,3\n{row}\n")
    with pytest.raises(InputError) as streaming:
        list(ReportsCsvSource(path))
    with pytest.raises(InputError) as columnar:
        list(read_columns(path))
    assert str(streaming.value) == str(columnar.value)
    assert str(streaming.value).startswith(f"{path}:3: {field}: ")
    assert word in str(streaming.value)


def test_a_header_with_an_extra_column_takes_rows_as_wide_as_it(tmp_path):
    path = tmp_path / "r.csv"
    path.write_text("t,sensor,dx,dy,squal\n0.1,1,2,3,80\n0.2,2,1,1\n")
    with pytest.raises(InputError, match=r"r.csv:3: row: row has 4 fields, the header 5"):
        list(ReportsCsvSource(path))
    with pytest.raises(InputError, match=r"r.csv:3: row: row has 4 fields, the header 5"):
        list(read_columns(path))


@pytest.mark.parametrize("key,value,words", [
    ("standstill_frames", "2.5", ("estimator.standstill_frames", "whole number", "2.5")),
    ("pd_check_every_frames", "1e3", ("estimator.pd_check_every_frames", "whole number")),
    ("gate_false_alarm_prob", "0.9", ("estimator.gate_false_alarm_prob", "1e-12..0.5")),
])  # fmt: skip
def test_estimator_integer_keys_are_integers_and_values_in_range(key, value, words):
    message = str(_refusal(_nominal_text() + f"{key} = {value}\n"))
    assert all(w in message for w in words), message


@pytest.mark.parametrize("key,value,range_", [
    ("orientation_deg", "1e300", "-360..360 deg"),
    ("x_mm", "-1e6", "-5000..5000 mm"),
    ("res_y_mm", "50.0", "0.0001..10 mm/count"),
    ("res_x_mm_std", "1e9", "0..10 mm/count"),
])  # fmt: skip
def test_sensor_angles_and_lengths_in_their_physical_ranges(key, value, range_):
    text = nominal_text = params_to_toml(nominal(60.0, 400.0, with_std=True))
    text = re.sub(rf"^{key} = .*$", f"{key} = {value}", nominal_text, count=1, flags=re.M)
    message = str(_refusal(text))
    assert f"sensor[1].{key}" in message and range_ in message, message
    line = int(message.split(":")[1])
    assert text.splitlines()[line - 1].startswith(f"{key} =")


def test_params_nominal_refuses_a_name_with_a_newline(tmp_path):
    out = tmp_path / "p.toml"
    outcome = run_cli("params", "nominal", "--radius-mm", "60", "--cpi", "400", "--name",
                      "two\nlines", "--out", out)  # fmt: skip
    _refused(outcome, "--name", "control character")
    assert not out.exists()


@pytest.mark.parametrize("name", ["two\nlines", 'quote " and \\ backslash', "tab\tbell\x07",
                                  "line\u2028separator", "nan"])  # fmt: skip
def test_every_name_the_project_writes_reads_back(tmp_path, name):
    # written by the writer every command uses, read by the reader every command uses
    path = tmp_path / "p.toml"
    params = nominal(60.0, 400.0, name=name)
    save_params(path, params, comment=f"made for {name}")
    assert load_params(path) == params
    outcome = run_cli("params", "show", path)
    assert outcome.code == 0, outcome.stderr


# --- 7. calibration that drops or trusts too much ----------------------------------------


def _manifest_with(tmp_path: Path, old: str, new: str) -> Path:
    manifest = write_calibration_set(tmp_path / "cal")
    manifest.write_text(manifest.read_text().replace(old, new))
    return manifest


@pytest.mark.parametrize("method", ["lsq", "thesis"])
def test_a_run_without_motion_is_refused_by_name_and_the_rest_used(tmp_path, method):
    manifest = write_calibration_set(tmp_path / "cal")
    (manifest.parent / "still.csv").write_text("t,sensor,dx,dy\n0.1,1,0,0\n0.2,2,0,0\n")
    still = '[[run]]\nfile = "still.csv"\nkind = "translation"\n'
    still += "distance_mm = 1000.0\ndirection_deg = 0.0\n"
    manifest.write_text(manifest.read_text() + still)
    out = tmp_path / "p.toml"
    outcome = run_cli("calibrate", manifest, "--out", out, "--method", method)
    assert outcome.code == 0, outcome.stderr
    assert "run[5] still (still.csv) refused: no" in outcome.stderr
    if method == "lsq":
        assert "using 4 of 5 runs" in outcome.stderr
    assert load_params(out).sensors[0].res_x_mm == pytest.approx(0.0635, rel=0.01)


@pytest.mark.parametrize("method", ["lsq", "thesis"])
def test_a_truth_the_start_contradicts_100_times_is_flagged_naming_run_and_key(tmp_path,
                                                                              method):  # fmt: skip
    manifest = _manifest_with(tmp_path, "distance_mm = 1000.0", "distance_mm = 10.0")
    outcome = run_cli("calibrate", manifest, "--out", tmp_path / "p.toml", "--method", method)
    assert outcome.code == 0, outcome.stderr
    for k in (1, 2, 3):
        assert re.search(rf"WARNING: run\[{k}\] trans_{k} \(trans_{k}.csv\): distance_mm = 10 "
                         r"but its counts measure 1000 mm .*more than a factor 2",
                         outcome.stderr)  # fmt: skip
    assert "run[4]" not in outcome.stderr  # the rotation agrees with the start
    if method == "thesis":  # its formulas take the truth as given: a result 100x off
        flagged = [ln for ln in outcome.stderr.splitlines() if "times its starting" in ln]
        assert any("sensor[1].res_x_mm" in ln and "factor 2" in ln for ln in flagged)


def test_a_consistent_set_is_calibrated_without_warnings(tmp_path):
    manifest = write_calibration_set(tmp_path / "cal")
    for method in ("lsq", "thesis"):
        outcome = run_cli("calibrate", manifest, "--out", tmp_path / "p.toml", "--method", method)
        assert outcome.code == 0 and "WARNING" not in outcome.stderr, outcome.stderr


def test_calibrate_refuses_a_frame_period_of_zero_as_replay_does(tmp_path, log):
    manifest = write_calibration_set(tmp_path / "cal")
    calibrate = run_cli("calibrate", manifest, "--out", tmp_path / "p.toml",
                        "--frame-period-s", "0")  # fmt: skip
    replay = run_cli("replay", log, "--params", manifest.parent / "nominal.toml", "--out",
                     tmp_path / "o.tum", "--frame-period-s", "0")  # fmt: skip
    for outcome in (calibrate, replay):
        _refused(outcome, "argument --frame-period-s: 0 is outside its range")


def test_tune_gate_refuses_a_truth_that_does_not_exist(tmp_path, log):
    params = tmp_path / "p.toml"
    params.write_text(_nominal_text())
    outcome = run_cli("tune-gate", log, "--params", params, "--truth", tmp_path / "no.tum")
    _refused(outcome, "--truth", "no such file")


def test_every_typed_option_of_every_subcommand_is_validated_by_trimouse_options():
    parser = cli.build_parser()
    checked = 0
    for sub in parser._subparsers._group_actions[0].choices.values():
        parsers = [sub]
        for action in sub._actions:
            if action.choices and isinstance(action.choices, dict):
                parsers += list(action.choices.values())
        for p in parsers:
            for action in p._actions:
                if action.type is not None:
                    assert action.type.__module__ == "trimouse.options", (p.prog, action.dest)
                    checked += 1
    assert checked >= 25


def test_the_live_pose_lines_are_strict_json_whatever_the_pose():
    from trimouse.estimator.method_types import StepResult

    from trimouse.live import pose_json

    cov = np.eye(3)
    cov[0, 1] = math.nan
    line = pose_json(StepResult(PoseSample(0.1, math.nan, 1.0, 0.2, cov)))

    def refuse(word: str) -> None:
        raise AssertionError(f"{word} in a pose line")

    row = json.loads(line, parse_constant=refuse)
    assert row["x_mm"] is None and row["cov"][1] is None and row["y_mm"] == 1.0

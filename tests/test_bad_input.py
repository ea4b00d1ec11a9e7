"""Every bad input of docs/formats.md sections 1-2 is refused: exit 2, one line naming the
file and line, no traceback, and no output file."""

from __future__ import annotations

from pathlib import Path

import pytest
from conftest import run_trimouse
from trimouse.devices.reports_csv import ReportsCsvSource
from trimouse.estimator.errors import InputError
from trimouse.estimator.params import nominal
from trimouse.estimator.params_toml import params_to_toml

GOOD_ROWS = "t,sensor,dx,dy\n0.001,1,3,-2\n0.002,2,0,1\n0.003,3,1,1\n"

BAD_CSV = {
    "missing column": ("t,sensor,dx\n0.001,1,3\n", 1, "dy"),
    "short row": ("t,sensor,dx,dy\n0.001,1,3,-2\n0.002,2,5\n", 3, "dy"),
    "non-integer count": ("t,sensor,dx,dy\n0.001,1,3,-2\n0.002,2,1.5,0\n", 3, "dx"),
    "sensor outside 1-3": ("t,sensor,dx,dy\n0.001,4,3,-2\n", 2, "sensor"),
    "time backwards": ("t,sensor,dx,dy\n0.002,1,3,-2\n0.001,2,1,0\n", 3, "time goes backwards"),
    "NaN time": ("t,sensor,dx,dy\n0.001,1,3,-2\nnan,2,1,0\n", 3, "finite"),
    "time leaps a year": ("t,sensor,dx,dy\n0.001,1,3,-2\n31536000,2,1,0\n", 3, "leaps"),
    "status leaps": (
        "t,sensor,dx,dy\n0.001,1,3,-2\n# status t=1e9 sensor=2 connected=0\n",
        3,
        "leaps",
    ),
    "count too large": ("t,sensor,dx,dy\n0.001,1,32768,0\n", 2, "32767"),
    "empty file": ("", 1, "empty"),
    "comments only": ("# nothing here\n", 1, "empty"),
}


def assert_refused(result, path: Path, line: int, word: str, out: Path) -> None:
    assert result.returncode == 2, result.stderr
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1, result.stderr
    assert "Traceback" not in result.stderr
    assert f"{path}:{line}:" in lines[0]
    assert word in lines[0]
    assert not out.exists()
    assert not any(p.name.startswith(f".{out.name}") for p in out.parent.iterdir())


@pytest.mark.parametrize("case", sorted(BAD_CSV))
def test_bad_reports_csv_refused_by_replay(case, tmp_path, nominal_params_file):
    text, line, word = BAD_CSV[case]
    log = tmp_path / "reports.csv"
    log.write_text(text)
    out = tmp_path / "traj.tum"
    result = run_trimouse(
        "replay", log, "--params", nominal_params_file, "--out", out, "--method", "thesis"
    )
    assert_refused(result, log, line, word, out)


def test_bad_row_late_in_a_long_file_leaves_no_output(tmp_path, nominal_params_file):
    rows = [f"{0.001 * k:.6f},{1 + k % 3},{k % 5},{-(k % 7)}" for k in range(1, 20001)]
    rows.append("20.0001,2,x,0")
    log = tmp_path / "reports.csv"
    log.write_text("t,sensor,dx,dy\n" + "\n".join(rows) + "\n")
    out = tmp_path / "traj.tum"
    result = run_trimouse(
        "replay", log, "--params", nominal_params_file, "--out", out, "--method", "thesis"
    )
    assert_refused(result, log, 20002, "dx", out)


def test_header_only_is_valid_and_extra_columns_are_ignored(tmp_path):
    empty = tmp_path / "empty.csv"
    empty.write_text("# a robot that did not move\nt,sensor,dx,dy\n")
    assert list(ReportsCsvSource(empty)) == []
    extra = tmp_path / "extra.csv"
    extra.write_text("t,sensor,dx,dy,squal\n0.001,2,3,-4,87\n")
    [report] = list(ReportsCsvSource(extra))
    assert (report.sensor, report.dx, report.dy) == (2, 3, -4)


def test_reordered_columns_are_read_by_name(tmp_path):
    path = tmp_path / "r.csv"
    path.write_text("sensor,dy,dx,t\n3,5,-6,0.25\n")
    [report] = list(ReportsCsvSource(path))
    assert (report.t_s, report.sensor, report.dx, report.dy) == (0.25, 3, -6, 5)


def good_params_text() -> str:
    return params_to_toml(nominal(60.0, 400.0))


def _replace_nth(text: str, old: str, new: str, n: int = 1) -> str:
    parts = text.split(old)
    return old.join(parts[:n]) + new + old.join(parts[n:])


def _line_with(text: str, needle: str, nth: int = 1) -> int:
    hits = [i for i, line in enumerate(text.splitlines(), 1) if line.startswith(needle)]
    return hits[nth - 1]


def bad_params_cases() -> dict[str, tuple[str, int | None, str]]:
    good = good_params_text()
    cases = {}
    typo = _replace_nth(good, "res_x_mm = ", "res_xmm = ", 2)
    cases["unknown key"] = (typo, _line_with(typo, "res_xmm"), "sensor[2].res_xmm")
    top = good + "\n[robott]\nname = 'x'\n"
    cases["unknown table"] = (top, _line_with(top, "[robott]"), "robott")
    est = good + "frame_periodd_s = 0.01\n"
    cases["unknown estimator key"] = (
        est,
        _line_with(est, "frame_periodd_s"),
        "estimator.frame_periodd_s",
    )
    blocks = good.split("[[sensor]]")
    two = "[[sensor]]".join(blocks[:3]) + "[estimator]" + blocks[3].split("[estimator]")[1]
    cases["two sensors"] = (two, None, "exactly 3")
    four = good.replace(
        "[estimator]",
        "[[sensor]]\nx_mm = 1.0\ny_mm = 1.0\norientation_deg = 0.0\n"
        "res_x_mm = 0.06\nres_y_mm = 0.06\n\n[estimator]",
    )
    cases["four sensors"] = (four, _line_with(four, "[[sensor]]", 4), "exactly 3")
    zero = _replace_nth(good, "res_y_mm = 0.0635", "res_y_mm = 0.0", 2)
    cases["zero resolution"] = (
        zero,
        [i for i, ln in enumerate(zero.splitlines(), 1) if ln == "res_y_mm = 0.0"][0],
        "positive",
    )
    neg = _replace_nth(good, "res_x_mm = 0.0635", "res_x_mm = -0.05", 1)
    cases["negative resolution"] = (neg, _line_with(neg, "res_x_mm = -0.05"), "positive")
    nan = _replace_nth(good, "y_mm = 60.0", "y_mm = nan", 1)
    cases["NaN"] = (nan, _line_with(nan, "y_mm = nan"), "finite")
    missing = good.replace("orientation_deg = 0.0\n", "", 1)
    cases["missing key"] = (missing, None, "orientation_deg")
    wrong_type = _replace_nth(good, "flip_y = true", 'flip_y = "yes"', 2)
    cases["wrong type"] = (wrong_type, _line_with(wrong_type, 'flip_y = "yes"'), "flip_y")
    cases["not toml"] = (good + "this is = = not toml\n", None, "TOML")
    return cases


@pytest.mark.parametrize("case", sorted(bad_params_cases()))
def test_bad_params_refused_by_replay(case, tmp_path):
    text, line, word = bad_params_cases()[case]
    params = tmp_path / "params.toml"
    params.write_text(text)
    log = tmp_path / "reports.csv"
    log.write_text(GOOD_ROWS)
    out = tmp_path / "traj.tum"
    result = run_trimouse("replay", log, "--params", params, "--out", out, "--method", "thesis")
    assert result.returncode == 2, result.stderr
    [message] = result.stderr.strip().splitlines()
    assert "Traceback" not in result.stderr and str(params) in message and word in message
    if line is not None:
        assert f"{params}:{line}:" in message
    assert not out.exists()


def test_input_error_format_names_file_line_field():
    err = InputError("a/b.csv", "not an integer count: '1.5'", line=7, field="dx")
    assert str(err) == "a/b.csv:7: dx: not an integer count: '1.5'"


def test_missing_log_and_missing_params_are_bad_input(tmp_path, nominal_params_file):
    out = tmp_path / "t.tum"
    result = run_trimouse(
        "replay", tmp_path / "nope.csv", "--params", nominal_params_file, "--out", out
    )
    assert result.returncode == 2 and "no such file" in result.stderr and not out.exists()
    log = tmp_path / "r.csv"
    log.write_text(GOOD_ROWS)
    result = run_trimouse("replay", log, "--params", tmp_path / "nope.toml", "--out", out)
    assert result.returncode == 2 and "no such file" in result.stderr and not out.exists()


def test_status_changes_round_trip_through_the_csv(tmp_path):
    from trimouse.devices.reports_csv import write_reports_csv
    from trimouse.estimator.records import Report, SensorStatus

    items = [
        Report(0.001, 1, 2, -3),
        SensorStatus(0.002, 2, connected=False, reason="ENODEV"),
        Report(0.003, 3, 1, 1),
        SensorStatus(0.5, 2, connected=True, dropped=4, reason="SYN DROPPED"),
    ]
    path = tmp_path / "r.csv"
    write_reports_csv(path, items)
    back = list(ReportsCsvSource(path))
    assert back[:3] == items[:3]
    assert back[3] == SensorStatus(0.5, 2, connected=True, dropped=4, reason="SYN_DROPPED")

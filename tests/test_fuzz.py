"""Property-based fuzz of every subcommand's files and options (hypothesis): random and
hostile reports CSVs, parameter TOMLs, manifests and option values. Whatever they are,
each command exits 0 or 2, prints no traceback, says an error in one line, writes no NaN
or infinity, and leaves its input files as they were (tests/hostile.py); the two reports
CSV readers agree on every file, to the message; every parameters file a command writes
reads back.

The commands run in this process (trimouse.cli.main), a few hundred of them in all."""

from __future__ import annotations

import itertools
import math
from pathlib import Path

import numpy as np
import pytest
from calibration_set import write_calibration_set
from hostile import assert_well_behaved, digest, run_cli
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st
from trimouse.devices.columnar_framer import ItemColumns
from trimouse.devices.reports_csv import ReportsCsvSource
from trimouse.devices.reports_csv_columns import read_columns
from trimouse.estimator.config import describe_settings, setting_range
from trimouse.estimator.errors import InputError
from trimouse.estimator.params import nominal
from trimouse.estimator.params_toml import load_params, params_to_toml

from trimouse import cli

FUZZ = settings(
    max_examples=25,
    deadline=None,
    derandomize=True,  # the same examples on every run: CI is reproducible
    suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow],
)
_counter = itertools.count()

HOSTILE_WORDS = [
    "", " ", "1_0", "\u0661\u0662", "nan", "NaN", "inf", "-inf", "Infinity", "1e308",
    "-1e308", "1e10", "1e11", "0x10", "+.5", "5.", "1e", "-0", "+5", "2.5", "32768",
    "-32768", "99999999999999999999", "\u00e9", "\t", "a,b", "#", "\"1\"", "1 2",
    "0.001", "3", "1", "0", "-1", "1e-9", "1e9", "x" * 300,
]
hostile_word = st.one_of(
    st.sampled_from(HOSTILE_WORDS),
    st.floats(allow_nan=True, allow_infinity=True).map(repr),
    st.integers(min_value=-(10**25), max_value=10**25).map(str),
    st.text(st.characters(codec="utf-8", exclude_characters="\n\r"), max_size=6),
)


def _fresh(directory: Path, name: str) -> Path:
    """A new file name in ``directory`` for one example."""
    return directory / f"{next(_counter)}-{name}"


@pytest.fixture(scope="module")
def workdir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return tmp_path_factory.mktemp("fuzz")


@pytest.fixture(scope="module")
def params_file(workdir: Path) -> Path:
    path = workdir / "params.toml"
    path.write_text(params_to_toml(nominal(60.0, 400.0)))
    return path


@pytest.fixture(scope="module")
def small_log(workdir: Path) -> Path:
    rows = ["t,sensor,dx,dy"]
    for k in range(1, 120):
        rows.append(f"{0.004 * k:.3f},{1 + k % 3},{(k * 7) % 11 - 5},{(k * 5) % 9 - 4}")
    path = workdir / "small.csv"
    path.write_text("\n".join(rows) + "\n")
    return path


# --- reports CSV -------------------------------------------------------------------------


@st.composite
def reports_csv(draw: st.DrawFn) -> str:
    """A reports CSV, mostly well formed, with hostile fields, rows, headers and comments."""
    headers = ["t,sensor,dx,dy"] * 6 + ["t,sensor,dx,dy,squal", "sensor,t,dy,dx", "t,sensor,dx", ""]
    header = draw(st.sampled_from(headers))
    columns = header.split(",")
    lines = ["# fuzz"] if draw(st.booleans()) else []
    lines.append(header)
    t = draw(st.floats(min_value=0.0, max_value=10.0))
    for _ in range(draw(st.integers(min_value=0, max_value=40))):
        t += draw(st.floats(min_value=0.0, max_value=0.02))
        row = {
            "t": repr(t),
            "sensor": str(draw(st.integers(1, 3))),
            "dx": str(draw(st.integers(-200, 200))),
            "dy": str(draw(st.integers(-200, 200))),
            "squal": "87",
        }
        cells = [row.get(c, "0") for c in columns]
        mutation = draw(st.integers(0, 60))  # about one row in 15 is hostile
        if mutation == 0:
            cells[draw(st.integers(0, len(cells) - 1))] = draw(hostile_word)
        elif mutation == 1:
            cells.append(draw(hostile_word))
        elif mutation == 2 and len(cells) > 1:
            cells.pop()
        elif mutation == 3:
            lines.append(
                f"# status t={draw(hostile_word)} sensor={draw(hostile_word)} connected=0"
            )
        lines.append(",".join(cells))
    return "\n".join(lines) + draw(st.sampled_from(["\n", "", "\r\n"]))


def _read_streaming(path: Path) -> tuple[ItemColumns | None, str | None]:
    try:
        return ItemColumns.from_items(list(ReportsCsvSource(path))), None
    except InputError as err:
        return None, str(err)


def _read_columnar(path: Path, chunk: int) -> tuple[ItemColumns | None, str | None]:
    try:
        parts = list(read_columns(path, chunk))
    except InputError as err:
        return None, str(err)
    fields = ("kind", "t_s", "sensor", "a", "b")
    return ItemColumns(*(np.concatenate([getattr(p, f) for p in parts] or [np.zeros(0)])
                         for f in fields)), None  # fmt: skip


@FUZZ
@given(text=reports_csv(), method=st.sampled_from(["ekf", "lsq", "thesis"]))
def test_replay_takes_any_reports_csv(workdir, params_file, text, method):
    # GIVEN a hostile reports CSV
    log = _fresh(workdir, "reports.csv")
    log.write_text(text, newline="")
    # WHEN both readers read it
    ref, ref_err = _read_streaming(log)
    for chunk in (7, 2 << 20):
        got, got_err = _read_columnar(log, chunk)
        # THEN they read the same items or refuse it with the same message
        assert got_err == ref_err
        if ref is not None:
            for f in ("kind", "t_s", "sensor", "a", "b"):
                np.testing.assert_array_equal(getattr(got, f), getattr(ref, f), err_msg=f)
    # AND replay takes it or refuses it in one line, writing nothing non-finite
    inputs = digest([log, params_file])
    out = _fresh(workdir, "out.tum")
    gates = _fresh(workdir, "gates.jsonl")
    outcome = run_cli("replay", log, "--params", params_file, "--out", out, "--method", method,
                      "--gate-log", gates)  # fmt: skip
    assert_well_behaved(outcome, inputs, [out, gates])
    event(f"replay exit {outcome.code}")
    assert (outcome.code == 2) == (ref_err is not None), outcome.stderr
    if ref_err is not None:
        assert ref_err in outcome.stderr and not out.exists()


# --- parameters TOML ---------------------------------------------------------------------

SENSOR_KEYS = ["x_mm", "y_mm", "orientation_deg", "res_x_mm", "res_y_mm", "flip_y",
               "orientation_deg_std", "res_x_mm_std", "device"]  # fmt: skip
ESTIMATOR_KEYS = [name for name, *_ in describe_settings()]
toml_value = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True).map(
        lambda v: repr(v) if math.isfinite(v) else ("nan" if math.isnan(v) else
                                                     ("inf" if v > 0 else "-inf"))
    ),
    st.integers(min_value=-(10**20), max_value=10**20).map(str),
    st.sampled_from(["0", "-0.0", "2.5", "1e300", "-1e300", "1e-300", "true", '"x"', "[1, 2]",
                     "{a = 1}", "0.0001", "0.00009", "1.0", "1", "100001", "0.5", "360.0",
                     "-360.5", "5000.0", "5000.1", "1e-4", "10.0", "10.5"]),
)  # fmt: skip


@st.composite
def params_toml(draw: st.DrawFn) -> str:
    """The nominal parameters with a few values replaced, added or a sensor moved."""
    params = nominal(60.0, 400.0, with_std=draw(st.booleans()))
    sections = params_to_toml(params).split("[[sensor]]")
    for _ in range(draw(st.integers(1, 3))):
        kind = draw(st.integers(0, 3))
        if kind == 0:  # a sensor's value
            i = draw(st.integers(1, 3))
            key, value = draw(st.sampled_from(SENSOR_KEYS)), draw(toml_value)
            lines = [ln for ln in sections[i].splitlines() if not ln.startswith(f"{key} =")]
            at = draw(st.integers(1, len(lines)))
            lines.insert(at, f"{key} = {value}")
            sections[i] = "\n".join(lines) + "\n"
        elif kind == 1:  # an estimator key
            key, value = draw(st.sampled_from(ESTIMATOR_KEYS)), draw(toml_value)
            sections[3] = sections[3].rstrip("\n") + f"\n{key} = {value}\n"
        elif kind == 2:  # several estimator keys at the ends of their ranges together
            keys = draw(st.lists(st.sampled_from(ESTIMATOR_KEYS), min_size=2, max_size=8,
                                 unique=True))  # fmt: skip
            ends = [setting_range(k)[draw(st.integers(0, 1))] for k in keys]
            sections[3] = sections[3].rstrip("\n") + "".join(
                f"\n{k} = {v!r}" for k, v in zip(keys, ends, strict=True)) + "\n"
        else:  # one sensor where another is, or on a line through two others
            j, k = draw(st.permutations([1, 2, 3]))[:2]
            xy = [ln for ln in sections[k].splitlines() if ln.startswith(("x_mm =", "y_mm ="))]
            rest = [ln for ln in sections[j].splitlines()
                    if not ln.startswith(("x_mm =", "y_mm ="))]  # fmt: skip
            sections[j] = "\n".join(rest[:1] + xy + rest[1:]) + "\n"
    text = "[[sensor]]".join(sections)
    # an estimator key given twice is a TOML error, also fine: the file is refused
    return text


@FUZZ
@given(text=params_toml(), method=st.sampled_from(["ekf", "lsq", "thesis"]))
def test_every_command_taking_parameters_takes_any_toml(workdir, small_log, text, method):
    # GIVEN a hostile parameters file
    params = _fresh(workdir, "params.toml")
    params.write_text(text)
    inputs = digest([params, small_log])
    # WHEN it is shown, replayed with, and simulated from
    shown = run_cli("params", "show", params)
    assert_well_behaved(shown, inputs)
    out = _fresh(workdir, "out.tum")
    cov = _fresh(workdir, "cov.csv") if method != "thesis" else None
    extra = ["--covariance", cov] if cov else []
    replayed = run_cli("replay", small_log, "--params", params, "--out", out, "--method", method,
                       *extra)  # fmt: skip
    # THEN each takes it or refuses it the same way, in one line naming the file
    assert_well_behaved(replayed, inputs, [out] + ([cov] if cov else []))
    event(f"replay exit {replayed.code}")
    assert shown.code == replayed.code, (shown.stderr, replayed.stderr)
    rounded = _fresh(workdir, "rounded.toml")
    measured = run_cli("params", "rounding", small_log, "--params", params, "--out", rounded)
    assert_well_behaved(measured, inputs, [rounded])
    assert measured.code == shown.code, (shown.stderr, measured.stderr)
    if shown.code == 2:
        assert str(params) in shown.stderr and not out.exists()
    parsed = cli.build_parser("simulate").parse_args(
        ["simulate", "straight", "--out", str(workdir), "--params", str(params)]
    )
    from trimouse.cmd_simulate import config_from_args

    try:
        config_from_args(parsed)
        assert shown.code == 0
    except InputError as err:
        assert shown.code == 2 and str(err) in shown.stderr


# --- calibration manifest ----------------------------------------------------------------

MANIFEST_KEYS = ["distance_mm", "direction_deg", "angle_deg", "distance_std_mm", "angle_std_deg",
                 "heading_std_deg", "name", "file", "kind", "end_pose"]  # fmt: skip


@pytest.fixture(scope="module")
def manifest(workdir: Path) -> Path:
    return write_calibration_set(workdir / "calibration")


@FUZZ
@given(
    changes=st.lists(
        st.tuples(st.integers(0, 3), st.sampled_from(MANIFEST_KEYS), toml_value),
        min_size=1,
        max_size=2,
    ),
)
def test_calibrate_takes_any_manifest(manifest, changes):
    # GIVEN the small calibration set's manifest with a value or two replaced
    text = manifest.read_text()
    runs = text.split("[[run]]")
    for index, key, value in changes:
        lines = [ln for ln in runs[index + 1].splitlines() if not ln.startswith(f"{key} =")]
        runs[index + 1] = "\n".join([*lines, f"{key} = {value}", ""])
    hostile = manifest.parent / f"{next(_counter)}-manifest.toml"
    hostile.write_text("[[run]]".join(runs))
    files = [hostile, *manifest.parent.glob("*.csv"), manifest.parent / "nominal.toml"]
    inputs = digest(files)
    out = manifest.parent / f"{next(_counter)}-out.toml"  # checked as TOML
    # WHEN calibrated by the thesis's closed form (the least squares: tests/test_hostile_values)
    outcome = run_cli("calibrate", hostile, "--out", out, "--method", "thesis")
    # THEN a result that reads back, or one line
    assert_well_behaved(outcome, inputs, [out])
    event(f"calibrate exit {outcome.code}")
    if outcome.code == 0:
        load_params(out)
    else:
        assert not out.exists()


# --- option values -----------------------------------------------------------------------

# (argv before the flag, the flag, argv after it, run it whole or parse only)
OPTIONS = [
    (["replay", "{log}", "--params", "{params}", "--out", "{out}"], "--frame-period-s", True),
    (["replay", "{log}", "--params", "{params}", "--out", "{out}"], "--jobs", True),
    (["tune-gate", "{log}", "--params", "{params}"], "--pfa", True),
    (["params", "nominal", "--cpi", "400", "--out", "{out}"], "--radius-mm", True),
    (["params", "nominal", "--radius-mm", "60", "--out", "{out}"], "--cpi", True),
    (["params", "nominal", "--radius-mm", "60", "--cpi", "400", "--out", "{out}"], "--name",
     True),
    (["calibrate", "{manifest}", "--out", "{out}"], "--frame-period-s", False),
    (["simulate", "straight", "--out", "{out}"], "--rate", False),
    (["simulate", "straight", "--out", "{out}"], "--rates", False),
    (["simulate", "straight", "--out", "{out}"], "--speed-mm-s", False),
    (["simulate", "straight", "--out", "{out}"], "--turn-deg-s", False),
    (["simulate", "straight", "--out", "{out}"], "--jitter-us", False),
    (["simulate", "straight", "--out", "{out}"], "--latency-us", False),
    (["simulate", "straight", "--out", "{out}"], "--count-limit", False),
    (["simulate", "straight", "--out", "{out}"], "--faults", False),
    (["simulate", "straight", "--out", "{out}"], "--fault-duration-s", False),
    (["simulate", "straight", "--out", "{out}"], "--fault-sensors", False),
    (["simulate", "straight", "--out", "{out}"], "--seed", False),
    (["simulate", "straight", "--out", "{out}"], "--burst", False),
    (["simulate", "straight", "--out", "{out}"], "--res-step", False),
    (["live"], "--pose-rate", False),
    (["live"], "--duration", False),
    (["record", "--out", "{out}"], "--duration", False),
    (["identify", "--out", "{out}"], "--counts", False),
    (["identify", "--out", "{out}"], "--timeout", False),
    (["demo"], "--seed", False),
]
option_value = st.one_of(
    hostile_word,
    st.floats(allow_nan=False, allow_infinity=False).map(lambda v: f"{v:g}"),
    st.sampled_from(["0", "-5", "1e7", "1e-9", "1e-7", "10", "0.5", "1000", "1,2,3",
                     "125,500,1000", "1:0.1:0.2", "4:1:2", "1:2:1", "2:0.5:-1", "a\nb"]),
)  # fmt: skip


@settings(FUZZ, max_examples=80)
@given(case=st.sampled_from(OPTIONS), value=option_value)
def test_every_option_takes_any_value(workdir, params_file, small_log, manifest, case, value):
    before, flag, whole = case
    out = _fresh(workdir, "out.toml" if before[0] == "params" else "out")
    names = {"log": small_log, "params": params_file, "out": out, "manifest": manifest}
    argv = [a.format(**names) for a in before] + [f"{flag}={value}"]
    inputs = digest([small_log, params_file, manifest])
    if whole:
        # WHEN the command runs with the value
        outcome = run_cli(*argv)
        # THEN it works or refuses the value in one line naming the flag as typed
        assert_well_behaved(outcome, inputs, [out])
        event(f"{argv[0]} exit {outcome.code}")
        if outcome.code == 2:
            assert flag in outcome.stderr
        if outcome.code == 0 and argv[0] == "params":
            # every file the command writes reads back, the name as it was given
            assert load_params(out).name == (value if flag == "--name" else "nominal")
        return
    # WHEN only parsed (these commands simulate for seconds or open devices)
    try:
        args = cli.build_parser(argv[0]).parse_args(argv)
    except SystemExit as exit_:
        assert exit_.code == 2
        event(f"{argv[0]} refused")
        return
    event(f"{argv[0]} taken")
    # THEN what was taken is a finite number of its range (or a list of them)
    parsed = getattr(args, flag.lstrip("-").replace("-", "_"))
    numbers = parsed if isinstance(parsed, list | tuple) else [parsed]
    for number in numbers:
        if isinstance(number, int | float):
            assert math.isfinite(number)

"""The README stays true: its settings table, its commands, its set-up lines."""

from __future__ import annotations

import importlib
import re
import subprocess
import sys
from pathlib import Path

import pytest
from conftest import run_trimouse
from figures import assert_figure
from trimouse.devices.tum import read_tum

from trimouse.cli import COMMAND_MODULES, build_parser, command_name

ROOT = Path(__file__).resolve().parent.parent
README = (ROOT / "README.md").read_text()
INSTALL = (
    "python3 -m venv .venv && .venv/bin/pip install -e '.[test]' "
    "&& .venv/bin/trimouse demo --out demo"
)
TEST = ".venv/bin/python -m pytest"


def test_the_settings_are_listed_once_in_docs_not_here():
    # the table lives in docs/formats.md (tests/test_docs.py keeps it generated)
    assert "<!-- settings:start -->" not in README
    assert "trimouse params settings" in README and "docs/formats.md" in README


def test_the_two_setup_commands_are_there_and_ci_runs_the_test_command():
    setup = README[README.index("## Set up") : README.index("## Conventions")]
    commands = [line.strip() for line in setup.splitlines() if line.startswith("    ")]
    assert commands == [INSTALL, TEST]
    ci = (ROOT / ".ci" / "run").read_text()
    assert TEST in ci and "pip install --quiet -e '.[test]'" in ci


def test_every_trimouse_command_in_the_readme_exists():
    parser = build_parser()
    sub = next(a for a in parser._actions if a.dest == "command")
    known = set(sub.choices)
    prose = "\n".join(ln for ln in README.splitlines() if not ln.startswith("#"))  # no headings
    used = set(re.findall(r"`?trimouse ([a-z][a-z-]+)", prose))
    assert "live" in used and "calibrate" in used  # the search finds them at all
    assert used <= known, used - known


def test_each_command_module_defines_the_command_its_name_says():
    # the command line imports only the module of the command it runs, found by its name
    for module_name in COMMAND_MODULES:
        module = importlib.import_module(module_name)
        assert module.NAME == command_name(module_name), module_name
        parser = build_parser(module.NAME)
        sub = next(a for a in parser._actions if a.dest == "command")
        assert set(sub.choices) == {module.NAME}


def test_every_benchmark_named_in_the_readme_exists():
    for script in re.findall(r"benchmarks/([a-z_]+\.py)", README):
        assert (ROOT / "benchmarks" / script).exists(), script


def test_the_main_job_runs(tmp_path):
    result = run_trimouse("demo", "--out", tmp_path / "demo", timeout=600)
    assert result.returncode == 0, result.stderr
    lines = result.stdout.splitlines()
    rows = {line.split()[0]: line for line in lines if line.startswith(("thesis ", "ekf "))}
    assert set(rows) == {"thesis", "ekf"}
    for row in rows.values():
        error_mm = float(row.split()[5])
        assert 0.0 <= error_mm < 1000.0  # a 16 m square on a flat floor, true parameters
    png = tmp_path / "demo" / "paths.png"
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert_figure(png, ["x (m)", "y (m)"])  # and paths.svg beside it


def test_the_python_api_example_runs_and_gives_the_replays_poses(tmp_path):
    start = README.index("<!-- python-api:start -->\n```python\n") + len(
        "<!-- python-api:start -->\n```python\n"
    )
    example = README[start : README.index("```\n<!-- python-api:end -->")]
    assert 5 <= len(example.splitlines()) <= 12
    run = tmp_path / "run"
    assert run_trimouse("simulate", "arc", "--out", run).returncode == 0
    result = run_trimouse("replay", run / "reports.csv", "--params", run / "params.toml",
                          "--out", run / "ekf.tum")  # fmt: skip
    assert result.returncode == 0, result.stderr
    result = subprocess.run([sys.executable, "-c", example], cwd=tmp_path, capture_output=True,
                            text=True, timeout=300)  # fmt: skip
    assert result.returncode == 0, result.stderr
    n, t, x_mm, y_mm, phi, sd_x_mm, sd_y_mm, sd_phi = result.stdout.split()
    tum = read_tum(run / "ekf.tum")
    assert int(n) == len(tum)
    assert (float(t), float(x_mm), float(y_mm)) == pytest.approx(tuple(tum[-1, :3]), abs=1e-6)
    assert float(phi) == pytest.approx(tum[-1, 3], abs=1e-9)
    assert 0 < float(sd_x_mm) < 100 and 0 < float(sd_y_mm) < 100 and 0 < float(sd_phi) < 0.1

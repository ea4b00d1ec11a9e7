"""``trimouse --version`` and ``trimouse.__version__`` say the installed distribution's
version, the one pyproject.toml declares."""

from __future__ import annotations

import tomllib
from importlib.metadata import version
from pathlib import Path

from conftest import run_trimouse

import trimouse

DECLARED = tomllib.loads((Path(__file__).resolve().parents[2] / "pyproject.toml").read_text())[
    "project"
]["version"]


def test_package_version_is_the_distributions():
    assert trimouse.__version__ == version("trimouse") == DECLARED


def test_version_flag_prints_it_and_exits_zero():
    result = run_trimouse("--version")
    assert result.returncode == 0, result.stderr
    assert result.stdout == f"trimouse {DECLARED}\n"
    assert result.stderr == ""


def test_version_is_in_the_help():
    result = run_trimouse("--help")
    assert result.returncode == 0
    assert "--version" in result.stdout

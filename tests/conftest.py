from __future__ import annotations

import os

# One BLAS thread: on a 2-core machine two BLAS threads per solve fight with the other tests
# and the QEMU guest (scipy's trf SVD measured up to ~100x slower). Set before numpy loads.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")

import subprocess
import sys
from collections.abc import Callable
from pathlib import Path

import pytest
from trimouse.estimator.params import nominal
from trimouse.estimator.params_toml import save_params


def run_trimouse(
    *args: str, cwd: Path | None = None, timeout: float = 300
) -> subprocess.CompletedProcess:
    """The real command, in a subprocess (exit status, stderr and files as a user sees them)."""
    return subprocess.run(
        [sys.executable, "-m", "trimouse", *map(str, args)],
        capture_output=True,
        text=True,
        cwd=cwd,
        timeout=timeout,
    )


@pytest.fixture
def nominal_params_file(tmp_path: Path) -> Path:
    path = tmp_path / "params.toml"
    save_params(path, nominal(60.0, 400.0))
    return path


# -- the HIL rig (tests/hil/): one guest boot per scenario, shared by the test files that check
# its outcomes (a boot costs 10-30 s under TCG, a scenario minutes). The rig's modules are
# imported by its fixtures alone: a session without HIL tests, and the copy of this file that
# tests/test_packaging.py runs against the installed wheel, have no need of tests/hil.


def _on_the_rig(
    tmp_path_factory: pytest.TempPathFactory, name: str, scenario: Callable[[Path], dict]
) -> tuple[dict, Path]:
    """``scenario`` run in a fresh workdir; a skip naming the reason when the rig cannot run
    here or its guest lacks a prerequisite."""
    from hil.prerequisites import RigUnavailable, missing_prerequisite

    why = missing_prerequisite()
    if why:
        pytest.skip(why)
    work = tmp_path_factory.mktemp(name)
    try:
        return scenario(work), work
    except RigUnavailable as why:
        pytest.skip(str(why))


@pytest.fixture(scope="session")
def rig_run(tmp_path_factory: pytest.TempPathFactory) -> tuple[dict, Path]:
    """The recorder's guest boot (hil.recorder_scenario) and its workdir."""
    from hil.recorder_scenario import run_recorder_scenario

    return _on_the_rig(tmp_path_factory, "hil", run_recorder_scenario)


@pytest.fixture(scope="session")
def motion_run(tmp_path_factory: pytest.TempPathFactory) -> dict:
    """The motion run's guest boot (hil.motion_scenario), read back (hil.motion_analysis)."""
    from hil.motion_analysis import analyse_motion_run
    from hil.motion_scenario import run_motion_scenario

    r, work = _on_the_rig(tmp_path_factory, "hil_motion", run_motion_scenario)
    return analyse_motion_run(r, work)

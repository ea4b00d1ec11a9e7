from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from estimator.params import nominal
from estimator.params_toml import save_params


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

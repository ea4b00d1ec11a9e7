from __future__ import annotations

import os

# One BLAS thread: on a 2-core machine two BLAS threads per solve fight with the other tests
# and the QEMU guest (scipy's trf SVD measured up to ~100x slower). Set before numpy loads.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")

import subprocess
import sys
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

"""The EKF kernels' cache on a read-only system (a robot's image): numba must not refuse."""

from __future__ import annotations

import os
import subprocess
import sys

from trimouse.estimator import numba_cache_usable


def test_read_only_package_and_home_fall_back_to_a_temporary_cache(tmp_path, monkeypatch):
    monkeypatch.setenv("NUMBA_CACHE_DIR", "")  # restored at the end: the function sets it
    monkeypatch.delenv("NUMBA_CACHE_DIR")
    package = tmp_path / "site" / "estimator"
    home = tmp_path / "home"
    package.mkdir(parents=True)
    home.mkdir()
    package.chmod(0o555)
    home.chmod(0o555)
    monkeypatch.setattr(os, "access", lambda path, mode: not str(path).startswith(str(tmp_path)))
    try:
        assert numba_cache_usable(str(package), str(home))
        folder = os.environ["NUMBA_CACHE_DIR"]
        assert os.path.isdir(folder) and not folder.startswith(str(tmp_path))
    finally:
        package.chmod(0o755)
        home.chmod(0o755)


def test_writable_package_needs_no_fallback(tmp_path, monkeypatch):
    monkeypatch.setenv("NUMBA_CACHE_DIR", "")  # restored at the end: the function sets it
    monkeypatch.delenv("NUMBA_CACHE_DIR")
    assert numba_cache_usable(str(tmp_path), str(tmp_path))
    assert "NUMBA_CACHE_DIR" not in os.environ


def test_nothing_writable_says_so(tmp_path, monkeypatch):
    monkeypatch.setenv("NUMBA_CACHE_DIR", "")  # restored at the end: the function sets it
    monkeypatch.delenv("NUMBA_CACHE_DIR")
    monkeypatch.setattr(os, "access", lambda path, mode: False)
    monkeypatch.setattr("tempfile.gettempdir", lambda: str(tmp_path / "missing" / "deeper"))
    (tmp_path / "missing").write_text("a file, not a folder")
    assert not numba_cache_usable(str(tmp_path), str(tmp_path))


def test_the_ekf_runs_with_a_read_only_home_and_cache_dir_unset(tmp_path):
    # a real process: HOME unwritable, no NUMBA_CACHE_DIR, the EKF builds and steps
    home = tmp_path / "home"
    home.mkdir()
    env = {k: v for k, v in os.environ.items() if k != "NUMBA_CACHE_DIR"}
    env["HOME"] = str(home)
    code = (
        "import numpy as np\n"
        "from trimouse.estimator.params import nominal\nfrom estimator.ekf import EkfOdometry\n"
        "from trimouse.estimator.records import Frame\n"
        "e = EkfOdometry(nominal(60, 400))\n"
        "r = e.update(Frame(0.0, 0.008, np.array([[3.0, 0], [1, 2], [0, 1]]), np.ones(3, bool)))\n"
        "print(r.pose.t_s)\n"
    )
    result = subprocess.run(
        [sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=300
    )
    assert result.returncode == 0, result.stderr[-2000:]
    assert result.stdout.strip() == "0.008"

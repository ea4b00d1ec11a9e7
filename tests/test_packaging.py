"""The install's shape: one top-level name in site-packages, and the layers' import rules
(``trimouse.estimator`` <- ``trimouse.devices`` <- ``trimouse.calibration`` <- the
application; no arrow upwards)."""

from __future__ import annotations

import ast
import os
import re
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
LIBRARY = ("estimator", "devices", "calibration")  # source folders of trimouse.<name>
# what each library package may import of ours, besides itself
ALLOWED = {
    "estimator": set(),
    "devices": {"estimator"},
    "calibration": {"estimator", "devices"},
}


def _imports(path: Path) -> list[tuple[int, str]]:
    """(line, module) of every import of ``trimouse`` or of a bare library name."""
    found = []
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names = [node.module]
        elif isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        else:
            continue
        for name in names:
            top = name.split(".")[0]
            if top == "trimouse" or top in LIBRARY:
                found.append((node.lineno, name))
    return found


@pytest.mark.parametrize("package", LIBRARY)
def test_library_packages_import_only_the_layers_below_them(package: str) -> None:
    bad = []
    for path in sorted((REPO / package).rglob("*.py")):
        for line, name in _imports(path):
            parts = name.split(".")
            where = f"{path.relative_to(REPO)}:{line}: {name}"
            if parts[0] in LIBRARY:
                bad.append(f"{where} (a bare top-level name: import trimouse.{name})")
            elif len(parts) < 2 or parts[1] not in LIBRARY:
                bad.append(f"{where} (the application)")
            elif parts[1] != package and parts[1] not in ALLOWED[package]:
                bad.append(f"{where} (a layer above {package})")
    assert not bad, "\n".join(bad)


def test_the_application_imports_the_library_by_its_installed_names() -> None:
    bare = [
        f"{path.relative_to(REPO)}:{line}: {name}"
        for folder in ("trimouse", "tests", "benchmarks")
        for path in sorted((REPO / folder).rglob("*.py"))
        for line, name in _imports(path)
        if name.split(".")[0] in LIBRARY
    ]
    assert not bare, "\n".join(bare)


@pytest.fixture(scope="module")
def installed_wheel(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    """(the wheel pip builds from this checkout, a folder it is installed into, no deps)."""
    out = tmp_path_factory.mktemp("wheel")
    source = out / "source"  # a copy: pip builds in the tree it is given (build/, egg-info)
    source.mkdir()
    for name in ("pyproject.toml", "README.md"):
        shutil.copy(REPO / name, source / name)
    for folder in ("estimator", "devices", "calibration", "trimouse"):
        shutil.copytree(REPO / folder, source / folder,
                        ignore=shutil.ignore_patterns("__pycache__"))
    subprocess.run(
        [sys.executable, "-m", "pip", "wheel", "--quiet", "--no-deps", "-w", str(out),
         str(source)],
        check=True,
        capture_output=True,
    )
    (wheel,) = out.glob("trimouse-*.whl")
    site = out / "site"
    subprocess.run(
        [sys.executable, "-m", "pip", "install", "--quiet", "--no-deps", "--target", str(site),
         str(wheel)],
        check=True,
        capture_output=True,
    )
    return wheel, site


def _installed_env(site: Path) -> dict[str, str]:
    """The test environment's dependencies, but trimouse from ``site`` alone."""
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    env["PYTHONPATH"] = str(site)
    return env


def test_the_wheel_installs_one_top_level_name(installed_wheel: tuple[Path, Path]) -> None:
    wheel, site = installed_wheel
    names = zipfile.ZipFile(wheel).namelist()
    top = {n.split("/")[0] for n in names}
    assert {t for t in top if not t.endswith(".dist-info")} == {"trimouse"}
    for expected in (
        "trimouse/estimator/ekf.py",
        "trimouse/devices/udev/70-trimouse.rules",
        "trimouse/devices/foxglove/trimouse-layout.json",
        "trimouse/calibration/lsq/solve.py",
        "trimouse/estimator/py.typed",
        "trimouse/msg/MouseCounts.msg",
        "trimouse/cli.py",
    ):
        assert expected in names
    # installed from the wheel (not the checkout), the package imports from anywhere
    probe = subprocess.run(
        [sys.executable, "-c",
         "import trimouse.estimator.params as m, trimouse.cli; print(m.__file__)"],
        cwd=site.parent,
        env=_installed_env(site),
        capture_output=True,
        text=True,
        check=True,
    )
    assert Path(probe.stdout.strip()).is_relative_to(site)


# the ecosystem's readers (rosbags, mcap with the schemas, evo) on a non-editable install
ECOSYSTEM_TESTS = ("test_export.py", "test_foxglove.py", "test_evo.py")


def test_the_ecosystem_tests_pass_on_the_installed_wheel(
    installed_wheel: tuple[Path, Path], tmp_path: Path
) -> None:
    _, site = installed_wheel
    tests = tmp_path / "tests"
    tests.mkdir()
    for name in ("conftest.py", *ECOSYSTEM_TESTS):
        shutil.copy(REPO / "tests" / name, tests / name)
    shutil.copy(REPO / "README.md", tmp_path / "README.md")  # test_evo reads its commands
    run = subprocess.run(
        [sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", "tests",
         "-W", "ignore::DeprecationWarning"],
        cwd=tmp_path,
        env=_installed_env(site),
        capture_output=True,
        text=True,
        timeout=900,
    )
    assert run.returncode == 0, run.stdout[-3000:] + run.stderr[-2000:]
    assert re.search(r"(\d+) passed", run.stdout), run.stdout[-2000:]
    assert "skipped" not in run.stdout, run.stdout[-2000:]

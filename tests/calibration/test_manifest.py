"""Calibration manifests (docs/formats.md section 3): parsed, and bad ones refused."""

from __future__ import annotations

from pathlib import Path

import pytest
from conftest import run_trimouse
from trimouse.calibration.manifest import load_manifest
from trimouse.estimator.errors import InputError
from trimouse.estimator.params import nominal
from trimouse.estimator.params_toml import save_params

GOOD = """params = "nominal.toml"

[[run]]
file = "a.csv"
kind = "translation"
distance_mm = 1000.0
direction_deg = 120.0

[[run]]
file = "a.csv"
kind = "rotation"
angle_deg = -1800.0

[[run]]
file = "a.csv"
kind = "pose"
end_pose = [0.0, 0.0, 360.0]
end_pose_std = [1.0, 1.0, 0.2]
"""


@pytest.fixture
def folder(tmp_path: Path) -> Path:
    save_params(tmp_path / "nominal.toml", nominal(60.0, 400.0))
    (tmp_path / "a.csv").write_text("t,sensor,dx,dy\n0.001,1,1,0\n")
    return tmp_path


def _write(folder: Path, text: str) -> Path:
    path = folder / "manifest.toml"
    path.write_text(text)
    return path


def test_good_manifest(folder: Path) -> None:
    m = load_manifest(_write(folder, GOOD))
    assert [r.kind for r in m.runs] == ["translation", "rotation", "pose"]
    assert m.runs[0].file == (folder / "a.csv").resolve()
    assert m.runs[0].known_end_pose()[1] == pytest.approx(1000.0 * 3**0.5 / 2)
    assert m.runs[1].known_end_pose() == (0.0, 0.0, -1800.0)
    assert m.runs[2].end_pose_std() == (1.0, 1.0, 0.2)
    assert m.params.sensors[0].y_mm == pytest.approx(60.0)


BAD = [
    # (replace this, with this, expected field, expected words, expected line)
    ('file = "a.csv"\nkind = "translation"', 'file = "nope.csv"\nkind = "translation"',
     "run[1].file", "no such run file", 4),
    ('kind = "rotation"', 'kind = "spiral"', "run[2].kind", "unknown kind", 11),
    ("distance_mm = 1000.0\n", "", "run[1].distance_mm", "missing", 3),
    ("distance_mm = 1000.0", "distance_m = 1.0", "run[1].distance_m", "wrong units", 6),
    ("angle_deg = -1800.0", "angle_rad = -31.4", "run[2].angle_rad", "wrong units", 12),
    ("distance_mm = 1000.0", 'distance_mm = "1000 mm"', "run[1].distance_mm",
     "expected a number", 6),
    ("distance_mm = 1000.0", "distance_mm = -5.0", "run[1].distance_mm", "positive", 6),
    ("direction_deg = 120.0", "direction_deg = 120.0\ncolour = 1", "run[1].colour",
     "unknown key", 8),
    ("end_pose = [0.0, 0.0, 360.0]", "end_pose = [0.0, 360.0]", "run[3].end_pose",
     "expected [x_mm, y_mm, phi_deg]", 17),
    ('params = "nominal.toml"', 'params = "missing.toml"', "params",
     "no such parameters file", 1),
]


@pytest.mark.parametrize(("old", "new", "field", "words", "line"), BAD)
def test_bad_manifest_refused(
    folder: Path, old: str, new: str, field: str, words: str, line: int
) -> None:
    assert old in GOOD
    path = _write(folder, GOOD.replace(old, new, 1))
    with pytest.raises(InputError) as err:
        load_manifest(path)
    assert err.value.field == field
    assert words in err.value.reason
    assert err.value.line == line
    assert str(path) in str(err.value)


@pytest.mark.parametrize(("old", "new", "field", "words", "line"), BAD[:5])
def test_cli_refuses_bad_manifest_with_exit_2_and_one_line(
    folder: Path, old: str, new: str, field: str, words: str, line: int
) -> None:
    path = _write(folder, GOOD.replace(old, new, 1))
    out = folder / "out.toml"
    proc = run_trimouse("calibrate", path, "--out", out)
    assert proc.returncode == 2, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1, proc.stderr
    assert field in lines[0] and words in lines[0] and f":{line}:" in lines[0]
    assert "Traceback" not in proc.stderr
    assert not out.exists()


def test_cli_missing_manifest_exit_2(tmp_path: Path) -> None:
    proc = run_trimouse("calibrate", tmp_path / "none.toml", "--out", tmp_path / "o.toml")
    assert proc.returncode == 2
    assert "no such file" in proc.stderr and len(proc.stderr.strip().splitlines()) == 1


def test_thesis_method_needs_its_experiments(folder: Path) -> None:
    proc = run_trimouse("calibrate", _write(folder, GOOD), "--out", folder / "o.toml",
                        "--method", "thesis")
    assert proc.returncode == 2
    assert "missing: experiment 1" in proc.stderr

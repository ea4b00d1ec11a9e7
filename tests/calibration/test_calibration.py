"""Offline calibration on simulated sets with true parameters off nominal.

The hidden truth: radius +-3 %, orientation +-1.5 deg (plus a 0.3 deg axis remainder the
thesis's model cannot express), resolutions +-12 %; flat floor (height modulation, noise),
1 kHz mice with jitter. Seeds 0-2, the thesis's full procedure (5 runs per sensor, 5 x 360).
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from conftest import run_trimouse
from trimouse.calibration import lsq
from trimouse.calibration.closed_form import calibrate_closed_form
from trimouse.calibration.manifest import load_manifest
from trimouse.calibration.simulated import (
    MANIFEST_FILE,
    TRUTH_FILE,
    with_wild_frames,
    write_calibration_set,
)
from trimouse.estimator import se2
from trimouse.estimator.params_toml import load_params

SEEDS = (0, 1, 2)
RES = [j for j, n in enumerate(lsq.PARAM_NAMES) if n.startswith("res")]
PSI = [j for j, n in enumerate(lsq.PARAM_NAMES) if n.startswith("psi")]
POS = [j for j, n in enumerate(lsq.PARAM_NAMES) if n[0] in "xy"]


def _errors(values: np.ndarray, truth: np.ndarray) -> np.ndarray:
    """Errors in the units of the tolerances: relative for resolutions, deg, mm."""
    e = values - truth
    out = e.copy()
    out[RES] = e[RES] / truth[RES]
    out[PSI] = np.degrees(e[PSI])
    return out


@pytest.fixture(scope="module")
def calibrated(tmp_path_factory: pytest.TempPathFactory) -> list[dict]:
    out = []
    for seed in SEEDS:
        d = tmp_path_factory.mktemp(f"cal{seed}")
        write_calibration_set(d, seed, "flat")
        manifest = load_manifest(d / "manifest.toml")
        data = [lsq.frame_run(r, lsq.DEFAULT_FRAME_S) for r in manifest.runs]
        result = lsq.calibrate_lsq(manifest, runs_data=data)
        cf = calibrate_closed_form(manifest)
        truth = lsq.param_vector(load_params(d / TRUTH_FILE))
        out.append(
            dict(dir=d, manifest=manifest, data=data, lsq=result, cf=cf, truth=truth)
        )
    return out


def test_the_command_writes_the_library_set(calibrated: list[dict], tmp_path: Path) -> None:
    """``trimouse simulate calibration`` writes the set the library writes for its seed."""
    out = tmp_path / "set"
    done = run_trimouse("simulate", "calibration", "--out", out, "--seed", "0")
    assert done.returncode == 0, done.stderr
    assert f"seed 0, surface flat) -> {out / MANIFEST_FILE}" in done.stdout
    assert f"hidden truth in {out / TRUTH_FILE}" in done.stdout
    library = calibrated[0]["dir"]
    runs = sorted(p.name for p in library.glob("*.csv"))
    assert len(runs) == 16 and runs == sorted(p.name for p in out.glob("*.csv"))
    for name in runs:
        assert (out / name).read_bytes() == (library / name).read_bytes(), name
    truth = lsq.param_vector(load_params(out / TRUTH_FILE))
    np.testing.assert_array_equal(truth, calibrated[0]["truth"])
    assert len(load_manifest(out / MANIFEST_FILE).runs) == 16


def test_truth_is_off_nominal(calibrated: list[dict]) -> None:
    for c in calibrated:
        nom = lsq.param_vector(c["manifest"].params)
        off = np.abs(_errors(nom, c["truth"]))
        assert off[RES].max() > 0.03  # resolutions several % off
        assert off[PSI].max() > 0.3  # orientations tenths of degrees off
        assert off[POS].max() > 0.5


def test_lsq_recovers_parameters_within_tolerance(calibrated: list[dict]) -> None:
    for c in calibrated:
        err = np.abs(_errors(c["lsq"].values, c["truth"]))
        assert not c["lsq"].undetermined
        assert err[RES].max() < 0.003, err[RES]
        assert err[PSI].max() < 0.1, err[PSI]
        assert err[POS].max() < 0.5, err[POS]


def test_lsq_std_is_honest(calibrated: list[dict]) -> None:
    z = np.concatenate([(c["lsq"].values - c["truth"]) / c["lsq"].std for c in calibrated])
    assert np.all(np.isfinite(z))
    assert np.mean(np.abs(z) <= 3.0) >= 0.95, np.round(z, 2)
    # and not absurdly conservative either
    assert np.sqrt(np.mean(z**2)) > 0.3


def test_lsq_at_least_as_good_as_closed_form(calibrated: list[dict]) -> None:
    e_l = np.array([np.abs(_errors(c["lsq"].values, c["truth"])) for c in calibrated])
    e_c = np.array([np.abs(_errors(c["cf"].values, c["truth"])) for c in calibrated])
    tol = np.zeros(lsq.N_MAIN)
    tol[RES], tol[PSI], tol[POS] = 0.003, 0.1, 0.5
    # per parameter, over the seeds: rms no worse than the closed form's (up to a
    # quarter of the tolerance: on parameters both get right, the noise decides)
    rms_l, rms_c = np.sqrt((e_l**2).mean(axis=0)), np.sqrt((e_c**2).mean(axis=0))
    assert np.all(rms_l <= rms_c + 0.25 * tol), (rms_l / tol, rms_c / tol)
    # per class, clearly better where the thesis neglects something (r_x != r_y in eq. 1,
    # the axis remainder): the orientations
    assert rms_l[PSI].mean() < 0.5 * rms_c[PSI].mean()
    # resolutions and radii: both are limited by the same run-to-run floor effects
    for idx in (RES, POS):
        assert rms_l[idx].mean() <= rms_c[idx].mean() + 0.1 * tol[idx].mean()


def test_without_rotation_positions_are_named_undetermined(calibrated: list[dict]) -> None:
    c = calibrated[0]
    manifest = c["manifest"]
    keep = [k for k, r in enumerate(manifest.runs) if r.kind != "rotation"]
    sub = type(manifest)(manifest.path, manifest.params_path, manifest.params,
                         tuple(manifest.runs[k] for k in keep))
    result = lsq.calibrate_lsq(sub, runs_data=[c["data"][k] for k in keep])
    assert set(result.undetermined) == {"x1", "y1", "x2", "y2", "x3", "y3"}
    text = "\n".join(result.warnings)
    assert "undetermined" in text and "rotation" in text
    # no confident number: no std for what is undetermined, kept at the start
    for s, n in zip(result.params.sensors, manifest.params.sensors, strict=True):
        assert s.x_mm_std is None and s.y_mm_std is None
        assert abs(s.x_mm - n.x_mm) < 1e-6 and abs(s.y_mm - n.y_mm) < 1e-6
    # what the runs do determine is still right
    err = np.abs(_errors(result.values, c["truth"]))
    assert err[RES].max() < 0.003 and err[PSI].max() < 0.1


def test_one_direction_only_names_the_tied_parameters(calibrated: list[dict]) -> None:
    c = calibrated[0]
    manifest = c["manifest"]
    keep = [k for k, r in enumerate(manifest.runs)
            if r.kind == "rotation" or (r.kind == "translation" and r.direction_deg == 0.0)]
    sub = type(manifest)(manifest.path, manifest.params_path, manifest.params,
                         tuple(manifest.runs[k] for k in keep))
    result = lsq.calibrate_lsq(sub, runs_data=[c["data"][k] for k in keep])
    assert result.undetermined
    assert any("psi" in n or "res" in n for n in result.undetermined)
    assert any("minimum run set" in w for w in result.warnings)


def test_deterministic(calibrated: list[dict]) -> None:
    c = calibrated[1]
    again = lsq.calibrate_lsq(c["manifest"], runs_data=c["data"])
    np.testing.assert_array_equal(again.values, c["lsq"].values)


def test_integrate_path_matches_se2() -> None:
    rng = np.random.default_rng(3)
    xi = rng.normal(size=(50, 3)) * [5.0, 5.0, 0.3]
    xi[::7, 2] = 0.0
    path = lsq.integrate_path(xi)
    pose = np.zeros(3)
    for k in range(len(xi)):
        pose = se2.compose(pose, se2.exp(xi[k]))
        np.testing.assert_allclose(path[k + 1], pose, atol=1e-9)


def test_closed_form_eq1_neglects_resolution_ratio() -> None:
    """Eq. 1 on exact sums: delta' = atan((ry/rx) tan delta) when rx != ry (derived)."""
    delta, rx, ry = math.radians(1.5), 0.06, 0.066
    sx, sy = 1000 * math.cos(delta) / rx, 1000 * math.sin(delta) / ry
    got = math.atan2(sy, sx)
    assert math.isclose(math.tan(got), (rx / ry) * math.tan(delta), rel_tol=1e-12)
    assert abs(math.degrees(got - delta)) > 0.1  # 12 % of 1.5 deg


REDUCED = [0, 1, 5, 6, 10, 11, 15]  # two runs per direction and the rotation


def _reduced(c: dict, data: list | None = None) -> tuple:
    manifest = c["manifest"]
    sub = type(manifest)(manifest.path, manifest.params_path, manifest.params,
                         tuple(manifest.runs[k] for k in REDUCED))
    data = c["data"] if data is None else data
    return sub, [data[k] for k in REDUCED]


def test_soft_l1_loss_recovers_on_a_reduced_set(calibrated: list[dict]) -> None:
    sub, data = _reduced(calibrated[2])
    result = lsq.calibrate_lsq(sub, runs_data=data, loss="soft_l1")
    err = np.abs(_errors(result.values, calibrated[2]["truth"]))
    assert not result.undetermined
    assert err[RES].max() < 0.003 and err[PSI].max() < 0.1 and err[POS].max() < 0.5


def _in_tolerance_units(err: np.ndarray) -> np.ndarray:
    tol = np.zeros(lsq.N_MAIN)
    tol[RES], tol[PSI], tol[POS] = 0.003, 0.1, 0.5
    return np.abs(err) / tol


@pytest.mark.parametrize("index", [0, 2])
def test_soft_l1_rejects_wild_frames_where_linear_loss_degrades(
    calibrated: list[dict], index: int
) -> None:
    c = calibrated[index]
    sub, data = _reduced(c, with_wild_frames(c["data"], seed=7 + index))
    robust = lsq.calibrate_lsq(sub, runs_data=data, loss="soft_l1")
    linear = lsq.calibrate_lsq(sub, runs_data=data, loss="linear")
    err = np.abs(_errors(robust.values, c["truth"]))
    assert not robust.undetermined
    assert err[RES].max() < 0.003, err[RES]
    assert err[PSI].max() < 0.1, err[PSI]
    assert err[POS].max() < 0.5, err[POS]
    # the std stays honest (computed at the optimum with the robust weights)
    z = (robust.values - c["truth"]) / robust.std
    assert np.all(np.isfinite(z)) and np.sum(np.abs(z) > 3.0) <= 1, np.round(z, 2)
    # the linear loss on the same runs visibly degrades: out of tolerance, and several
    # times worse than soft_l1 (in units of the tolerances)
    u_robust = _in_tolerance_units(_errors(robust.values, c["truth"]))
    u_linear = _in_tolerance_units(_errors(linear.values, c["truth"]))
    assert u_linear.max() > 1.0, u_linear
    assert u_linear.max() > 3.0 * u_robust.max(), (u_linear.max(), u_robust.max())
    assert np.sqrt(np.mean(u_linear**2)) > 3.0 * np.sqrt(np.mean(u_robust**2))


def test_cli_calibrate_writes_params_with_std_and_table(
    calibrated: list[dict], tmp_path: Path
) -> None:
    from conftest import run_trimouse

    c = calibrated[0]
    out = tmp_path / "cal.toml"
    proc = run_trimouse("calibrate", c["dir"] / "manifest.toml", "--out", out, "--method",
                        "thesis", "--report", tmp_path / "rep")
    assert proc.returncode == 0, proc.stderr
    assert "Ra1" in proc.stdout and "+-" in proc.stdout
    params = load_params(out)
    assert params.sensors[0].res_x_mm_std is not None
    assert (tmp_path / "rep" / "report.txt").exists()

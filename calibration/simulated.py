"""A complete simulated calibration set: runs, manifest, nominal and (hidden) true parameters.

:func:`write_calibration_set` draws a hidden true robot off the nominal one (thesis
geometry, radius 60 mm, 400 CPI) by: radius +-3 %, position angle delta +-1.5 deg (the
thesis's disorientation, moving the sensor along its circle with its axes), an axis
orientation beyond the thesis's model of +-0.3 deg, each resolution +-12 % (all uniform),
and simulates with :mod:`devices.simulator` (the truth model, independent of the
estimator's) the thesis's procedure: per sensor ``n_trans`` straight runs of 1000 mm along
that sensor's *nominal* x axis (its y axis perpendicular to the motion), and ``n_rot``
rotations of ``turns`` x 360 deg CCW about the reference point.

Written to ``out_dir``: ``trans_s<i>_<k>.csv``, ``rotation_<k>.csv`` (reports CSV) with a
``.truth.tum`` beside each, ``params_nominal.toml`` (the starting guess),
``manifest.toml``, and ``truth_params.toml``: the HIDDEN TRUTH, for checking a
calibration only (the manifest does not name it).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
from trimouse.devices.reports_csv import write_reports_csv
from trimouse.devices.tum import write_tum
from trimouse.estimator.atomic import atomic_write
from trimouse.estimator.params import (
    RobotParams,
    ThesisSensor,
    ThesisView,
    from_thesis_view,
    nominal,
)
from trimouse.estimator.params_toml import save_params

if TYPE_CHECKING:
    from trimouse.devices.simulator import SimConfig

TRUTH_FILE = "truth_params.toml"
NOMINAL_FILE = "params_nominal.toml"
MANIFEST_FILE = "manifest.toml"
NOMINAL_RADIUS_MM = 60.0
NOMINAL_CPI = 400.0


@dataclass(frozen=True)
class CalibrationSet:
    out_dir: Path
    manifest: Path
    nominal: RobotParams
    truth: RobotParams


def draw_hidden_truth(
    nom: RobotParams,
    rng: np.random.Generator,
    *,
    radius_frac: float = 0.03,
    delta_deg: float = 1.5,
    axis_deg: float = 0.3,
    res_frac: float = 0.12,
) -> RobotParams:
    """True parameters off ``nom`` (thesis view) by uniform errors of the given half-widths."""
    from trimouse.estimator.params import to_thesis_view

    view = to_thesis_view(nom)
    sensors, remainders = [], []
    for ts, rem in zip(view.sensors, view.axis_remainder_rad, strict=True):
        u = rng.uniform(-1.0, 1.0, size=5)
        sensors.append(
            ThesisSensor(
                radius_mm=ts.radius_mm * (1.0 + radius_frac * u[0]),
                delta_rad=ts.delta_rad + math.radians(delta_deg) * u[1],
                res_x_mm=ts.res_x_mm * (1.0 + res_frac * u[2]),
                res_y_mm=ts.res_y_mm * (1.0 + res_frac * u[3]),
            )
        )
        remainders.append(rem + math.radians(axis_deg) * u[4])
    truth = from_thesis_view(
        ThesisView(tuple(sensors), tuple(remainders)),  # type: ignore[arg-type]
        estimator=nom.estimator,
        name="HIDDEN-TRUTH",
    )
    return replace(
        truth,
        sensors=tuple(
            replace(s, flip_y=n.flip_y) for s, n in zip(truth.sensors, nom.sensors, strict=True)
        ),  # type: ignore[arg-type]
    )


def write_calibration_set(
    out_dir: str | Path,
    seed: int = 0,
    surface: str = "flat",
    *,
    n_trans: int = 5,
    n_rot: int = 1,
    turns: int = 5,
    distance_mm: float = 1000.0,
    nominal_params: RobotParams | None = None,
) -> CalibrationSet:
    """Simulate the thesis's calibration runs from a hidden true robot; write the set."""
    from trimouse.devices import simulator as sim

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    nom = nominal_params or nominal(NOMINAL_RADIUS_MM, NOMINAL_CPI, name="nominal")
    rng = np.random.default_rng(np.random.SeedSequence([seed, 4]))
    truth = draw_hidden_truth(nom, rng)
    if surface not in sim.SURFACES:
        raise ValueError(f"unknown surface {surface!r}; known: {', '.join(sim.SURFACES)}")
    # The simulator draws its true robot off config.nominal; with no mounting errors and no
    # resolution spread its true robot is exactly our hidden truth. Floor-height modulation,
    # distance noise, polling and jitter of the surface stay on.
    config = sim.SimConfig(
        nominal=truth,
        surface=replace(sim.SURFACES[surface], res_std_frac=0.0),
        mount=sim.MountErrors(),
    )
    entries = _translation_runs(out, nom, config, 1000 * seed, n_trans, distance_mm)
    angle = turns * 2.0 * math.pi
    rot = sim.Scenario("calib-rotation", (sim.spin(angle),), description=f"{turns} x 360 deg CCW")
    run_seed = 1000 * seed + len(entries)
    for k in range(n_rot):
        run_seed += 1
        name = f"rotation_{k + 1}"
        _write_run(out, name, sim.simulate(rot, config, run_seed))
        entries.append(
            f'[[run]]\nfile = "{name}.csv"\nkind = "rotation"\n'
            f"angle_deg = {math.degrees(angle)!r}\n"
        )
    save_params(out / NOMINAL_FILE, nom, comment="nominal parameters: the calibration's start")
    save_params(
        out / TRUTH_FILE,
        truth,
        comment=(
            "HIDDEN TRUTH of the simulated robot, for checking a calibration only.\n"
            "Not named by the manifest; a calibration must not read it."
        ),
    )
    manifest = out / MANIFEST_FILE
    with atomic_write(manifest) as handle:
        handle.write(
            f"# simulated calibration set: seed {seed}, surface {surface}\n"
            f"# (trimouse simulate calibration); hidden truth in {TRUTH_FILE}\n"
            f'params = "{NOMINAL_FILE}"\n\n' + "\n".join(entries)
        )
    return CalibrationSet(out_dir=out, manifest=manifest, nominal=nom, truth=truth)


def _translation_runs(
    out: Path, nom: RobotParams, config: SimConfig, run_seed: int, n_trans: int,
    distance_mm: float,
) -> list[str]:
    """Per sensor ``n_trans`` straight runs along its nominal x axis, written into ``out``
    (seeds after ``run_seed``); their manifest entries."""
    from trimouse.devices import simulator as sim

    entries: list[str] = []
    for i in range(3):
        psi = nom.sensors[i].orientation_rad
        direction_deg = math.degrees(psi) % 360.0
        scenario = sim.Scenario(
            f"calib-trans-{i + 1}",
            (sim.translate(distance_mm, psi),),
            description=f"{distance_mm:g} mm along sensor {i + 1}'s nominal x axis",
        )
        for k in range(n_trans):
            run_seed += 1
            name = f"trans_s{i + 1}_{k + 1}"
            _write_run(out, name, sim.simulate(scenario, config, run_seed))
            entries.append(
                f'[[run]]\nfile = "{name}.csv"\nkind = "translation"\n'
                f"distance_mm = {distance_mm!r}\ndirection_deg = {direction_deg!r}\n"
            )
    return entries


def _write_run(out: Path, name: str, result: object) -> None:
    write_reports_csv(out / f"{name}.csv", result.reports, comment=result.scenario.description)  # type: ignore[attr-defined]
    write_tum(out / f"{name}.truth.tum", result.truth)  # type: ignore[attr-defined]


def with_wild_frames(data: list, seed: int, per_run: int = 2, std: float = 300.0) -> list:
    """Runs' frame data with random readings injected: in ``per_run`` frames of each run one
    sensor's two counts are off by N(0, std) counts (a burst within the frame; the count
    noise is about one count). For testing robust calibration."""
    rng = np.random.default_rng(seed)
    out = []
    for d in data:
        counts = d.counts.copy()
        for f in rng.choice(np.arange(1, len(counts) - 1), size=per_run, replace=False):
            s = int(rng.integers(3))
            if d.present[f, s]:
                counts[f, 2 * s : 2 * s + 2] += np.round(rng.normal(0.0, std, 2))
        out.append(replace(d, counts=counts))
    return out

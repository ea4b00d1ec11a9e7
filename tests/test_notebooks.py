"""The notebooks run, for real, in a Jupyter kernel: each on its own simulation with the
kernel's default backend, and each on a recording it is pointed at with
``MPLBACKEND=Agg`` in the environment; either way they draw their figures inline."""

from __future__ import annotations

import os
from pathlib import Path

import nbformat
import pytest
from nbclient import NotebookClient
from trimouse.calibration.simulated import TRUTH_FILE, write_calibration_set
from trimouse.devices.simulator import FaultConfig, SimConfig, simulate

from trimouse.cmd_simulate import write_result

NOTEBOOKS = sorted((Path(__file__).parent.parent / "notebooks").glob("*.ipynb"))
NAMES = [p.stem for p in NOTEBOOKS]


def write_run(out: Path, scenario: str, config: SimConfig, seed: int) -> Path:
    """A run folder as ``trimouse simulate SCENARIO --out DIR`` writes it."""
    write_result(out, simulate(scenario, config, seed))
    return out


@pytest.fixture(scope="module")
def recordings(tmp_path_factory) -> dict[str, dict[str, str]]:
    """Per notebook, the environment that points it at recorded input instead of its own
    simulation."""
    root = tmp_path_factory.mktemp("recordings")
    short_run = write_run(root / "arc", "arc", SimConfig.for_surface("flat"), 5)
    bursts = FaultConfig(burst_rate_hz=1.0, burst_mean_s=0.05)
    faulty_run = write_run(root / "faulty-arc", "arc",
                           SimConfig.for_surface("flat", faults=bursts), 6)
    squares = root / "umbmark" / "flat"
    config = SimConfig.for_surface("flat", fine_step_s=5e-4, robot_seed=3)
    for direction in ("cw", "ccw"):
        write_run(squares / f"{direction}1", f"umbmark-{direction}", config, 1)
    # a calibration session as a user would bring it: its manifest, no truth beside it
    session = write_calibration_set(root / "calibration", seed=3, surface="flat").out_dir
    (session / TRUTH_FILE).unlink()
    return {
        "analyse_run": {"TRIMOUSE_RUN": str(short_run)},
        "calibration": {"TRIMOUSE_CALIBRATION": str(session)},
        "autocorrection": {"TRIMOUSE_RUN": str(short_run)},
        "gate": {"TRIMOUSE_RUN": str(faulty_run)},
        "self_calibration": {"TRIMOUSE_RUN": str(short_run)},
        "umbmark": {"TRIMOUSE_UMBMARK": str(squares.parent)},
    }


def execute(path: Path, env: dict[str, str | None]) -> nbformat.NotebookNode:
    """Run the notebook top to bottom; ``env`` sets (or, with None, removes) variables of
    the kernel's environment."""
    notebook = nbformat.read(path, as_version=4)
    saved = dict(os.environ)
    for key, value in env.items():
        if value is None:
            os.environ.pop(key, None)
        else:
            os.environ[key] = value
    try:
        NotebookClient(notebook, timeout=600, kernel_name="python3").execute()
    finally:
        os.environ.clear()
        os.environ.update(saved)
    return notebook


def outputs(notebook: nbformat.NotebookNode, kind: str) -> list:
    return [
        o
        for c in notebook.cells
        if c.cell_type == "code"
        for o in c.outputs
        if o.output_type == kind
    ]


def text_of(notebook: nbformat.NotebookNode) -> str:
    return "".join(o.get("text", "") for o in outputs(notebook, "stream"))


def images(notebook: nbformat.NotebookNode) -> list:
    return [o for o in outputs(notebook, "display_data") if "image/png" in o.get("data", {})]


@pytest.fixture(scope="module")
def on_recordings(recordings) -> dict[str, nbformat.NotebookNode]:
    """Every notebook run once on its recording under MPLBACKEND=Agg (shared by the tests
    that read its output)."""
    return {
        path.stem: execute(path, {"MPLBACKEND": "Agg", **recordings.get(path.stem, {})})
        for path in NOTEBOOKS
    }


def test_every_notebook_can_be_pointed_at_a_recording(recordings):
    # a notebook without a recorded input to test would not be tested on one
    assert sorted(recordings) == NAMES


@pytest.mark.parametrize("name", NAMES)
def test_notebook_runs_on_its_own_simulation(name):
    unset = {key: None for key in ("MPLBACKEND", "TRIMOUSE_RUN", "TRIMOUSE_UMBMARK",
                                   "TRIMOUSE_CALIBRATION")}
    notebook = execute(NOTEBOOKS[NAMES.index(name)], unset)
    assert not outputs(notebook, "error")
    assert images(notebook), "the notebook drew no figure"
    if "assert " in "".join(c.source for c in notebook.cells if c.cell_type == "code"):
        assert "checks passed" in text_of(notebook)


@pytest.mark.parametrize("name", NAMES)
def test_notebook_runs_on_a_recording_under_agg(name, on_recordings, recordings):
    notebook = on_recordings[name]
    assert not outputs(notebook, "error")
    for path in recordings[name].values():
        assert path in text_of(notebook)  # it read the recording it was given, not a default
    assert images(notebook), "MPLBACKEND=Agg kept the notebook's figures from showing"


def test_analysis_notebook_reports_each_method_against_truth(on_recordings):
    texts = text_of(on_recordings["analyse_run"])
    table = [line for line in texts.splitlines() if line.startswith("thesis ")]
    assert table, texts
    ate = float(table[0].split()[1])
    assert 0.0 < ate < 200.0  # a short arc on a flat floor with the true parameters


def test_umbmark_notebook_scores_both_methods_on_the_recorded_floor(on_recordings):
    rows = [line.split() for line in text_of(on_recordings["umbmark"]).splitlines()
            if line.startswith("flat ")]
    assert [row[1] for row in rows] == ["thesis", "ekf"]
    for row in rows:
        squares, r_cw, r_ccw, e_max = int(row[2]), float(row[3]), float(row[4]), float(row[5])
        assert squares == 2
        assert e_max == max(r_cw, r_ccw) and 0.0 < e_max < 1000.0


def test_gate_notebook_scores_the_labelled_recording(on_recordings):
    texts = text_of(on_recordings["gate"])
    parity = [line for line in texts.splitlines() if line.startswith("parity gate (EKF):")]
    assert parity, texts
    detection = float(parity[0].split("detection ")[1].split(",")[0])
    assert detection > 0.5  # the recording's bursts, from its simulation.json, are found


def test_calibration_notebook_tabulates_both_calibrators_without_truth(on_recordings):
    rows = [line.split() for line in text_of(on_recordings["calibration"]).splitlines()
            if line.startswith(("Ra", "delta", "rx", "ry"))]
    assert len(rows) == 12  # Table II: four parameters of three sensors
    for row in rows:
        assert row[2] == "-"  # no truth beside the session: none shown
        closed_form, least_squares = float(row[3]), float(row[7])
        assert closed_form == pytest.approx(least_squares, rel=0.5, abs=0.01)

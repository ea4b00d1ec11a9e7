"""The notebooks run, for real, in a Jupyter kernel on a simulated run."""

from __future__ import annotations

import os
from pathlib import Path

import nbformat
import pytest
from nbclient import NotebookClient
from trimouse.devices.reports_csv import write_reports_csv
from trimouse.devices.simulator import SimConfig, simulate
from trimouse.devices.tum import write_tum
from trimouse.estimator.params_toml import save_params

NOTEBOOKS = sorted((Path(__file__).parent.parent / "notebooks").glob("*.ipynb"))


@pytest.fixture(scope="module")
def short_run(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("run")
    sim = simulate("arc", SimConfig.for_surface("flat"), seed=5)
    write_reports_csv(out / "reports.csv", sim.reports)
    write_tum(out / "truth.tum", sim.truth)
    save_params(out / "params.toml", sim.true_params)
    return out


def execute(path: Path, env: dict[str, str]) -> nbformat.NotebookNode:
    notebook = nbformat.read(path, as_version=4)
    saved = dict(os.environ)
    os.environ.update(env)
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


@pytest.mark.parametrize("path", NOTEBOOKS, ids=[p.stem for p in NOTEBOOKS])
def test_notebook_executes_without_errors(path, short_run):
    notebook = execute(path, {"TRIMOUSE_RUN": str(short_run)})
    assert not outputs(notebook, "error")
    texts = "".join(o.get("text", "") for o in outputs(notebook, "stream"))
    assert str(short_run) in texts  # it read the run it was given, not a default
    images = [o for o in outputs(notebook, "display_data") if "image/png" in o.get("data", {})]
    assert images, "the notebook drew no figure"


def test_analysis_notebook_reports_each_method_against_truth(short_run):
    notebook = execute(
        NOTEBOOKS[[p.stem for p in NOTEBOOKS].index("analyse_run")],
        {"TRIMOUSE_RUN": str(short_run)},
    )
    texts = "".join(o.get("text", "") for o in outputs(notebook, "stream"))
    table = [line for line in texts.splitlines() if line.startswith("thesis ")]
    assert table, texts
    ate = float(table[0].split()[1])
    assert 0.0 < ate < 200.0  # a short arc on a flat floor with the true parameters

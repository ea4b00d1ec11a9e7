"""One plot style: every figure the command draws goes through ``trimouse.plot_style``,
is written as PNG and SVG, and has every axis labelled with its unit."""

from __future__ import annotations

import re
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
from figures import assert_figure

from trimouse.plot_style import pyplot, save_figure

ROOT = Path(__file__).resolve().parents[2]


def test_only_the_style_module_writes_figures_or_chooses_a_backend() -> None:
    drawing = re.compile(r"\.savefig\(|matplotlib\.use\(|import matplotlib\.pyplot")
    sources = [p for folder in ("trimouse", "estimator", "devices", "calibration", "benchmarks")
               for p in (ROOT / folder).rglob("*.py")]  # fmt: skip
    assert len(sources) > 50
    offenders = [str(p.relative_to(ROOT)) for p in sources
                 if drawing.search(p.read_text()) and p.name != "plot_style.py"]  # fmt: skip
    assert offenders == []


def test_a_figure_with_an_axis_without_a_unit_is_refused_and_nothing_written(
    tmp_path: Path,
) -> None:
    plt = pyplot()
    fig, ax = plt.subplots()
    try:
        ax.plot([0, 1], [0, 1])
        ax.set_xlabel("t (s)")
        ax.set_ylabel("distance")
        with pytest.raises(ValueError, match="axes 0: y"):
            save_figure(fig, tmp_path / "f.png")
        assert list(tmp_path.iterdir()) == []
        ax.set_ylabel("distance (mm)")
        assert save_figure(fig, tmp_path / "f.svg") == [tmp_path / "f.png", tmp_path / "f.svg"]
    finally:
        plt.close(fig)
    assert_figure(tmp_path / "f.png", ["t (s)", "distance (mm)"])


def test_the_other_figures_are_written_as_png_and_svg_with_units(tmp_path: Path) -> None:
    from trimouse.calibration.umbmark import umbmark_from_errors

    from trimouse.cmd_calibrate import _plot_residuals
    from trimouse.cmd_demo import plot_paths
    from trimouse.cmd_live import _Plotter
    from trimouse.gate_scores import Score
    from trimouse.gate_sweep_plot import plot_sweep
    from trimouse.umbmark_plot import plot_umbmark

    umb = umbmark_from_errors([(1.0, 2.0), (2.0, 1.0)], [(-1.0, 0.5), (-2.0, 0.0)])
    plot_umbmark(umb, tmp_path / "umb.png")
    assert_figure(tmp_path / "umb.png", ["return error x (mm)", "return error y (mm)"])

    runs = [SimpleNamespace(name=f"run{i}", count_rms=0.5 + i, end_error=(1.0, -1.0, 0.1))
            for i in range(3)]  # fmt: skip
    _plot_residuals(SimpleNamespace(runs=runs), tmp_path / "residuals.png")
    assert_figure(tmp_path / "residuals.png", ["count residual rms (counts)",
                                               "truth - integrated (mm)"])  # fmt: skip

    path = np.array([[0.0, 0.0, 0.0, 0.0], [1.0, 500.0, 10.0, 0.0]])
    plot_paths(tmp_path / "paths.png", path, {"ekf": path}, title="square")
    assert_figure(tmp_path / "paths.png", ["x (m)", "y (m)"])

    live = _Plotter(str(tmp_path / "live.png"))
    live.xy += [(0.0, 0.0), (0.1, 0.05)]
    live.draw()
    assert_figure(tmp_path / "live.png", ["x (m)", "y (m)"])

    rows = []
    for pfa, detected in ((1e-4, 90), (1e-2, 99)):
        row = Score(pfa, squared_error_mm2=4.0, poses=1, end_errors_mm=[1.0])
        row.counts.update(fault_frames=100, detected=detected, clean_frames=1000,
                          false_alarms=int(pfa * 1000))  # fmt: skip
        rows.append(row)
    plot_sweep(tmp_path / "gate", rows, [], rows[0])
    assert_figure(tmp_path / "gate_roc.png", ["detection rate (% of faulty frames)"])
    assert_figure(tmp_path / "gate_error.png", ["position error (mm)"])

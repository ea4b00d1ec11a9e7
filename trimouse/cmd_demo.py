"""``trimouse demo``: the main job on the built-in simulated robot.

Simulates the UMBmark 4 m square on the chosen floor, replays it through the thesis's
algorithm and the EKF (with the robot's calibrated, i.e. true, parameters, as the thesis
did after calibrating), prints each method's return-position error and draws the true
and estimated paths (``paths.png`` and ``paths.svg``). The simulated run is kept in --out
for ``trimouse replay``.
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path

import numpy as np

from trimouse import options
from trimouse.devices.reports_csv import write_reports_csv
from trimouse.devices.simulator import SimConfig, simulate
from trimouse.devices.tum import read_tum, write_tum
from trimouse.estimator.factory import default_gate
from trimouse.estimator.method_types import Method
from trimouse.estimator.params_toml import save_params
from trimouse.output import check_output_directory, check_outputs
from trimouse.pipeline import replay_to_files
from trimouse.plot_style import figure_paths, label_axes, pyplot, save_figure

NAME = "demo"
HELP = "simulate a UMBmark square, replay it with the thesis's method and the EKF, plot"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--out", default="demo", metavar="DIR", help="output folder (default demo)")
    parser.add_argument("--surface", choices=["flat", "carpet"], default="flat")
    parser.add_argument("--direction", choices=["cw", "ccw"], default="ccw")
    parser.add_argument("--seed", type=options.integer(*options.SEED), default=1)


def run(args: argparse.Namespace) -> int:
    out = Path(args.out)
    scenario = f"umbmark-{args.direction}"
    check_output_directory("--out", out)
    written = ("reports.csv", "truth.tum", "params.toml", "params_nominal.toml",
               *(f"{m.value}.tum" for m in (Method.THESIS, Method.EKF)),
               *(p.name for p in figure_paths("paths.png")))
    check_outputs([("--out", out / name) for name in written])
    out.mkdir(parents=True, exist_ok=True)
    result = simulate(scenario, SimConfig.for_surface(args.surface), seed=args.seed)
    write_reports_csv(out / "reports.csv", result.reports, comment=f"trimouse demo: {scenario}")
    write_tum(out / "truth.tum", result.truth)
    save_params(out / "params.toml", result.true_params, comment="true parameters (simulated)")
    save_params(out / "params_nominal.toml", result.nominal_params)
    true_end = result.final_pose
    print(
        f"simulated {scenario} on a {args.surface} floor: {result.duration_s:.1f} s, "
        f"{sum(1 for _ in result.reports)} reports -> {out}/reports.csv"
    )
    print(f"{'method':<8} {'return error x':>15} {'y':>9} {'|e|':>9} {'heading':>10}")
    paths = {}
    for method in (Method.THESIS, Method.EKF):
        tum = out / f"{method.value}.tum"
        replay_to_files(
            out / "reports.csv", result.true_params, tum, method=method, gate=default_gate(method)
        )
        est = read_tum(tum)
        paths[method.value] = est
        ex, ey = est[-1, 1] - true_end[0], est[-1, 2] - true_end[1]
        dphi = math.degrees(est[-1, 3] - true_end[2])
        print(
            f"{method.value:<8} {ex:12.1f} mm {ey:6.1f} mm {math.hypot(ex, ey):6.1f} mm "
            f"{dphi:7.2f} deg"
        )
    plot_paths(out / "paths.png", result.truth_array(), paths, title=f"{scenario}, {args.surface}")
    print(f"plot: {out}/paths.png, {out}/paths.svg")
    return 0


def plot_paths(path: Path, truth: np.ndarray, estimates: dict[str, np.ndarray], title: str) -> None:
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(6, 6))
    try:
        ax.plot(truth[:, 1] / 1000, truth[:, 2] / 1000, "k-", lw=2.5, alpha=0.4, label="true")
        for name, est in estimates.items():
            ax.plot(est[:, 1] / 1000, est[:, 2] / 1000, label=name)
        ax.set_aspect("equal")
        label_axes(ax, "x (m)", "y (m)", title)
        ax.legend()
        save_figure(fig, path)
    finally:
        plt.close(fig)

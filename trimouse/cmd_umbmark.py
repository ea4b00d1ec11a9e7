"""``trimouse umbmark RUNS... --params P``: Borenstein's UMBmark from cw and ccw squares.

Each RUN is a directory written by ``trimouse simulate umbmark-cw|umbmark-ccw`` (its
``reports.csv`` and ``truth.tum``) or a reports file (CSV or native recording) with its
truth beside it (``<stem>.truth.tum`` or ``truth.tum`` in the same directory); without a
truth the square is taken as closed (true end = start) and the direction from the
estimated turn. Prints the return errors, the centres of gravity and E_max;
``--plot FILE`` writes the thesis's Figs. 14/15 (return points, centres of gravity), as
FILE and in the other format beside it (PNG and SVG).
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

import numpy as np

from trimouse.calibration.umbmark import UmbRun, format_umbmark, return_error, umbmark
from trimouse.devices.tum import read_tum
from trimouse.estimator.errors import InputError
from trimouse.estimator.method_types import Gate, Method
from trimouse.estimator.params_toml import load_params
from trimouse.estimator.se2 import between
from trimouse.output import check_outputs
from trimouse.plot_style import figure_paths
from trimouse.progress import bar
from trimouse.umbmark_plot import plot_umbmark

NAME = "umbmark"
HELP = "UMBmark: return errors, centres of gravity and E_max from cw/ccw square runs"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("runs", nargs="+", metavar="RUN", help="run directory or reports file")
    parser.add_argument("--params", required=True, metavar="P.toml")
    parser.add_argument("--method", choices=("ekf", "thesis", "lsq"), default="ekf")
    parser.add_argument("--gate", choices=("auto", "parity", "distance", "none"), default="auto",
                        help="fault gate (auto: distance for thesis, parity otherwise)")
    parser.add_argument("--plot", metavar="FILE.png",
                        help="plot of the return points (and FILE.svg beside it)")


def _locate(run: str) -> tuple[Path, Path | None]:
    path = Path(run)
    if path.is_dir():
        reports = path / "reports.csv"
        if not reports.exists():
            raise InputError(path, "run directory has no reports.csv")
        truth = path / "truth.tum"
        return reports, truth if truth.exists() else None
    if not path.exists():
        raise InputError(path, "no such file")
    for candidate in (path.with_suffix(".truth.tum"), path.parent / "truth.tum"):
        if candidate.exists():
            return path, candidate
    return path, None


def _end_pose(reports: Path, params: object, method: Method, gate: Gate) -> np.ndarray:
    from trimouse.devices.report_files import open_reports
    from trimouse.pipeline import replay_steps

    last = None
    for step in replay_steps(open_reports(reports), params, method, gate):  # type: ignore[arg-type]
        last = step.pose
    if last is None:
        raise InputError(reports, "no reports")
    return np.array([last.x_mm, last.y_mm, last.phi_rad])


def run(args: argparse.Namespace) -> int:
    params = load_params(args.params)
    method = Method(args.method)
    if args.gate == "auto":
        gate = Gate.DISTANCE if method is Method.THESIS else Gate.PARITY
    else:
        gate = Gate(args.gate)
    located = [_locate(run_arg) for run_arg in args.runs]
    inputs = [("--params", args.params)]
    for run_arg, (reports, truth_path) in zip(args.runs, located, strict=True):
        inputs += [(f"RUN {run_arg}", reports), (f"RUN {run_arg}'s truth", truth_path)]
    plots = figure_paths(args.plot) if args.plot else []
    check_outputs([("--plot", str(path)) for path in plots], inputs)
    runs = []
    progress = bar("umbmark", total=len(args.runs), unit="run")
    for k, run_arg in enumerate(args.runs, 1):
        reports, truth_path = located[k - 1]
        progress.write(f"trimouse umbmark: run {k}/{len(args.runs)}: {reports}", file=sys.stderr)
        try:
            est = _end_pose(reports, params, method, gate)
        except ModuleNotFoundError as err:
            print(f"trimouse umbmark: method {args.method} not available ({err})", file=sys.stderr)
            return 1
        if truth_path is not None:
            truth = read_tum(truth_path)
            end_true = between(truth[0, 1:], truth[-1, 1:])
            turn = end_true[2]
        else:
            end_true = np.zeros(3)
            turn = est[2]
        progress.update()
        direction = "cw" if turn < 0 else "ccw"
        name = Path(run_arg).name or str(run_arg)
        runs.append(
            UmbRun(
                name=name,
                direction=direction,
                error_mm=return_error(est, end_true),
                end_estimate=tuple(float(v) for v in est),  # type: ignore[arg-type]
                end_truth=tuple(float(v) for v in end_true),  # type: ignore[arg-type]
            )
        )
    progress.close()
    try:
        result = umbmark(runs)
    except ValueError as err:
        raise InputError(None, str(err), field="RUNS") from None
    print(format_umbmark(result))
    print(f"method {args.method}, params {args.params}; end headings (deg): "
          + ", ".join(f"{math.degrees(r.end_estimate[2]):.1f}" for r in result.runs))
    if args.plot:
        written = plot_umbmark(result, args.plot, title=f"UMBmark ({args.method})")
        print(f"trimouse umbmark: plot in {' and '.join(map(str, written))}", file=sys.stderr)
    return 0

"""``trimouse replay LOG... --params P --out TRAJ.tum``: recorded or simulated runs, estimated.

One log: ``--out`` (and ``--gate-log``, ``--covariance``) name its files. Several logs:
they name directories (made if missing), each log's files named after it
(``NAME.tum``, ``NAME.gates.jsonl``, ``NAME.cov.csv``), and the logs are replayed in
``--jobs`` processes (default: the available cores), or on a Dask cluster
(``--scheduler``, through the same pool: trimouse.work_pool.open_pool), with a progress bar.
"""

from __future__ import annotations

import argparse
import math
import sys
from collections.abc import Callable
from pathlib import Path

from trimouse import options
from trimouse.estimator.config import format_range
from trimouse.estimator.errors import InputError
from trimouse.estimator.factory import default_gate
from trimouse.estimator.method_types import Gate, Method
from trimouse.estimator.params import RobotParams
from trimouse.estimator.params_toml import load_params
from trimouse.output import check_output_directory, check_outputs
from trimouse.pipeline import ReplaySummary, replay_to_files
from trimouse.plot_style import figure_paths
from trimouse.progress import LogTimeBar
from trimouse.trajectory_plot import plot_format, plot_paths
from trimouse.work_pool import SchedulerError, open_pool

NAME = "replay"
HELP = "estimate the path of a reports CSV or a recording, write a TUM trajectory"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "log", metavar="LOG", nargs="+", help="reports CSV or native recording (by content)"
    )
    parser.add_argument("--params", required=True, metavar="P.toml")
    parser.add_argument(
        "--out",
        required=True,
        metavar="TRAJ.tum",
        help="TUM trajectory (m); a directory for several logs",
    )
    parser.add_argument(
        "--jobs",
        type=options.integer(1, 1024),
        metavar="N",
        help="processes for several logs (default: the cores)",
    )
    parser.add_argument(
        "--scheduler",
        type=options.one_line_text(),
        metavar="ADDRESS",
        help="a Dask scheduler (tcp://host:8786) to replay the logs on, instead of local "
        "processes; the logs and outputs must be on a filesystem its workers share",
    )
    group = parser.add_argument_group("estimation")
    group.add_argument(
        "--method",
        choices=[m.value for m in Method],
        default=Method.EKF.value,
        help="ekf (default), lsq (per-frame least squares), thesis (the thesis's algorithm)",
    )
    group.add_argument(
        "--gate",
        choices=[g.value for g in Gate],
        default=None,
        help="fault gate (default: parity; distance for --method thesis)",
    )
    group.add_argument(
        "--no-self-calibration", action="store_true", help="hold the calibration states fixed"
    )
    group.add_argument(
        "--frame-period-s",
        type=options.setting("frame_period_s"),
        metavar="S",
        help=f"overrides the params file ({format_range('frame_period_s')})",
    )
    out = parser.add_argument_group("sidecars")
    out.add_argument("--gate-log", metavar="FILE", help="JSON Lines: one gate decision per frame")
    out.add_argument(
        "--covariance",
        metavar="FILE",
        help="CSV per pose: t and the upper triangle of cov(x_mm, y_mm, phi_rad)",
    )
    out.add_argument(
        "--plot",
        metavar="FILE",
        help="the path (m) and the heading (deg) over time: FILE (.png or .svg) and the "
        "same figure in the other format beside it",
    )


def run(args: argparse.Namespace) -> int:
    params = load_params(args.params)
    if args.frame_period_s is not None:
        from dataclasses import replace

        try:
            estimator = replace(params.estimator, frame_period_s=args.frame_period_s)
        except ValueError as err:  # with the file's other settings
            print(f"trimouse replay: --frame-period-s: {err}", file=sys.stderr)
            return 2
        params = replace(params, estimator=estimator)
    method = Method(args.method)
    gate = Gate(args.gate) if args.gate else default_gate(method)
    if method is Method.THESIS and gate is Gate.PARITY:
        print("trimouse replay: --method thesis takes --gate distance or none", file=sys.stderr)
        return 2
    if method is Method.THESIS and args.covariance:
        print("trimouse replay: --covariance: the thesis method has no covariance",
              file=sys.stderr)  # fmt: skip
        return 2
    if args.plot is not None and plot_format(args.plot) is None:
        print(f"trimouse replay: --plot: {args.plot}: not .png or .svg", file=sys.stderr)
        return 2
    plan = _plan(args)
    if isinstance(plan, str):
        print(f"trimouse replay: {plan}", file=sys.stderr)
        return 2
    _check_files(args, plan)
    for d in (args.out, args.gate_log, args.covariance) if len(plan) > 1 else ():
        if d is not None:
            Path(d).mkdir(parents=True, exist_ok=True)
    job = _Job(params, method, gate, not args.no_self_calibration)
    if len(plan) == 1 and args.scheduler is None:  # one log: a bar over its seconds
        with LogTimeBar("replay", plan[0][0]) as bar:
            summaries = [job(plan[0], on_chunk=bar.advance)]
    else:
        try:
            with open_pool(args.jobs, args.scheduler) as pool:
                summaries = pool.map(job, plan, desc="replay", unit="log")
        except SchedulerError as err:
            raise InputError(None, str(err), field="--scheduler") from None
    if args.plot is not None:
        plot_paths(args.plot, [(Path(log).stem, out) for log, out, *_ in plan])
    limit = params.estimator.max_sensor_speed_mm_s
    for (log, *_), summary in zip(plan, summaries, strict=True):
        prefix = f"{log}: " if len(plan) > 1 else ""
        if summary.truncated:
            print(f"trimouse replay: warning: {log}: recording cut short (no footer); "
                  "replayed up to its last complete record", file=sys.stderr)
        print(prefix + _describe(summary), file=sys.stderr)
        for line in implausible_lines(summary, limit):
            print(f"trimouse replay: {prefix}{line}", file=sys.stderr)
        if 0 < summary.frames <= FEW_FRAMES and summary.moving_frames:
            print(
                f"trimouse replay: warning: {log}: its motion falls in {summary.frames} "
                f"frame(s) of {params.estimator.frame_period_s:g} s: the path is not "
                "resolved (a frame period shorter than the log gives one)",
                file=sys.stderr,
            )
    return 0


# A log whose motion falls in this many frames or fewer (a frame period as long as the
# log) gives a path of one or two poses: said on stderr, not refused (a short log is valid)
FEW_FRAMES = 2
def _check_files(args: argparse.Namespace, plan: list[Files]) -> None:
    """No output may name an input or another output (see trimouse.output)."""
    inputs = [("LOG", log) for log in args.log] + [("--params", args.params)]
    if len(plan) > 1:
        for flag in ("--out", "--gate-log", "--covariance"):
            d = getattr(args, flag[2:].replace("-", "_"))
            if d is not None:
                check_output_directory(flag, d)
    outputs = [
        (flag, path)
        for _, *files in plan
        for flag, path in zip(("--out", "--gate-log", "--covariance"), files, strict=True)
    ]
    if args.plot is not None:
        outputs += [("--plot", str(path)) for path in figure_paths(args.plot)]
    check_outputs(outputs, inputs)


Files = tuple[str, str, str | None, str | None]  # log, TUM, gate log, covariance


def _plan(args: argparse.Namespace) -> list[Files] | str:
    """Each log's output files, or why not (one line)."""
    if len(args.log) == 1:
        return [(args.log[0], args.out, args.gate_log, args.covariance)]
    names = [Path(log).stem for log in args.log]
    twice = sorted({n for n in names if names.count(n) > 1})
    if twice:
        return f"several logs named {', '.join(twice)}: their outputs would collide"
    for d in (args.out, args.gate_log, args.covariance):
        if d is not None and Path(d).exists() and not Path(d).is_dir():
            return f"{d}: not a directory (several logs write one file each into it)"
    return [
        (
            log,
            str(Path(args.out) / f"{name}.tum"),
            str(Path(args.gate_log) / f"{name}.gates.jsonl") if args.gate_log else None,
            str(Path(args.covariance) / f"{name}.cov.csv") if args.covariance else None,
        )
        for log, name in zip(args.log, names, strict=True)
    ]


class _Job:
    """One log's replay (a picklable callable, for the process pool)."""

    def __init__(self, params: RobotParams, method: Method, gate: Gate, calibrate: bool) -> None:
        self.params, self.method, self.gate, self.calibrate = params, method, gate, calibrate

    def __call__(
        self, files: Files, on_chunk: Callable[[float], None] | None = None
    ) -> ReplaySummary:
        log, out, gate_log, covariance = files
        return replay_to_files(
            log,
            self.params,
            out,
            method=self.method,
            gate=self.gate,
            self_calibration=self.calibrate,
            gate_log=gate_log,
            covariance_out=covariance,
            on_chunk=on_chunk,
        )


def _describe(summary: ReplaySummary) -> str:
    pose = summary.final_pose
    end = (
        f"end x={pose.x_mm:.1f} mm y={pose.y_mm:.1f} mm phi={math.degrees(pose.phi_rad):.2f} deg"
        if pose
        else "no frames"
    )
    decisions = ", ".join(f"{k} {v}" for k, v in sorted(summary.decisions.items()))
    return (
        f"{summary.frames} frames ({summary.moving_frames} moving), {end}; gate: {decisions or '-'}"
    )


def implausible_lines(summary: ReplaySummary, limit_mm_s: float) -> list[str]:
    """What the plausibility screen left out, when it did (none: no line); and when it
    left out most of the moving frames, that the log as a whole is not plausible."""
    if not summary.implausible_frames:
        return []
    per_sensor = ", ".join(
        f"sensor {i + 1}: {n}" for i, n in enumerate(summary.implausible_by_sensor) if n
    )
    lines = [
        f"{summary.implausible_frames} frames had implausible counts ({per_sensor}; a sensor "
        f"faster than max_sensor_speed_mm_s = {limit_mm_s:g} mm/s is left out of its frame), "
        f"{summary.implausible_coasted} coasted (fewer than two plausible sensors left)"
    ]
    if 2 * summary.implausible_frames > summary.moving_frames:
        lines.append(
            f"the log is implausible as a whole: {summary.implausible_frames} of its "
            f"{summary.moving_frames} moving frames are beyond the robot's limits (are the "
            "parameters' resolutions and the log's time base this robot's?)"
        )
    return lines

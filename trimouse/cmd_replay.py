"""``trimouse replay LOG... --params P --out TRAJ.tum``: recorded or simulated runs, estimated.

One log: ``--out`` (and ``--gate-log``, ``--covariance``) name its files. Several logs:
they name directories (made if missing), each log's files named after it
(``NAME.tum``, ``NAME.gates.jsonl``, ``NAME.cov.csv``), and the logs are replayed in
``--jobs`` processes (default: the available cores) with a progress bar.
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

from trimouse.estimator.methods import Gate, Method, default_gate
from trimouse.estimator.params import RobotParams
from trimouse.estimator.params_toml import load_params
from trimouse.output import check_output_directory, check_outputs
from trimouse.pipeline import ReplaySummary, replay_to_files
from trimouse.work_pool import map_in_processes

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
        "--jobs", type=int, metavar="N", help="processes for several logs (default: the cores)"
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
        "--frame-period-s", type=float, metavar="S", help="overrides the params file"
    )
    out = parser.add_argument_group("sidecars")
    out.add_argument("--gate-log", metavar="FILE", help="JSON Lines: one gate decision per frame")
    out.add_argument(
        "--covariance",
        metavar="FILE",
        help="CSV per pose: t and the upper triangle of cov(x_mm, y_mm, phi_rad)",
    )


def run(args: argparse.Namespace) -> int:
    params = load_params(args.params)
    if args.frame_period_s is not None:
        if not (args.frame_period_s > 0 and math.isfinite(args.frame_period_s)):
            print("trimouse replay: --frame-period-s must be positive", file=sys.stderr)
            return 2
        from dataclasses import replace

        params = replace(
            params, estimator=replace(params.estimator, frame_period_s=args.frame_period_s)
        )
    method = Method(args.method)
    gate = Gate(args.gate) if args.gate else default_gate(method)
    if method is Method.THESIS and gate is Gate.PARITY:
        print("trimouse replay: --method thesis takes --gate distance or none", file=sys.stderr)
        return 2
    if args.jobs is not None and args.jobs < 1:
        print("trimouse replay: --jobs must be at least 1", file=sys.stderr)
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
    summaries = map_in_processes(job, plan, workers=args.jobs, desc="replay", unit="log")
    for (log, *_), summary in zip(plan, summaries, strict=True):
        prefix = f"{log}: " if len(plan) > 1 else ""
        if summary.truncated:
            print(f"trimouse replay: warning: {log}: recording cut short (no footer); "
                  "replayed up to its last complete record", file=sys.stderr)
        print(prefix + _describe(summary), file=sys.stderr)
    return 0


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

    def __call__(self, files: Files) -> ReplaySummary:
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

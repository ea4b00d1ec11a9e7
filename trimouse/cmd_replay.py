"""``trimouse replay LOG --params P --out TRAJ.tum``: a recorded or simulated run, estimated."""

from __future__ import annotations

import argparse
import math
import sys

from estimator.methods import Gate, Method, default_gate
from estimator.params_toml import load_params
from trimouse.pipeline import replay_to_files

NAME = "replay"
HELP = "estimate the path of a reports CSV or a recording, write a TUM trajectory"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("log", metavar="LOG", help="reports CSV or native recording (by content)")
    parser.add_argument("--params", required=True, metavar="P.toml")
    parser.add_argument("--out", required=True, metavar="TRAJ.tum", help="TUM trajectory (m)")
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
    summary = replay_to_files(
        args.log,
        params,
        args.out,
        method=method,
        gate=gate,
        self_calibration=not args.no_self_calibration,
        gate_log=args.gate_log,
        covariance_out=args.covariance,
    )
    pose = summary.final_pose
    end = (
        f"end x={pose.x_mm:.1f} mm y={pose.y_mm:.1f} mm phi={math.degrees(pose.phi_rad):.2f} deg"
        if pose
        else "no frames"
    )
    decisions = ", ".join(f"{k} {v}" for k, v in sorted(summary.decisions.items()))
    print(
        f"{summary.frames} frames ({summary.moving_frames} moving), {end}; "
        f"gate: {decisions or '-'}",
        file=sys.stderr,
    )
    return 0

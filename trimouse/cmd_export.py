"""``trimouse export BAG --from LOG --params P``: a log's estimate as a ROS 2 bag.

The log is replayed as ``trimouse replay`` does (the same estimator, gate and settings,
the same poses and covariances) and each frame written to BAG (rosbag2, MCAP storage):
odometry with pose and twist covariance, tf, the mice's raw counts and the gate's
decisions (trimouse/ros_bag.py lists the topics).
"""

from __future__ import annotations

import argparse
import sys

from trimouse.devices.report_files import open_reports
from trimouse.estimator.errors import InputError
from trimouse.estimator.factory import default_gate
from trimouse.estimator.method_types import Gate, Method
from trimouse.estimator.params_toml import load_params
from trimouse.pipeline import ReplaySummary, replay_batches
from trimouse.progress import LogTimeBar

NAME = "export"
HELP = "replay a reports CSV or a recording into a ROS 2 bag (rosbag2, MCAP storage)"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("bag", metavar="BAG", help="bag directory to create (must not exist)")
    parser.add_argument("--from", dest="log", required=True, metavar="LOG",
                        help="reports CSV or native recording (by content)")  # fmt: skip
    parser.add_argument("--params", required=True, metavar="P.toml")
    group = parser.add_argument_group("estimation (as trimouse replay)")
    group.add_argument("--method", choices=[m.value for m in Method], default=Method.EKF.value,
                       help="ekf (default), lsq, thesis")  # fmt: skip
    group.add_argument("--gate", choices=[g.value for g in Gate], default=None,
                       help="fault gate (default: parity; distance for --method thesis)")
    group.add_argument("--no-self-calibration", action="store_true",
                       help="hold the calibration states fixed")  # fmt: skip
    frames = parser.add_argument_group("frames (REP 105)")
    frames.add_argument("--odom-frame", default="odom", metavar="NAME",
                        help="the odometry frame, parent of the pose (default odom)")
    frames.add_argument("--base-frame", default="base_link", metavar="NAME",
                        help="the robot's frame, child of the pose (default base_link)")


def run(args: argparse.Namespace) -> int:
    from trimouse.ros_bag import BagWriter  # rosbags loads only for this command

    for option, name in (("--odom-frame", args.odom_frame), ("--base-frame", args.base_frame)):
        if not name or name.startswith("/") or any(c.isspace() for c in name):
            raise InputError(None, f"{name!r} is not a frame name", field=option)
    if args.odom_frame == args.base_frame:
        raise InputError(None, "the odometry and base frames must differ", field="--base-frame")
    method = Method(args.method)
    gate = Gate(args.gate) if args.gate else default_gate(method)
    if method is Method.THESIS and gate is Gate.PARITY:
        raise InputError(None, "--method thesis takes --gate distance or none", field="--gate")
    params = load_params(args.params)
    source = open_reports(args.log)
    summary = ReplaySummary()
    with (
        BagWriter(args.bag, odom_frame=args.odom_frame, base_frame=args.base_frame) as bag,
        LogTimeBar("export", args.log) as progress,
    ):
        batches = replay_batches(source, params, method, gate,
                                 self_calibration=not args.no_self_calibration, summary=summary)
        for frames, steps in batches:
            try:
                bag.write(frames, steps)
            except ValueError as err:  # a time that cannot be a ROS stamp
                raise InputError(args.log, str(err), field="t") from None
            if len(steps):
                progress.advance(float(steps.t_s[-1]))
    print(f"{args.bag}: {summary.frames} frames, {bag.messages} messages", file=sys.stderr)
    return 0

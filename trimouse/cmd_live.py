"""``trimouse live``: pose from three USB mice, live; a simulated robot when none is present.

Pipeline: evdev reader -> framer -> estimator -> outputs (trimouse/live.py), with the
recording written from the reader's raw reads in parallel (nothing is lost if the
estimator falls behind). Poses go to stdout as JSON Lines at ``--pose-rate``; a status
line (reports/s per mouse, drops, isolations, CPU) goes to stderr.

Which mice: ``--mapping FILE`` (from ``trimouse identify``), else the ``device`` keys of the
parameters' sensors, else ``--device NAME`` per sensor in order, else the first three mice
by stable name. With no mouse at all (and no ``--device``/``--mapping`` asked for), it runs
the built-in simulated robot in real time instead, and says so; its mice are recorded
through the same recorder, as raw evdev events.

A recording (``--record``) also carries each frame's estimate: the pose as Foxglove's
``foxglove.PoseInFrame`` and ``foxglove.FrameTransform``, the counts and the gate, JSON
with schemas (devices/recording/estimate.py).
"""

from __future__ import annotations

import argparse
import contextlib
import signal
import sys
import time
from pathlib import Path

from trimouse import options
from trimouse.devices.evdev_discovery import list_mice
from trimouse.devices.evdev_mapping import load_mapping
from trimouse.devices.evdev_reader import EvdevReader
from trimouse.estimator.errors import InputError
from trimouse.estimator.factory import default_gate
from trimouse.estimator.method_types import Gate, Method, StepResult
from trimouse.estimator.params import RobotParams, nominal
from trimouse.estimator.params_toml import load_params
from trimouse.heap_freeze import freeze_startup_heap
from trimouse.live import LivePipeline
from trimouse.live_simulated import PacedSource, SimulatedMice
from trimouse.output import check_outputs
from trimouse.plot_style import STYLE, figure_paths, label_axes, pyplot, save_figure

NAME = "live"
HELP = "estimate the pose live from three USB mice (a simulated robot when none is present)"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--params", metavar="P.toml", help="robot parameters (default: nominal 60 mm, 400 CPI)"
    )
    parser.add_argument(
        "--record",
        metavar="FILE",
        help="native recording (MCAP) of every raw event, and the estimate for Foxglove",
    )
    parser.add_argument(
        "--out", metavar="TRAJ.tum", help="TUM trajectory, written when the run ends"
    )
    parser.add_argument(
        "--bag",
        metavar="BAG",
        help="ROS 2 bag (rosbag2, MCAP storage) of the estimate, as trimouse export writes; "
        "it appears when the run ends",
    )
    parser.add_argument(
        "--plot",
        nargs="?",
        const="live.png",
        metavar="PNG",
        help="live plot (PNG, and SVG beside it, refreshed each second without a display)",
    )
    parser.add_argument(
        "--device",
        action="append",
        metavar="NAME",
        help="a mouse by stable name, per sensor in order",
    )
    parser.add_argument(
        "--mapping", metavar="FILE.toml", help="sensor mapping from trimouse identify"
    )
    parser.add_argument("--method", choices=[m.value for m in Method], default=Method.EKF.value)
    parser.add_argument("--gate", choices=[g.value for g in Gate], default=None)
    parser.add_argument("--no-self-calibration", action="store_true")
    parser.add_argument(
        "--pose-rate",
        type=options.number(0.0, 1000.0, "Hz"),
        default=10.0,
        metavar="HZ",
        help="JSON Lines poses per second (0: none; at most 1000)",
    )
    parser.add_argument("--duration", type=options.number(*options.DURATION_S), metavar="S",
                        help="stop after this long")
    parser.add_argument(
        "--simulate",
        metavar="SCENARIO",
        help="run the simulated robot (default scenario umbmark-ccw when no mice)",
    )
    parser.add_argument(
        "--allow-missing", action="store_true", help="start even if a mapped mouse is absent"
    )


def _stop_on_signals(pipeline: LivePipeline) -> dict:
    def handler(signum, frame):
        pipeline.stop()

    old = {}
    for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP):
        old[sig] = signal.signal(sig, handler)
    return old


class _Plotter:
    """The path and the gate's decisions, redrawn at most once a second."""

    def __init__(self, target: str) -> None:
        import os

        self.interactive = bool(os.environ.get("DISPLAY")) and target == "live.png"
        plt = pyplot(display=self.interactive)
        self.plt = plt
        self.target = target
        self.fig, self.ax = plt.subplots(figsize=(6, 6))
        self.xy: list[tuple[float, float]] = []
        self.alarms: list[tuple[float, float]] = []
        self.next_draw = 0.0

    def __call__(self, step: StepResult) -> None:
        self.xy.append((step.pose.x_mm / 1000, step.pose.y_mm / 1000))
        if step.gate is not None and step.gate.decision.value in ("isolate", "coast"):
            self.alarms.append(self.xy[-1])
        now = time.monotonic()
        if now >= self.next_draw:
            self.draw()
            self.next_draw = now + 1.0

    def draw(self) -> None:
        ax = self.ax
        ax.clear()
        if self.xy:
            xs, ys = zip(*self.xy, strict=True)
            ax.plot(xs, ys, lw=1, label="estimate")
        if self.alarms:
            ax.plot(
                *zip(*self.alarms, strict=True), "rx", ms=4, label="gate: sensor left out / coast"
            )
        ax.set_aspect("equal", adjustable="datalim")
        label_axes(ax, "x (m)", "y (m)")
        ax.grid(alpha=STYLE["grid.alpha"])  # ax.clear() took the style's grid too
        ax.legend(loc="upper right")
        if self.interactive:
            self.plt.pause(0.001)
        else:
            save_figure(self.fig, self.target)


def _simulated_source(scenario: str, tap: object | None):
    from trimouse.devices.simulator import SimConfig, simulate

    result = simulate(scenario, SimConfig.for_surface("flat"), seed=1)
    return SimulatedMice(PacedSource(result.reports), tap), result.true_params


def _method_and_gate(args: argparse.Namespace) -> tuple[Method, Gate]:
    method = Method(args.method)
    gate = Gate(args.gate) if args.gate else default_gate(method)
    if method is Method.THESIS and gate is Gate.PARITY:
        raise InputError(None, "--method thesis takes --gate distance or none", field="--gate")
    return method, gate


def _scenario_to_simulate(args: argparse.Namespace) -> str | None:
    """``--simulate``'s scenario; without it and with no mouse plugged in or named, the
    simulated robot's UMBmark square (said on stderr)."""
    asked_for_mice = bool(args.mapping or args.device)
    if args.simulate is None and not asked_for_mice and not list_mice():
        print(
            "trimouse live: no mice found (see `trimouse devices`); running the simulated robot "
            "(umbmark-ccw, flat floor) in real time instead",
            file=sys.stderr,
        )
        return "umbmark-ccw"
    return args.simulate


def _source(
    args: argparse.Namespace, scenario: str | None, params: RobotParams | None,
    writer: object | None,
) -> tuple[object, RobotParams]:
    """The report source (the simulated robot or the mice, not yet opened) and the
    parameters to run it with (given, else the simulation's or the nominal ones)."""
    if scenario is not None:
        source, sim_params = _simulated_source(scenario, writer)
        return source, params or sim_params
    params = params or nominal(60.0, 400.0)
    mapping = load_mapping(args.mapping) if args.mapping else None
    if mapping is None and all(s.device for s in params.sensors):
        mapping = {i + 1: s.device for i, s in enumerate(params.sensors)}
    reader = EvdevReader(
        mapping, devices=args.device, tap=writer, require_all=not args.allow_missing
    )
    return reader, params


def run(args: argparse.Namespace) -> int:
    check_outputs(
        [("--out", args.out), ("--record", args.record), ("--bag", args.bag),
         *(("--plot", str(p)) for p in (figure_paths(args.plot) if args.plot else []))],
        [("--params", args.params), ("--mapping", args.mapping)],
    )
    params = load_params(args.params) if args.params else None
    method, gate = _method_and_gate(args)
    if args.mapping and args.device:
        raise InputError(None, "give either --mapping or --device, not both", field="--device")
    scenario = _scenario_to_simulate(args)
    from trimouse.devices.recording import RecordingWriter

    writer = RecordingWriter(args.record) if args.record else None
    source, params = _source(args, scenario, params, writer)

    bag = None
    if args.bag:
        from trimouse.ros_bag import BagWriter

        bag = BagWriter(args.bag)  # refused now, before a mouse is opened, if it exists
    pipeline = LivePipeline(
        source,
        params,
        method=method,
        gate=gate,
        self_calibration=not args.no_self_calibration,
        pose_out=sys.stdout if args.pose_rate > 0 else None,
        pose_rate_hz=args.pose_rate,
        status_out=sys.stderr,
        on_step=_Plotter(args.plot) if args.plot else None,
        recorders=[r for r in (writer, bag) if r is not None],
    )
    # before the mice are opened: from then on the kernel queues their reports, and none
    # should wait for the estimator's first-call costs (imports, numba kernels)
    pipeline.warm_up()
    freeze_startup_heap()  # no collection walks the warm heap while the mice are read
    if isinstance(source, EvdevReader):
        source.open()
    old = _stop_on_signals(pipeline)
    try:
        with contextlib.ExitStack() as stack:
            if bag is not None:
                stack.enter_context(bag)
            stack.enter_context(source)
            status = pipeline.run(out_tum=args.out, duration_s=args.duration)
    finally:
        for sig, handler in old.items():
            signal.signal(sig, handler)
        if pipeline.on_step is not None:
            pipeline.on_step.draw()
    for event in status.events:
        print(f"trimouse live: {event}", file=sys.stderr)
    if args.record and writer is not None:
        print(f"trimouse live: recording {Path(args.record)}", file=sys.stderr)
    return 0

"""Event-to-pose latency of the live pipeline, on replayed event streams.

A stream of reports is played in real time (``trimouse.live_simulated.PacedSource``: each item is
handed over at its own time, as a reader would) through ``trimouse.live.LivePipeline``
(framer -> estimator -> pose), and for every report the latency is measured from its time
stamp (the kernel's CLOCK_MONOTONIC time on a real reader) to the moment the pipeline emits
the first pose whose frame includes it (the first frame with end >= the report's time).
Printed per stream and method: median and p99 in ms, the ratio to the baseline method (the
thesis's closed form, the cheapest estimator, measured in the same run), and the framer's
bound for a silent mouse. A frame is released once no later report can reach it: when every
mouse has reported at or after its end (each one's next report covers a window from its
last on), which for three mice polled at 1 kHz is well within a poll; or, when a mouse is
silent, once the stream's time has passed the frame's end by 1.5 x the slowest report
interval + one frame (the bound printed), the most a silent mouse's next report reaches
back.

Streams: simulated runs (125 Hz mice with 8 ms frames, the xHCI default; 1 kHz mice with
1 ms frames), and optionally a recording from the QEMU rig (``--recording``, e.g.
``tests/hil/cache/motion_clean.mcap`` with ``--params tests/hil/cache/motion_params.toml``,
written by tests/test_hil_motion.py, whose own figures measured in the guest are in
``tests/hil/cache/last_motion_run.json``).

    .venv/bin/python benchmarks/latency.py [--seconds 5] [--recording R.mcap --params P.toml]
"""

from __future__ import annotations

import argparse
import time
from dataclasses import replace

import numpy as np
from trimouse.devices.simulator import SimConfig, simulate
from trimouse.estimator.factory import default_gate
from trimouse.estimator.method_types import Method, StepResult
from trimouse.estimator.params import RobotParams
from trimouse.estimator.records import Report, SourceItem

from trimouse.live import LivePipeline
from trimouse.live_simulated import PacedSource

METHODS = (Method.THESIS, Method.EKF)  # the first is the baseline of the ratios


def measure(
    items: list[SourceItem], params: RobotParams, method: Method
) -> tuple[np.ndarray, float]:
    """Latencies (s) of every report of ``items`` played in real time; and wall seconds."""
    source = PacedSource(items)
    emitted: list[tuple[float, float]] = []  # (frame end, source clock at emission)

    def on_step(step: StepResult) -> None:
        emitted.append((step.pose.t_s, source.clock()))

    pipeline = LivePipeline(
        source, params, method=method, gate=default_gate(method), on_step=on_step
    )
    pipeline.warm_up()  # as `trimouse live` does before it opens the mice
    t0 = time.monotonic()
    pipeline.run()
    wall = time.monotonic() - t0
    ends = np.array([e[0] for e in emitted])
    at = np.array([e[1] for e in emitted])
    t_rep = np.array([i.t_s for i in items if isinstance(i, Report)])
    k = np.searchsorted(ends, t_rep - 1e-9)
    ok = k < len(ends)
    return at[k[ok]] - t_rep[ok], wall


def simulated(rate_hz: float, frame_s: float, seconds: float) -> tuple[list, RobotParams]:
    result = simulate("arc", SimConfig.for_surface("flat").with_rates(rate_hz), seed=7)
    items = [i for i in result.reports if i.t_s <= seconds]
    p = result.true_params
    return items, replace(p, estimator=replace(p.estimator, frame_period_s=frame_s))


def recorded(path: str, params_path: str, seconds: float) -> tuple[list, RobotParams]:
    from trimouse.devices.recording import RecordingSource
    from trimouse.estimator.params_toml import load_params

    items = list(RecordingSource(path))
    reports = [i for i in items if isinstance(i, Report)]
    start = reports[0].t_s if reports else 0.0
    return [i for i in items if i.t_s <= start + seconds], load_params(params_path)


def silent_bound_ms(params: RobotParams, items: list[SourceItem]) -> float:
    interval = params.estimator.report_interval_s
    if not interval:
        t = {}
        gaps = []
        for i in items:
            if isinstance(i, Report):
                if i.sensor in t:
                    gaps.append(i.t_s - t[i.sensor])
                t[i.sensor] = i.t_s
        interval = float(np.percentile([g for g in gaps if 0 < g < 0.1], 20)) if gaps else 0.008
    return 1e3 * (1.5 * interval + params.estimator.frame_period_s)


def scheduling_hiccups(seconds: float = 2.0) -> np.ndarray:
    """How late a 1 ms sleep wakes up on this machine (s): its own latency floor. On a
    virtual machine with CPU steal, pauses of ~0.1 s are seen (measured here: 97 ms, 7 over
    20 ms in 5 s) that put the same tail on every pipeline's p99."""
    over = []
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        t = time.monotonic()
        time.sleep(0.001)
        over.append(time.monotonic() - t - 0.001)
    return np.array(over)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=5.0, help="seconds of each stream (5)")
    ap.add_argument("--recording", metavar="R.mcap", help="also a recording (rig or robot)")
    ap.add_argument("--params", metavar="P.toml", help="the recording's parameters")
    args = ap.parse_args()
    streams = [
        ("simulated 3 x 125 Hz, 8 ms frames", *simulated(125.0, 0.008, args.seconds)),
        ("simulated 3 x 1 kHz, 1 ms frames", *simulated(1000.0, 0.001, args.seconds)),
    ]
    if args.recording:
        if not args.params:
            ap.error("--recording needs --params")
        streams.append(
            (f"recording {args.recording}", *recorded(args.recording, args.params, args.seconds))
        )
    late = scheduling_hiccups()
    print(
        f"this machine: a 1 ms sleep wakes {1e3 * np.median(late):.2f} ms late (median), "
        f"p99 {1e3 * np.percentile(late, 99):.2f} ms, worst {1e3 * late.max():.1f} ms in 2 s"
    )
    print(f"event-to-pose latency, streams played in real time ({args.seconds:g} s each)")
    print(
        f"  {'stream':48s} {'method':7s} {'reports':>7s} {'median ms':>9s} {'p99 ms':>8s} "
        f"{'x base':>6s} {'p99 x base':>10s} {'silent bound ms':>15s}"
    )
    for label, items, params in streams:
        base = base99 = None
        for method in METHODS:
            lat, _ = measure(items, params, method)
            med, p99 = 1e3 * np.median(lat), 1e3 * np.percentile(lat, 99)
            base, base99 = base or med, base99 or p99
            print(
                f"  {label:48s} {method.value:7s} {len(lat):7d} {med:9.2f} {p99:8.2f} "
                f"{med / base:6.2f} {p99 / base99:10.2f} {silent_bound_ms(params, items):15.1f}"
            )


if __name__ == "__main__":
    main()

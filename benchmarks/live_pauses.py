"""What the live loop's main thread costs the reader: its time per frame, and the garbage
collector's full collection, which holds the interpreter lock (so the reader) throughout.

- **The full collection**, in a fresh process per method: the objects a collection walks
  once the estimator is warm (as ``trimouse live`` warms it before it opens the mice), the
  time a full collection takes then (median of 5), and the same after
  :func:`trimouse.heap_freeze.freeze_startup_heap`, which ``live`` and ``record`` call; the
  ratio of the two. The kernel keeps 128 events per mouse (about 42 reports of a mouse
  that moves both axes, 42 ms at 1 kHz): a longer pause loses counts.
- **The estimator per frame with a mouse absent**: ``update`` on a straight run's frames
  with all three mice, then with sensor 3 absent (unplugged), best of 3 blocks of 200 frames;
  its ratio to the frames with all three. With a mouse absent the EKF takes its numpy
  path, not its compiled kernel, and the live loop's main thread, holding the interpreter
  lock meanwhile, is that much harder on the reader.
- **The live loop per frame**: ``LivePipeline`` on a simulated drive (three 125 Hz mice,
  8 ms frames) handed over at once, writing its TUM file and its pose lines at
  ``--pose-rate`` 10 and 1000 Hz; the wall time per frame, best of 3, and its ratio to the
  thesis method's at 10 Hz (the baseline, measured in the same run).

    .venv/bin/python benchmarks/live_pauses.py [--seconds 20]
"""

from __future__ import annotations

import argparse
import gc
import io
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from latency import simulated  # the same simulated stream as the latency benchmark
from trimouse.devices.source import ListSource
from trimouse.estimator.factory import default_gate, make_estimator
from trimouse.estimator.kinematics import Geometry, predicted_counts
from trimouse.estimator.method_types import Method
from trimouse.estimator.params import RobotParams
from trimouse.estimator.records import N_SENSORS, Frame

from trimouse.heap_freeze import freeze_startup_heap
from trimouse.live import LivePipeline, warm_up_estimator

METHODS = (Method.THESIS, Method.EKF)  # the first is the baseline of the ratios
POSE_RATES_HZ = (10.0, 1000.0)


def drive(seconds: float) -> tuple[list, RobotParams]:
    """benchmarks/latency.py's simulated stream: three 125 Hz mice, 8 ms frames."""
    return simulated(125.0, 0.008, seconds)


def full_collection_s(repeat: int = 5) -> float:
    times = []
    for _ in range(repeat):
        t = time.perf_counter()
        gc.collect()
        times.append(time.perf_counter() - t)
    return statistics.median(times)


def heap_figures(method: Method) -> str:
    """In this process: warm ``method``, then the collection's figures, one line."""
    _, params = drive(1.0)
    warm_up_estimator(params, method, default_gate(method))
    gc.collect()
    walked, before = len(gc.get_objects()), full_collection_s()
    frozen = freeze_startup_heap()
    after = full_collection_s()
    return f"{walked} {before} {frozen} {len(gc.get_objects())} {after}"


def update_s(method: Method, params: RobotParams, present: np.ndarray) -> float:
    """The estimator's ``update`` per frame on a straight run at 200 mm/s (best of 3 blocks
    of 200 frames), the sensors ``present``."""
    period = params.estimator.frame_period_s
    estimator = make_estimator(method, params, gate=default_gate(method))
    counts = predicted_counts(Geometry.from_params(params), np.array([200.0, 0.0, 0.0]),
                              period).reshape(N_SENSORS, 2) * present[:, None]  # fmt: skip
    everyone = np.ones(N_SENSORS, bool)
    for k in range(100):  # moving, every mouse there
        estimator.update(Frame(k * period, (k + 1) * period, counts, everyone))
    best, k = float("inf"), 100
    for _ in range(3):
        t = time.perf_counter()
        for _ in range(200):
            estimator.update(Frame(k * period, (k + 1) * period, counts, present))
            k += 1
        best = min(best, (time.perf_counter() - t) / 200)
    return best


def per_frame_s(items: list, params: RobotParams, method: Method, pose_rate_hz: float) -> float:
    best = float("inf")
    with tempfile.TemporaryDirectory() as tmp:
        for _ in range(3):
            pipeline = LivePipeline(ListSource(items), params, method=method,
                                    gate=default_gate(method), pose_out=io.StringIO(),
                                    pose_rate_hz=pose_rate_hz)  # fmt: skip
            pipeline.warm_up()
            t = time.perf_counter()
            pipeline.run(out_tum=str(Path(tmp) / "live.tum"))
            best = min(best, (time.perf_counter() - t) / max(pipeline.status.frames, 1))
    return best


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=20.0, help="seconds of the drive (20)")
    ap.add_argument("--heap", choices=[m.value for m in METHODS], help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.heap:  # the fresh process of one method's collection figures
        print(heap_figures(Method(args.heap)))
        return
    print("full garbage collection once the estimator is warm (fresh process per method)")
    print(f"  {'method':7s} {'objects':>8s} {'collection ms':>13s} {'frozen':>7s} "
          f"{'left':>6s} {'after freeze ms':>15s} {'ratio':>7s}")  # fmt: skip
    for method in METHODS:
        done = subprocess.run([sys.executable, __file__, "--heap", method.value],
                              capture_output=True, text=True, check=True)  # fmt: skip
        walked, before, frozen, left, after = done.stdout.split()[-5:]
        ratio = float(after) / float(before)
        print(f"  {method.value:7s} {walked:>8s} {1e3 * float(before):13.2f} {frozen:>7s} "
              f"{left:>6s} {1e3 * float(after):15.3f} {ratio:7.4f}")  # fmt: skip
    items, params = drive(args.seconds)
    warm_up_estimator(params, Method.EKF, default_gate(Method.EKF))
    print("the estimator's update per frame, straight run (best of 3 x 200 frames)")
    for method in METHODS:
        both = [update_s(method, params, np.array(p)) for p in ((1, 1, 1), (1, 1, 0))]
        print(f"  {method.value:7s} all three {1e6 * both[0]:7.1f} us, sensor 3 absent "
              f"{1e6 * both[1]:7.1f} us: x {both[1] / both[0]:5.2f}")  # fmt: skip
    print(f"live loop per frame ({args.seconds:g} s drive, 3 x 125 Hz, 8 ms frames; "
          "best of 3; x base: against the thesis method at 10 Hz)")  # fmt: skip
    base = None
    for method in METHODS:
        for rate in POSE_RATES_HZ:
            cost = per_frame_s(items, params, method, rate)
            base = cost if base is None else base
            print(f"  {method.value:7s} --pose-rate {rate:6g}: {1e6 * cost:7.1f} us a frame, "
                  f"x base {cost / base:5.2f}")  # fmt: skip


if __name__ == "__main__":
    main()

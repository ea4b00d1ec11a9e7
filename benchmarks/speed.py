"""Speed benchmark: frames per second on one core, moving and standing, EKF beside lsq
and the thesis method, on the same simulated frames in the same run.

    .venv/bin/python benchmarks/speed.py [--profile]

Estimator alone: moving = a random drive (simulator, flat); standing = the same number
of all-zero frames. Cost per second of log = (1 / fps) * frames per second of log.

Whole replay (what a user pays per second of log): reports CSV -> framer -> estimator,
on the random drive's reports and on a log of the same robot standing for 60 s (its
mice send nothing; the framer still makes every frame), timed end to end.

``--profile`` prints the EKF's cProfile top entries (where the time goes).
"""

from __future__ import annotations

import argparse
import cProfile
import pstats
import tempfile
import time
from pathlib import Path

import numpy as np
from common import run_sim, table

from devices.framer import Framer
from devices.reports_csv import ReportsCsvSource, write_reports_csv
from devices.simulator import SimConfig
from estimator.methods import Gate, Method, make_estimator
from estimator.records import Frame, Report


def fps(method: Method, params, frames, repeat: int = 3, **kw) -> float:
    best = float("inf")
    for _ in range(repeat):
        est = make_estimator(
            method,
            params,
            gate=kw.pop("gate", None)
            or (Gate.DISTANCE if method is Method.THESIS else Gate.PARITY),
            **kw,
        )
        t0 = time.perf_counter()
        for f in frames:
            est.update(f)
        best = min(best, time.perf_counter() - t0)
    return len(frames) / best


def replay_seconds(path, params, method: Method, **kw) -> float:
    """Wall time of a whole replay of a reports CSV (best of 3)."""
    best = float("inf")
    for _ in range(3):
        t0 = time.perf_counter()
        framer = Framer(params.estimator.frame_period_s)
        est = None
        for frame in framer.frames(ReportsCsvSource(path)):
            if est is None:
                est = make_estimator(method, params, start_time_s=frame.t_start_s, **kw)
            est.update(frame)
        best = min(best, time.perf_counter() - t0)
    return best


def whole_replay_table(sim) -> str:
    with tempfile.TemporaryDirectory() as tmp:
        moving_csv = Path(tmp) / "moving.csv"
        write_reports_csv(moving_csv, sim.result.reports)
        moving_s = sim.result.reports[-1].t_s - sim.result.reports[0].t_s
        standing_csv = Path(tmp) / "standing.csv"
        standing_s = 60.0
        write_reports_csv(standing_csv, [Report(0.0, 1, 1, 0), Report(standing_s, 1, -1, 0)])
        rows = []
        for method, kw in [(Method.THESIS, {}), (Method.LSQ, {}), (Method.EKF, {})]:
            per_moving = replay_seconds(moving_csv, sim.params, method, **kw) / moving_s
            per_standing = replay_seconds(standing_csv, sim.params, method, **kw) / standing_s
            rows.append(
                [
                    method.value,
                    f"{1e3 * per_moving:.2f}",
                    f"{1e3 * per_standing:.3f}",
                    f"{per_moving / per_standing:.1f}",
                ]
            )
    return table(
        rows, ["method", "ms CPU per s of log, moving", "standing", "standing / moving cost ratio"]
    )


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--profile", action="store_true")
    args = ap.parse_args()
    sim = run_sim("random", SimConfig.for_surface("flat"), 3)
    moving = [f for f in sim.frames if f.moving][:4000]
    dt = sim.params.estimator.frame_period_s
    standing = [
        Frame(k * dt, (k + 1) * dt, np.zeros((3, 2)), np.ones(3, bool)) for k in range(len(moving))
    ]
    rows = []
    base = {}
    for method, kw in [
        (Method.THESIS, {}),
        (Method.LSQ, {}),
        (Method.EKF, {}),
        (Method.EKF, {"self_calibration": False}),
    ]:
        name = method.value + (" no-self-cal" if kw else "")
        fm = fps(method, sim.params, moving, **dict(kw))
        fs = fps(method, sim.params, standing, **dict(kw))
        base.setdefault("m", fm)
        rows.append(
            [
                name,
                f"{fm:,.0f}",
                f"{fm * dt:.1f}",
                f"{fm / base['m']:.3f}",
                f"{fs:,.0f}",
                f"{fs / fm:.1f}",
            ]
        )
    print(f"frame period {dt * 1e3:.0f} ms; {len(moving)} moving frames, {len(standing)} standing")
    print(
        table(
            rows,
            [
                "method",
                "moving fps",
                "x real time at 8 ms",
                "moving / thesis",
                "standing fps",
                "standing / moving cost ratio",
            ],
        )
    )
    print("\nwhole replay (reports CSV -> framer -> estimator):")
    print(whole_replay_table(sim))
    if args.profile:
        est = make_estimator(Method.EKF, sim.params)
        pr = cProfile.Profile()
        pr.enable()
        for f in moving:
            est.update(f)
        pr.disable()
        pstats.Stats(pr).sort_stats("tottime").print_stats(15)


if __name__ == "__main__":
    main()

"""Speed benchmark: frames per second on one core, moving and standing, EKF beside lsq
and the thesis method, on the same simulated frames in the same run.

    .venv/bin/python benchmarks/speed.py [--profile]

Moving: a random drive (simulator, flat); standing: the same number of all-zero frames.
Cost per second of log = (1 / fps) * frames per second of log. ``--profile`` prints the
EKF's cProfile top entries (where the time goes).
"""

from __future__ import annotations

import argparse
import cProfile
import pstats
import time

import numpy as np
from common import run_sim, table

from devices.simulator import SimConfig
from estimator.methods import Gate, Method, make_estimator
from estimator.records import Frame


def fps(method: Method, params, frames, repeat: int = 3, **kw) -> float:
    best = float("inf")
    for _ in range(repeat):
        est = make_estimator(method, params, gate=kw.pop("gate", None) or (
            Gate.DISTANCE if method is Method.THESIS else Gate.PARITY), **kw)
        t0 = time.perf_counter()
        for f in frames:
            est.update(f)
        best = min(best, time.perf_counter() - t0)
    return len(frames) / best


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--profile", action="store_true")
    args = ap.parse_args()
    sim = run_sim("random", SimConfig.for_surface("flat"), 3)
    moving = [f for f in sim.frames if f.moving][:4000]
    dt = sim.params.estimator.frame_period_s
    standing = [Frame(k * dt, (k + 1) * dt, np.zeros((3, 2)), np.ones(3, bool))
                for k in range(len(moving))]
    rows = []
    base = {}
    for method, kw in [(Method.THESIS, {}), (Method.LSQ, {}), (Method.EKF, {}),
                       (Method.EKF, {"self_calibration": False})]:
        name = method.value + (" no-self-cal" if kw else "")
        fm = fps(method, sim.params, moving, **dict(kw))
        fs = fps(method, sim.params, standing, **dict(kw))
        base.setdefault("m", fm)
        rows.append([name, f"{fm:,.0f}", f"{fm * dt:.1f}", f"{fm / base['m']:.3f}", f"{fs:,.0f}",
                     f"{fs / fm:.1f}"])
    print(f"frame period {dt * 1e3:.0f} ms; {len(moving)} moving frames, {len(standing)} standing")
    print(table(rows, ["method", "moving fps", "x real time", "moving / thesis",
                       "standing fps", "standing / moving cost ratio"]))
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

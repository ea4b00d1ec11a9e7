"""Gate tuning on a simulated labelled set: is the recommended false-alarm probability's
rate on held-out fault-free logs within 2x of its target, and what does the sweep cost?

    .venv/bin/python benchmarks/gate_tuning.py [--logs 4] [--held-out 4] [--thresholds 20]
                                               [--scenario random] [--faults 0.5]
                                               [--jobs N] [--repeat 3] [--dask]

Simulates ``--logs`` runs of one robot with random-reading bursts (``--faults`` Hz per
sensor) and ``--held-out`` fault-free runs of the same robot on other seeds, sweeps
``--thresholds`` probabilities (log-spaced over 1e-6..1e-2) over the faulty logs as
``trimouse tune-gate`` does, and replays the held-out logs at the recommended one. Prints
the cost of the sweep against one replay of the same logs (the same pool in the same
process, after a warm-up: ``gate_scores.replay`` of each log at one probability, reading,
framing, estimating and scoring it, as each of the sweep's jobs does once; each timed
``--repeat`` times, interleaved, the fastest kept: a process pool's start and the machine's
other load make single runs of a second vary by a third), the thesis's distance rule at
0.5 mm against the same replay (``tune-gate`` runs it once per ``--mm`` limit), and
with ``--dask`` the sweep's time in one local process, in two, and on a
``dask.distributed.LocalCluster`` of 2 worker processes (and whether their rows are the
same).
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import math  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from trimouse.cli import main as trimouse  # noqa: E402
from trimouse.gate_labels import ReplayJob  # noqa: E402
from trimouse.gate_recommendation import recommend  # noqa: E402
from trimouse.gate_scores import replay  # noqa: E402
from trimouse.gate_sweep import distance_gate, sweep  # noqa: E402
from trimouse.work_pool import DaskPool, LocalPool  # noqa: E402


def _simulate(root: Path, scenario: str, seed: int, faults: float) -> Path:
    out = root / f"{scenario}-{seed}{'-faulty' if faults else ''}"
    status = trimouse(["simulate", scenario, "--out", str(out), "--seed", str(seed),
                       "--robot-seed", "0", "--faults", repr(faults)])  # fmt: skip
    if status != 0:
        raise SystemExit(f"simulate {scenario} --seed {seed} failed")
    return out


def _jobs(runs: list[Path], params: Path, guard_s: float = 0.02) -> list[ReplayJob]:
    return [ReplayJob(str(run / "reports.csv"), str(params), "ekf", "parity", 1e-3,
                      str(run / "truth.tum"), guard_s) for run in runs]  # fmt: skip


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--logs", type=int, default=4)
    parser.add_argument("--held-out", type=int, default=4)
    parser.add_argument("--thresholds", type=int, default=20)
    parser.add_argument("--scenario", default="random")
    parser.add_argument("--faults", type=float, default=0.5)
    parser.add_argument("--jobs", type=int, default=None)
    parser.add_argument("--repeat", type=int, default=3)
    parser.add_argument("--dask", action="store_true")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory(prefix="gate-tuning-") as tmp:
        root = Path(tmp)
        faulty = [_simulate(root, args.scenario, s, args.faults) for s in range(args.logs)]
        held = [_simulate(root, args.scenario, 100 + s, 0.0) for s in range(args.held_out)]
        params = faulty[0] / "params.toml"  # the one robot's true parameters
        probabilities = [float(p) for p in np.logspace(-6, -2, args.thresholds)]
        pool = LocalPool(args.jobs)
        tuning = _jobs(faulty, params)
        pool.map(replay, tuning[:1], desc="warm-up")  # numba's compiled kernels, loaded once

        one_replay_s = sweep_s = distance_s = math.inf
        for _ in range(max(args.repeat, 1)):
            start = time.perf_counter()
            pool.map(replay, tuning, desc="one replay")
            one_replay_s = min(one_replay_s, time.perf_counter() - start)
            start = time.perf_counter()
            result = sweep(tuning, probabilities, pool)
            sweep_s = min(sweep_s, time.perf_counter() - start)
            start = time.perf_counter()
            distance_gate(tuning, [0.5], pool)
            distance_s = min(distance_s, time.perf_counter() - start)
        print(f"the thesis's distance rule at 0.5 mm (one replay of the logs at one limit, as "
              f"tune-gate runs per --mm value): {distance_s:.2f} s, "
              f"{distance_s / one_replay_s:.2f}x one replay")  # fmt: skip
        best, reason = recommend(result.rows, 1.5, 0.99)
        print(f"{args.logs} faulty logs ({args.scenario}, {args.faults:g} Hz bursts per "
              f"sensor), {args.thresholds} probabilities 1e-6..1e-2")  # fmt: skip
        print(f"sweep: {sweep_s:.2f} s, {result.replays} estimators for "
              f"{args.thresholds * args.logs} (probabilities x logs), stepping "
              f"{result.frames_stepped / result.frames:.2f}x the logs' frames; one replay of "
              f"the same logs: {one_replay_s:.2f} s; "
              f"ratio {sweep_s / one_replay_s:.2f}x")  # fmt: skip
        print(f"recommended {best.pfa:.3g}: {reason}")
        print(f"  on the tuning logs: detection {best.detection:.4f}, false alarms "
              f"{best.false_alarm:.2e} per fault-free frame, isolation {best.isolation:.3f}")
        check = sweep(_jobs(held, params), [best.pfa], pool, desc="held-out")
        row = check.rows[0]
        ratio = row.false_alarm / best.pfa
        print(f"held-out fault-free logs ({args.held_out}): {row.counts['false_alarms']} "
              f"false alarms in {row.counts['clean_frames']} moving frames = "
              f"{row.false_alarm:.2e}, {ratio:.2f}x the target {best.pfa:.3g} "
              f"({'within' if ratio <= 2.0 else 'NOT within'} 2x)")  # fmt: skip
        if args.dask:
            from dask.distributed import Client, LocalCluster

            timings = {}
            results = {}
            for name, where in (("1 local process", LocalPool(1)),
                                ("2 local processes", LocalPool(2))):  # fmt: skip
                start = time.perf_counter()
                results[name] = sweep(tuning, probabilities, where, desc=name).rows
                timings[name] = time.perf_counter() - start
            cluster = LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                   dashboard_address=":0")  # fmt: skip
            with cluster, Client(cluster) as client:
                dask_pool = DaskPool(client)
                dask_pool.map(replay, tuning[:2], desc="warm-up")  # the workers' imports
                start = time.perf_counter()
                results["Dask, 2 workers"] = sweep(tuning, probabilities, dask_pool).rows
                timings["Dask, 2 workers"] = time.perf_counter() - start
            base = timings["1 local process"]
            same = all(rows == results["1 local process"] for rows in results.values())
            print(f"the {args.thresholds}-probability sweep of {args.logs} logs: " + "; ".join(
                f"{name} {t:.1f} s ({base / t:.2f}x)" for name, t in timings.items()
            ) + f"; rows identical: {same}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

"""Calibration benchmark: the least-squares calibrator against the thesis's closed form.

What is measured (all on simulated data; the thesis's closed form, eqs. 1-10, is the
baseline, run on the same runs in the same invocation, and every "ratio" column is a
number divided by the closed form's):

(a) Recovered-parameter errors. Per seed, :func:`calibration.simulated.write_calibration_set`
    draws a hidden true robot off nominal (radius +-3 %, orientation +-1.5 deg plus a
    0.3 deg axis remainder, resolutions +-12 %) and simulates the thesis's procedure (5 x
    1000 mm per sensor, one 5 x 360 deg rotation) on the flat floor. Both calibrators run on
    the same runs; per parameter kind (resolution in %, orientation in deg, position in mm)
    the max and the RMS of |recovered - true| over all sensors and seeds, and LSQ/CF.
    ``--outliers`` also injects wild frames (as tests/calibration/test_calibration.py does) and adds
    the robust (soft_l1) calibrator.

(b) Simulated UMBmark (Borenstein and Feng): for the robot of each seed, 5 clockwise and
    5 counter-clockwise 4 m squares of that SAME robot (the hidden truth of its calibration
    set, no further mounting or resolution spread), each run with its own simulator seed
    (floor-height modulation, noise, polling, jitter differ). Each run is replayed through
    the THESIS and the EKF estimators (estimator.factory.make_estimator, one frame per
    update, devices.framer.Framer) with three parameter sets: nominal, closed-form
    calibrated, LSQ calibrated (both from that robot's calibration set), and
    calibration.umbmark gives E_max = max(r_cg,cw, r_cg,ccw). Ratio: E_max over the
    thesis method with closed-form parameters (the thesis's own pipeline).
    ``--carpet`` repeats (b) on carpet (calibration set and squares on carpet).

Run (2 cores; BLAS is pinned to one thread per process, because oversubscribed BLAS
threads make scipy's SVDs ~100x slower on a loaded 2-core box)::

    .venv/bin/python benchmarks/calibration.py            # 3 seeds, flat (~5-6 min)
    .venv/bin/python benchmarks/calibration.py --quick    # 2 seeds, UMBmark on 1 robot
    .venv/bin/python benchmarks/calibration.py --seeds 5 --jobs 2 --carpet --outliers

Measured on 2 cores shared with other jobs (load ~4): ``--quick --outliers`` 85 s;
``--carpet --outliers`` (3 seeds) 13 min wall, 8.5 min CPU. Most of it is the UMBmark:
per robot 10 simulated 54 s squares, each replayed 6 times (the EKF ~2 s a replay).
"""

from __future__ import annotations

import os

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import math  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from concurrent.futures import ProcessPoolExecutor  # noqa: E402
from dataclasses import replace  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402
from trimouse.calibration import lsq  # noqa: E402
from trimouse.calibration.closed_form import calibrate_closed_form  # noqa: E402
from trimouse.calibration.manifest import load_manifest  # noqa: E402
from trimouse.calibration.simulated import with_wild_frames, write_calibration_set  # noqa: E402
from trimouse.calibration.umbmark import UmbRun, return_error, umbmark  # noqa: E402
from trimouse.estimator.params import RobotParams  # noqa: E402

KINDS = ("resolution %", "orientation deg", "position mm")
TOL = {"resolution %": 0.3, "orientation deg": 0.1, "position mm": 0.5}
RES = [j for j, n in enumerate(lsq.PARAM_NAMES) if n.startswith("res")]
PSI = [j for j, n in enumerate(lsq.PARAM_NAMES) if n.startswith("psi")]
POS = [j for j, n in enumerate(lsq.PARAM_NAMES) if n[0] in "xy"]
UMB_RUNS = 5  # per direction (Borenstein)


def errors(values: np.ndarray, truth: np.ndarray) -> dict[str, np.ndarray]:
    e = values - truth
    return {
        "resolution %": 100.0 * e[RES] / truth[RES],
        "orientation deg": np.degrees(e[PSI]),
        "position mm": e[POS],
    }


def calibrate_seed(job: tuple[int, str, bool, str]) -> dict:
    """One robot: its calibration set, LSQ and closed form (and soft_l1 with outliers)."""
    seed, surface, outliers, tmp = job
    t0 = time.perf_counter()
    out_dir = Path(tmp) / f"cal-{surface}-{seed}"
    cs = write_calibration_set(out_dir, seed, surface)
    manifest = load_manifest(cs.manifest)
    data = [lsq.frame_run(r, lsq.DEFAULT_FRAME_S) for r in manifest.runs]
    res = lsq.calibrate_lsq(manifest, runs_data=data)
    cf = calibrate_closed_form(manifest)
    truth = lsq.param_vector(cs.truth)
    row = {
        "seed": seed,
        "surface": surface,
        "truth": cs.truth,
        "nominal": manifest.params,
        "lsq_params": res.params,
        "cf_params": cf.params,
        "err": {"LSQ": errors(res.values, truth), "CF": errors(cf.values, truth)},
        "z": (res.values - truth) / res.std,
    }
    if outliers:
        bad = with_wild_frames(data, seed + 7)
        lin = lsq.calibrate_lsq(manifest, runs_data=bad)
        rob = lsq.calibrate_lsq(manifest, runs_data=bad, loss="soft_l1")
        row["err"]["LSQ wild"] = errors(lin.values, truth)
        row["err"]["soft_l1 wild"] = errors(rob.values, truth)
    row["seconds"] = time.perf_counter() - t0
    return row


def umb_run(job: tuple[RobotParams, str, str, int, dict[str, RobotParams]]) -> list[tuple]:
    """One UMBmark square of the true robot, replayed with each method and parameter set."""
    from trimouse.devices import simulator as sim
    from trimouse.devices.framer import Framer
    from trimouse.estimator.factory import make_estimator
    from trimouse.estimator.method_types import Method

    truth, surface, direction, seed, param_sets = job
    config = sim.SimConfig(
        nominal=truth,
        surface=replace(sim.SURFACES[surface], res_std_frac=0.0),
        mount=sim.MountErrors(),
    )
    result = sim.simulate(f"umbmark-{direction}", config, seed)
    end = result.truth[-1]
    end_truth = (end.x_mm, end.y_mm, end.phi_rad)
    intervals = [s.report_interval_s for s in result.sensors]
    out = []
    for method in (Method.THESIS, Method.EKF):
        for pname, params in param_sets.items():
            try:
                framer = Framer(params.estimator.frame_period_s, intervals)
                est, pose = None, None
                for frame in framer.frames(result.reports):
                    if est is None:
                        est = make_estimator(method, params, start_time_s=frame.t_start_s)
                    pose = est.update(frame).pose
                assert pose is not None
                e_end = (pose.x_mm, pose.y_mm, pose.phi_rad)
                err = return_error(e_end, end_truth)
                out.append((method.name, pname, direction, seed, err, e_end, end_truth, None))
            except Exception as exc:  # a method that fails on a run: reported, the rest go on
                out.append((method.name, pname, direction, seed, None, None, None,
                            f"{type(exc).__name__}: {exc}"))
    return out


def table_a(rows: list[dict]) -> str:
    labels = list(rows[0]["err"])
    lines = [
        f"(a) recovered-parameter errors over {len(rows)} seeds "
        f"({rows[0]['surface']} floor; max and RMS of |recovered - true| over sensors, seeds)",
        f"{'parameter':<16} {'calibrator':<13} {'max':>8} {'rms':>8} {'max/CF':>7} "
        f"{'rms/CF':>7} {'tol':>5}",
    ]
    for kind in KINDS:
        stats = {}
        for lab in labels:
            v = np.abs(np.concatenate([r["err"][lab][kind] for r in rows]))
            stats[lab] = (float(v.max()), float(np.sqrt(np.mean(v**2))))
        cmax, crms = stats["CF"]
        for lab in labels:
            mx, rms = stats[lab]
            lines.append(
                f"{kind:<16} {lab:<13} {mx:8.3f} {rms:8.3f} {mx / cmax:7.2f} "
                f"{rms / crms:7.2f} {TOL[kind]:5.1f}"
            )
    z = np.concatenate([r["z"] for r in rows])
    lines.append(
        f"LSQ std honesty: |true error| <= 3 sigma in {100 * np.mean(np.abs(z) <= 3):.0f} % "
        f"of {z.size} parameters, rms z {np.sqrt(np.mean(z**2)):.2f}"
    )
    return "\n".join(lines)


def table_b(surface: str, rows: list[dict], runs: list[tuple]) -> str:
    lines = [
        f"(b) simulated UMBmark, {surface} floor: 4 m squares, {UMB_RUNS} cw + {UMB_RUNS} ccw "
        "per robot (same robot, different run seeds); E_max in mm",
        f"{'robot':>5} {'method':<7} {'params':<12} {'E_max':>8} {'r_cg cw':>8} "
        f"{'r_cg ccw':>8} {'ratio':>6}",
    ]
    failures = sorted({r[7] for r in runs if r[7]})
    ratios: dict[tuple[str, str], list[float]] = {}
    for row in rows:
        seed = row["seed"]
        res: dict[tuple[str, str], object] = {}
        for method in ("THESIS", "EKF"):
            for pname in ("nominal", "closed form", "LSQ"):
                sel = [r for r in runs if r[3] // 100 == seed and r[0] == method and r[1] == pname]
                if not sel or any(r[4] is None for r in sel):
                    continue
                res[(method, pname)] = umbmark(
                    UmbRun(f"{r[2]}{r[3]}", r[2], r[4], r[5], r[6]) for r in sel
                )
        base = res.get(("THESIS", "closed form"))
        for key, u in res.items():
            ratio = u.e_max_mm / base.e_max_mm if base else math.nan  # type: ignore[attr-defined]
            ratios.setdefault(key, []).append(ratio)
            lines.append(
                f"{seed:5d} {key[0]:<7} {key[1]:<12} {u.e_max_mm:8.1f} "  # type: ignore[attr-defined]
                f"{u.r_cg_cw:8.1f} {u.r_cg_ccw:8.1f} {ratio:6.2f}"  # type: ignore[attr-defined]
            )
    if len(rows) > 1:
        lines.append("geometric mean of the ratio over the robots:")
        for key, vals in ratios.items():
            g = float(np.exp(np.mean(np.log(vals))))
            lines.append(f"{'':5} {key[0]:<7} {key[1]:<12} {'':8} {'':8} {'':8} {g:6.2f}")
    for f in failures:
        lines.append(f"not reported (error): {f}")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seeds", type=int, default=3, help="robots (calibration seeds), default 3")
    ap.add_argument("--quick", action="store_true",
                    help="2 seeds in (a), UMBmark on the first robot only")
    ap.add_argument("--jobs", type=int, default=2, help="worker processes (default 2)")
    ap.add_argument("--carpet", action="store_true", help="also the UMBmark on carpet")
    ap.add_argument("--outliers", action="store_true",
                    help="in (a) also wild frames: linear vs soft_l1 loss")
    args = ap.parse_args(argv)
    seeds = list(range(2 if args.quick else args.seeds))
    umb_seeds = seeds[:1] if args.quick else seeds
    surfaces = ["flat"] + (["carpet"] if args.carpet else [])
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory() as tmp, ProcessPoolExecutor(args.jobs) as pool:
        jobs = [(s, surf, args.outliers and surf == "flat", tmp)
                for surf in surfaces for s in (seeds if surf == "flat" else umb_seeds)]
        cal = list(pool.map(calibrate_seed, jobs))
        print(table_a([r for r in cal if r["surface"] == "flat"]), flush=True)
        t_cal = time.perf_counter() - t0
        for surf in surfaces:
            rows = [r for r in cal if r["surface"] == surf and r["seed"] in umb_seeds]
            if surf != "flat":
                print(table_a(rows).replace("(a)", "(a, carpet)"), flush=True)
            umb_jobs = []
            for row in rows:
                sets = {"nominal": row["nominal"], "closed form": row["cf_params"],
                        "LSQ": row["lsq_params"]}
                for k, direction in enumerate(["cw"] * UMB_RUNS + ["ccw"] * UMB_RUNS):
                    umb_jobs.append((row["truth"], surf, direction, 100 * row["seed"] + k + 1,
                                     sets))
            runs = [r for batch in pool.map(umb_run, umb_jobs) for r in batch]
            print()
            print(table_b(surf, rows, runs), flush=True)
    total = time.perf_counter() - t0
    print(f"\nruntime: {total:.0f} s ({t_cal:.0f} s calibration), {args.jobs} workers")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

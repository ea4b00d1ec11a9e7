"""``trimouse tune-gate LOG --params P``: choose the parity gate's false-alarm probability.

Replays the log once per candidate probability and prints, for each: the alarm rate per
moving frame, isolations per sensor, coasting frames, and, when the truth is known, the
end error and the ATE. Truth is known when ``--truth TRAJ.tum`` is given or a ``truth.tum``
stands beside the log; fault intervals (to score detection and false alarms separately)
come from a ``simulation.json`` beside the log (written by ``trimouse simulate``).

On fault-free data the alarm rate should match the probability asked for (the statistic
is chi-squared with 3 degrees of freedom); a rate far above it says the noise model is too
optimistic for this floor (raise ``proportional_noise``-like settings) or timing is off.
"""

from __future__ import annotations

import argparse
import json
import math
from dataclasses import replace
from pathlib import Path

import numpy as np

from trimouse.devices.source import open_reports
from trimouse.devices.tum import read_tum
from trimouse.estimator.atomic import atomic_write
from trimouse.estimator.errors import InputError
from trimouse.estimator.methods import Decision, Gate, Method
from trimouse.estimator.params_toml import load_params
from trimouse.output import check_outputs
from trimouse.pipeline import replay_steps

NAME = "tune-gate"
HELP = "sweep the parity gate's false-alarm probability over a log and score each setting"
DEFAULT_PROBABILITIES = (1e-6, 1e-5, 1e-4, 1e-3, 1e-2)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("log", metavar="LOG", help="reports CSV or recording")
    parser.add_argument("--params", required=True, metavar="P.toml")
    parser.add_argument(
        "--truth", metavar="TRAJ.tum", help="true trajectory (default: truth.tum beside LOG)"
    )
    parser.add_argument(
        "--pfa",
        default=",".join(f"{p:g}" for p in DEFAULT_PROBABILITIES),
        metavar="P,P,...",
        help="false-alarm probabilities per frame to try",
    )
    parser.add_argument("--method", choices=["ekf", "lsq"], default="ekf")
    parser.add_argument("--csv", metavar="FILE", help="also write the table as CSV")


def _probabilities(text: str) -> list[float]:
    try:
        values = [float(v) for v in text.split(",") if v.strip()]
    except ValueError:
        raise InputError(None, f"not a list of numbers: {text!r}", field="--pfa") from None
    if not values or any(not (0.0 < v < 1.0) for v in values):
        raise InputError(None, "each probability must be in (0, 1)", field="--pfa")
    return sorted(values)


def _faulty_mask_fn(log: Path):
    meta_path = log.parent / "simulation.json"
    if not meta_path.exists():
        return None
    faults = [
        (f["sensor"], f["t_start_s"], f["t_end_s"])
        for f in json.loads(meta_path.read_text())["faults"]
        if f["kind"] != "resolution_step"
    ]

    def faulty(t0: float, t1: float) -> int | None:
        for sensor, a, b in faults:
            if a < t1 and t0 < b:
                return sensor
        return None

    return faulty


def score(log: Path, params, method: Method, pfa: float, truth: np.ndarray | None) -> dict:
    tuned = replace(params, estimator=replace(params.estimator, gate_false_alarm_prob=pfa))
    faulty = _faulty_mask_fn(log)
    row = {
        "pfa": pfa,
        "moving": 0,
        "alarms": 0,
        "isolated": [0, 0, 0],
        "coast": 0,
        "fault_frames": 0,
        "detected": 0,
        "named": 0,
        "clean_frames": 0,
        "false_alarms": 0,
    }
    poses = []
    for step in replay_steps(open_reports(log), tuned, method, Gate.PARITY):
        poses.append((step.pose.t_s, step.pose.x_mm, step.pose.y_mm))
        record = step.gate
        if record is None or record.decision is Decision.IDLE:
            continue
        row["moving"] += 1
        alarm = record.decision in (Decision.ISOLATE, Decision.COAST)
        row["alarms"] += alarm
        if record.decision is Decision.ISOLATE and record.sensor:
            row["isolated"][record.sensor - 1] += 1
        row["coast"] += record.decision is Decision.COAST
        if faulty is not None:
            frame_t1 = record.t_s
            bad = faulty(frame_t1 - tuned.estimator.frame_period_s, frame_t1)
            if bad is None:
                row["clean_frames"] += 1
                row["false_alarms"] += alarm
            else:
                row["fault_frames"] += 1
                row["detected"] += alarm
                row["named"] += record.sensor == bad
    if truth is not None and poses:
        est = np.array(poses)
        x = np.interp(est[:, 0], truth[:, 0], truth[:, 1])
        y = np.interp(est[:, 0], truth[:, 0], truth[:, 2])
        err = np.hypot(est[:, 1] - x, est[:, 2] - y)
        row["ate_mm"] = float(np.sqrt(np.mean(err**2)))
        row["end_error_mm"] = float(err[-1])
    return row


def run(args: argparse.Namespace) -> int:
    log = Path(args.log)
    params = load_params(args.params)
    probabilities = _probabilities(args.pfa)
    truth_path = Path(args.truth) if args.truth else log.parent / "truth.tum"
    check_outputs(
        [("--csv", args.csv)],
        [("LOG", log), ("--params", args.params), ("--truth", truth_path),
         ("simulation.json beside LOG", log.parent / "simulation.json")],
    )
    truth = read_tum(truth_path) if truth_path.exists() else None
    rows = [score(log, params, Method(args.method), p, truth) for p in probabilities]
    has_faults = any(r["fault_frames"] for r in rows) or any(r["clean_frames"] for r in rows)
    header = f"{'pfa':>8} {'alarm rate':>10} {'isolated 1/2/3':>16} {'coast':>6}"
    if has_faults:
        header += f" {'detected':>9} {'named':>7} {'false alarm':>11}"
    if truth is not None:
        header += f" {'ATE mm':>8} {'end mm':>8}"
    print(header)
    for r in rows:
        line = (
            f"{r['pfa']:8.0e} {r['alarms'] / max(r['moving'], 1):10.2e} "
            f"{'/'.join(map(str, r['isolated'])):>16} {r['coast']:6d}"
        )
        if has_faults:
            det = r["detected"] / r["fault_frames"] if r["fault_frames"] else math.nan
            named = r["named"] / r["detected"] if r["detected"] else math.nan
            fa = r["false_alarms"] / r["clean_frames"] if r["clean_frames"] else math.nan
            line += f" {det:9.3f} {named:7.3f} {fa:11.2e}"
        if truth is not None:
            line += f" {r['ate_mm']:8.2f} {r['end_error_mm']:8.2f}"
        print(line)
    if args.csv:
        keys = [k for k in rows[0] if k != "isolated"]
        with atomic_write(args.csv) as handle:
            handle.write(",".join(keys + ["isolated_1", "isolated_2", "isolated_3"]) + "\n")
            for r in rows:
                handle.write(
                    ",".join(str(r[k]) for k in keys)
                    + ","
                    + ",".join(map(str, r["isolated"]))
                    + "\n"
                )
    return 0

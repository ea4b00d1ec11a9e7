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

from trimouse import options
from trimouse.devices.source import open_reports
from trimouse.devices.tum import read_tum
from trimouse.estimator.atomic import atomic_write
from trimouse.estimator.config import setting_range
from trimouse.estimator.errors import InputError, read_text
from trimouse.estimator.methods import Decision, Gate, Method
from trimouse.estimator.params_toml import load_params
from trimouse.output import check_outputs
from trimouse.pipeline import replay_steps
from trimouse.progress import bar

NAME = "tune-gate"
HELP = "sweep the parity gate's false-alarm probability over a log and score each setting"
DEFAULT_PROBABILITIES = (1e-6, 1e-5, 1e-4, 1e-3, 1e-2)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("log", metavar="LOG", help="reports CSV or recording")
    parser.add_argument("--params", required=True, metavar="P.toml")
    parser.add_argument(
        "--truth",
        type=options.existing_file,
        metavar="TRAJ.tum",
        help="true trajectory (default: truth.tum beside LOG)",
    )
    low, high = setting_range("gate_false_alarm_prob")
    parser.add_argument(
        "--pfa",
        type=options.numbers(low, high),
        default=",".join(f"{p:g}" for p in DEFAULT_PROBABILITIES),
        metavar="P,P,...",
        help=f"false-alarm probabilities per frame to try ({low:g}..{high:g})",
    )
    parser.add_argument("--method", choices=["ekf", "lsq"], default="ekf")
    parser.add_argument("--csv", metavar="FILE", help="also write the table as CSV")


def _faulty_mask_fn(log: Path):
    meta_path = log.parent / "simulation.json"
    if not meta_path.exists():
        return None
    text = read_text(meta_path)
    try:
        faults = [
            (int(f["sensor"]), float(f["t_start_s"]), float(f["t_end_s"]))
            for f in json.loads(text)["faults"]
            if f["kind"] != "resolution_step"
        ]
    except (ValueError, TypeError, KeyError, AttributeError) as err:
        raise InputError(meta_path, f"not a simulation.json's faults ({type(err).__name__})",
                         field="faults") from None  # fmt: skip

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
    probabilities = sorted(args.pfa)
    truth_path = Path(args.truth) if args.truth else log.parent / "truth.tum"
    check_outputs(
        [("--csv", args.csv)],
        [("LOG", log), ("--params", args.params), ("--truth", truth_path),
         ("simulation.json beside LOG", log.parent / "simulation.json")],
    )
    truth = read_tum(truth_path) if truth_path.exists() else None
    rows = []
    with bar("tune-gate", total=len(probabilities), unit="setting") as progress:
        for p in probabilities:
            rows.append(score(log, params, Method(args.method), p, truth))
            progress.update()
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

"""``trimouse tune-gate LOG... --params P``: choose the parity gate's false-alarm probability.

Sweeps the probabilities over the logs and prints, for each (summed over the logs): the
alarm rate per moving frame, isolations per sensor, coasting frames, and, where the logs
are labelled, the detection rate on faulty frames, the isolation accuracy (the right
sensor named), the false-alarm rate on fault-free frames, and, where the truth is known,
the ATE and the mean end error; then the thesis's distance rule on the same logs at each
``--mm`` limit (the thesis chose 0.5 mm), and the recommended probability with the rule
that chose it.

Truth is known when ``--truth TRAJ.tum`` is given (one log) or a ``truth.tum`` stands
beside each log; fault intervals come from a ``simulation.json`` beside the log (written
by ``trimouse simulate``). The replays are shared between probabilities where that is
exact, and forked where their decisions part (:mod:`trimouse.gate_sweep`); the
``replayed`` column says on how many logs a probability needed an estimator of its own.
The logs are spread over the cores (``--jobs``) or a Dask cluster (``--scheduler``).

On fault-free data the alarm rate should match the probability asked for (the statistic
is chi-squared with 3 degrees of freedom); a rate far above it says the noise model is too
optimistic for this floor (raise ``proportional_noise``-like settings) or timing is off.
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

from trimouse import options
from trimouse.estimator.atomic import atomic_write
from trimouse.estimator.config import setting_range
from trimouse.estimator.method_types import Gate
from trimouse.estimator.params_toml import load_params
from trimouse.estimator.thesis import DISTANCE_TOLERANCE_MM
from trimouse.gate_labels import ReplayJob
from trimouse.gate_recommendation import recommend
from trimouse.gate_scores import COUNTS, Score
from trimouse.gate_sweep import distance_gate, sweep
from trimouse.output import check_outputs
from trimouse.work_pool import SchedulerError, open_pool

NAME = "tune-gate"
HELP = "sweep the parity gate's false-alarm probability over labelled logs and score each"
DEFAULT_PROBABILITIES = (1e-6, 1e-5, 1e-4, 1e-3, 1e-2)
DEFAULT_DISTANCES_MM = (0.25, 0.5, 1.0, 2.0)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("logs", nargs="+", metavar="LOG", help="reports CSVs or recordings")
    parser.add_argument("--params", required=True, metavar="P.toml")
    parser.add_argument(
        "--truth",
        type=options.existing_file,
        metavar="TRAJ.tum",
        help="true trajectory of a single LOG (default: truth.tum beside each LOG)",
    )
    low, high = setting_range("gate_false_alarm_prob")
    parser.add_argument(
        "--pfa",
        type=options.numbers(low, high),
        default=",".join(f"{p:g}" for p in DEFAULT_PROBABILITIES),
        metavar="P,P,...",
        help=f"false-alarm probabilities per frame to try ({low:g}..{high:g})",
    )
    low_mm, high_mm = setting_range("distance_gate_mm")
    parser.add_argument(
        "--mm",
        type=options.numbers(low_mm, high_mm, "mm", most=8),
        default=",".join(f"{mm:g}" for mm in DEFAULT_DISTANCES_MM),
        metavar="MM,MM,...",
        help="limits of the thesis's distance rule to score beside the parity gate, mm "
             f"per frame (default {','.join(f'{mm:g}' for mm in DEFAULT_DISTANCES_MM)}; "
             "the thesis chose 0.5)",
    )  # fmt: skip
    parser.add_argument("--method", choices=["ekf", "lsq"], default="ekf")
    parser.add_argument("--csv", metavar="FILE", help="also write the table as CSV")
    parser.add_argument("--plot", type=options.one_line_text(), metavar="PREFIX",
                        help="write the ROC curve and the error against the probability: "
                             "PREFIX_roc.png/.svg, PREFIX_error.png/.svg")  # fmt: skip
    choose = parser.add_argument_group("recommendation")
    choose.add_argument("--min-detection", type=options.number(0.0, 1.0), default=0.99,
                        metavar="FRACTION",
                        help="detection rate on faulty frames to keep (default 0.99)")
    choose.add_argument("--fa-margin", type=options.number(1.0, 1000.0), default=1.5,
                        metavar="X",
                        help="false-alarm rate allowed, in times the probability "
                             "(default 1.5)")
    choose.add_argument("--guard-s", type=options.number(0.0, 10.0, "s"), default=0.02,
                        metavar="S",
                        help="frames this long after a labelled fault count neither as "
                             "faulty nor as fault-free (default 0.02)")  # fmt: skip
    where = parser.add_argument_group("where the replays run")
    where.add_argument("--jobs", type=options.integer(1, 1024), metavar="N",
                       help="processes (default: the cores)")
    where.add_argument("--scheduler", type=options.one_line_text(), metavar="ADDRESS",
                       help="a Dask scheduler (tcp://host:8786) to run the replays on "
                            "(pip install 'trimouse[dask]'); the logs and parameters "
                            "must be at the same paths on its workers")  # fmt: skip


def _refuse(message: str) -> int:
    print(f"trimouse tune-gate: {message}", file=sys.stderr)
    return 2


def run(args: argparse.Namespace) -> int:
    logs = [Path(log) for log in args.logs]
    for log in logs:
        if not log.is_file():
            return _refuse(f"{log}: no such file")
    if args.truth and len(logs) > 1:
        return _refuse("--truth: one trajectory for several logs (put a truth.tum beside each)")
    outputs = [("--csv", args.csv)]
    if args.plot:
        outputs += [("--plot", f"{args.plot}_{kind}.{ext}")
                    for kind in ("roc", "error") for ext in ("png", "svg")]  # fmt: skip
    inputs = [("LOG", log) for log in logs] + [("--params", args.params)]
    if args.truth:
        inputs.append(("--truth", args.truth))
    check_outputs(outputs, inputs)
    # refused here, once, rather than in every worker; its own probability: the distance rule's
    own_pfa = load_params(args.params).estimator.gate_false_alarm_prob
    params = str(Path(args.params).resolve())
    jobs = []
    for log in logs:
        truth = Path(args.truth) if args.truth else log.parent / "truth.tum"
        jobs.append(ReplayJob(str(log.resolve()), params, args.method, Gate.PARITY.value, own_pfa,
                              str(truth.resolve()) if truth.exists() else None,
                              args.guard_s))  # fmt: skip
    try:
        with open_pool(args.jobs, args.scheduler) as pool:
            result = sweep(jobs, args.pfa, pool)
            distance = distance_gate(jobs, args.mm, pool)
    except SchedulerError as err:
        return _refuse(f"--scheduler: {err}")
    rows = result.rows
    best, reason = recommend(rows, args.fa_margin, args.min_detection)
    labelled = any(r.counts["fault_frames"] or r.counts["clean_frames"] for r in rows)
    has_truth = any(r.has_truth for r in rows)
    _print_table(rows, distance, labelled, has_truth, len(jobs))
    print(f"replays: {result.replays} estimators for {len(rows) * len(jobs)} (probabilities x "
          f"logs), each forked from another where their decisions part, the others exact "
          f"from one of them: {result.frames_stepped / max(result.frames, 1):.2f}x the "
          f"frames of one replay; {len(jobs) * len(distance)} for the distance rule")  # fmt: skip
    for p, where in sorted(result.disagreements.items()):
        first = ", ".join(f"{log} at moving frame {frame}" for log, frame in where)
        print(f"  {p:g}: re-run from where its decisions part from the shared replay's ({first})")
    print(f"recommended: gate_false_alarm_prob = {best.pfa:g}: {reason}")
    if args.csv:
        _write_csv(args.csv, rows, has_truth)
    if args.plot:
        from trimouse.gate_sweep_plot import plot_sweep

        plot_sweep(args.plot, rows, distance, best)
    return 0


def _line(label: str, r: Score, labelled: bool, has_truth: bool, n_logs: int) -> str:
    line = (
        f"{label:>8} {r.rate('alarms', 'moving'):10.2e} "
        f"{'/'.join(map(str, r.isolated)):>16} {r.counts['coast']:6d}"
    )
    if labelled:
        line += f" {r.detection:9.3f} {r.isolation:7.3f} {r.false_alarm:11.2e}"
    if has_truth:
        line += f" {r.ate_mm:8.2f} {r.end_error_mm:8.2f}"
    return line + f" {r.replayed_logs:>4d}/{n_logs}"


def _print_table(rows: list[Score], distance: list[tuple[float, Score]], labelled: bool,
                 has_truth: bool, n_logs: int) -> None:  # fmt: skip
    header = f"{'pfa':>8} {'alarm rate':>10} {'isolated 1/2/3':>16} {'coast':>6}"
    if labelled:
        header += f" {'detected':>9} {'named':>7} {'false alarm':>11}"
    if has_truth:
        header += f" {'ATE mm':>8} {'end mm':>8}"
    print(header + "  replayed")
    for r in rows:
        print(_line(f"{r.pfa:8.0e}", r, labelled, has_truth, n_logs))
    for mm, r in distance:
        note = ", its limit" if mm == DISTANCE_TOLERANCE_MM else ""
        print(_line(f"±{mm:g} mm", r, labelled, has_truth, n_logs) + f"  (the thesis's rule{note})")


def _write_csv(path: str, rows: list[Score], has_truth: bool) -> None:
    """One row per probability (the distance rule is on the table and the plot only)."""
    keys = ["pfa", *COUNTS] + (["ate_mm", "end_error_mm"] if has_truth else [])
    extra = ["isolated_1", "isolated_2", "isolated_3", "replayed_logs"]
    with atomic_write(path) as handle:
        handle.write(",".join(keys + extra) + "\n")
        for r in rows:
            cells = [str(r.pfa)] + [str(r.counts[k]) for k in COUNTS]
            if has_truth:
                cells += ["" if math.isnan(v) else repr(v) for v in (r.ate_mm, r.end_error_mm)]
            cells += [str(n) for n in r.isolated] + [str(r.replayed_logs)]
            handle.write(",".join(cells) + "\n")

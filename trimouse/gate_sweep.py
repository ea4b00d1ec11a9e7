"""The parity gate's false-alarm probability swept over labelled logs, with as few
replays as the exact answer allows.

A frame's parity statistic depends on the estimate before it, so on the gate's earlier
decisions, but not on the threshold itself: two probabilities give the same replay up to
the first frame whose statistic falls between their two thresholds. So one replay (the
reference, at the smallest probability: the highest threshold) records every tested
frame's statistic, and every probability whose accept/alarm decision agrees with it on
every frame has exactly that replay's results. The probabilities are taken smallest first;
one that disagrees with every replay so far is replayed whole (exact only from the first
frame where it disagrees: the estimate is not checkpointed), and its replay is then a
reference for the larger ones. A log is read and framed once, and each of its replays
steps a fresh estimator through those frames. Only the pass/alarm test depends on the
probability: what an alarm does (isolate a sensor or coast) depends on
``gate_isolation_prob``, not swept.

Scores per frame (a moving frame: one the gate tested or screened): an alarm is an
isolation or a coast; a frame is faulty when it overlaps a fault interval of the
``simulation.json`` beside the log (its resolution steps excepted: not a gate fault), in
the guard when it overlaps the ``guard_s`` after one, else fault-free.
Pose error against ``truth.tum`` beside the log (or the truth given for a single log).
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from trimouse.devices.columnar_framer import ColumnarFramer
from trimouse.devices.report_files import open_reports
from trimouse.devices.source_columns import frame_batches
from trimouse.devices.tum import read_tum
from trimouse.estimator.chi2 import chi2_upper_quantile
from trimouse.estimator.errors import InputError, read_text
from trimouse.estimator.methods import Decision, Gate, Method, make_estimator
from trimouse.estimator.params import RobotParams
from trimouse.estimator.params_toml import load_params
from trimouse.estimator.records import FrameBatch
from trimouse.estimator.step_batch import DECISION_CODE, run_batch
from trimouse.work_pool import Pool

COUNTS = ("moving", "alarms", "coast", "fault_frames", "detected", "named", "clean_frames",
          "false_alarms", "guard_frames")  # fmt: skip
AFTER_FAULT = 0  # fault_labels' answer for a frame in the guard after a fault
CLEAN = -1  # fault_labels' answer for a fault-free frame


@dataclass(frozen=True)
class ReplayJob:
    """One replay of one log with one gate setting (picklable: runs in a worker)."""

    log: str
    params: str
    method: str
    gate: str
    pfa: float
    truth: str | None
    guard_s: float = 0.0


@dataclass
class Score:
    """What one setting gave on one log, or summed over logs."""

    pfa: float
    counts: dict[str, int] = field(default_factory=lambda: dict.fromkeys(COUNTS, 0))
    isolated: list[int] = field(default_factory=lambda: [0, 0, 0])
    squared_error_mm2: float = 0.0  # sum over the poses
    poses: int = 0
    end_errors_mm: list[float] = field(default_factory=list)
    replayed_logs: int = 0  # logs this setting was replayed on (the others: exact from another)
    has_truth: bool = False

    def add(self, other: Score) -> None:
        for key in COUNTS:
            self.counts[key] += other.counts[key]
        self.isolated = [a + b for a, b in zip(self.isolated, other.isolated, strict=True)]
        self.squared_error_mm2 += other.squared_error_mm2
        self.poses += other.poses
        self.end_errors_mm += other.end_errors_mm
        self.replayed_logs += other.replayed_logs
        self.has_truth = self.has_truth or other.has_truth

    def rate(self, numerator: str, denominator: str) -> float:
        d = self.counts[denominator]
        return self.counts[numerator] / d if d else math.nan

    @property
    def detection(self) -> float:
        return self.rate("detected", "fault_frames")

    @property
    def false_alarm(self) -> float:
        """Alarms per fault-free moving frame (per moving frame when nothing is labelled)."""
        if self.counts["fault_frames"] or self.counts["clean_frames"]:
            return self.rate("false_alarms", "clean_frames")
        return self.rate("alarms", "moving")

    @property
    def isolation(self) -> float:
        return self.rate("named", "detected")

    @property
    def ate_mm(self) -> float:
        return math.sqrt(self.squared_error_mm2 / self.poses) if self.poses else math.nan

    @property
    def end_error_mm(self) -> float:
        return float(np.mean(self.end_errors_mm)) if self.end_errors_mm else math.nan


@dataclass
class Replay:
    """One replay's score and, per tested frame, the statistic and threshold it met."""

    job: ReplayJob
    score: Score
    statistic: np.ndarray
    threshold: np.ndarray


FrameLabels = Callable[[np.ndarray, np.ndarray], np.ndarray]


def fault_labels(log: Path, guard_s: float = 0.0) -> FrameLabels | None:
    """The sensor at fault over each frame (t0, t1) s per the ``simulation.json`` beside
    ``log`` (None when there is none): its number, ``AFTER_FAULT`` within ``guard_s``
    after a fault's end, -1 when fault-free. The guard: the frame that ends a burst may
    hold a faulty report the interval's end falls after (reports at 1 kHz, frames of
    8 ms), and the estimate the fault moved is not yet back; neither is a false alarm."""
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

    def faulty(t0: np.ndarray, t1: np.ndarray) -> np.ndarray:
        out = np.full(len(t0), CLEAN, dtype=np.int64)
        for _, _, b in faults:  # the guard first: a fault's own frames overwrite it
            out[(b < t1) & (t0 < b + guard_s)] = AFTER_FAULT
        for sensor, a, b in reversed(faults):  # the first listed fault wins, as it names
            out[(a < t1) & (t0 < b)] = sensor
        return out

    return faulty


def read_frames(log: str | Path, params: RobotParams) -> list[FrameBatch]:
    """The log's frames, chunk by chunk as a replay frames them (read once per log and
    stepped through by every setting's estimator)."""
    config = params.estimator
    source = open_reports(log)
    from_source = getattr(source, "report_interval_s", (None, None, None))
    framer = ColumnarFramer(
        config.frame_period_s, [config.report_interval_s or s or None for s in from_source]
    )
    with source:
        return list(frame_batches(source, config.frame_period_s, framer=framer))


def replay_frames(job: ReplayJob, frames: list[FrameBatch], params: RobotParams) -> Replay:
    """Step a fresh estimator with the job's setting through ``frames`` and score it."""
    log = Path(job.log)
    tuned = replace(params, estimator=replace(params.estimator, gate_false_alarm_prob=job.pfa))
    truth = read_tum(job.truth) if job.truth is not None else None
    score = Score(job.pfa, replayed_logs=1, has_truth=truth is not None)
    estimator = None
    columns: list[tuple[np.ndarray, ...]] = []
    for batch in frames:
        if estimator is None:
            estimator = make_estimator(Method(job.method), tuned, gate=Gate(job.gate),
                                       start_time_s=float(batch.t_start_s[0]))  # fmt: skip
        steps = run_batch(estimator, batch)
        columns.append((steps.t_s, steps.pose[:, 0], steps.pose[:, 1], steps.statistic,
                        steps.threshold, steps.decision, steps.sensor))  # fmt: skip
    if not columns:
        return Replay(job, score, np.zeros(0), np.zeros(0))
    t, x_mm, y_mm, statistic, threshold, decision, sensor = (
        np.concatenate(c) for c in zip(*columns, strict=True)
    )
    moving = decision != DECISION_CODE[Decision.IDLE]
    isolate = decision == DECISION_CODE[Decision.ISOLATE]
    alarm = isolate | (decision == DECISION_CODE[Decision.COAST])
    counts = score.counts
    counts["moving"] = int(moving.sum())
    counts["alarms"] = int(alarm.sum())
    counts["coast"] = int((decision == DECISION_CODE[Decision.COAST]).sum())
    score.isolated = [int((isolate & (sensor == j)).sum()) for j in (1, 2, 3)]
    faulty = fault_labels(log, job.guard_s)
    if faulty is not None:
        bad = faulty(t - tuned.estimator.frame_period_s, t)
        clean, guard = moving & (bad == CLEAN), moving & (bad == AFTER_FAULT)
        fault = moving & (bad > 0)
        counts["clean_frames"] = int(clean.sum())
        counts["false_alarms"] = int((clean & alarm).sum())
        counts["guard_frames"] = int(guard.sum())
        counts["fault_frames"] = int(fault.sum())
        counts["detected"] = int((fault & alarm).sum())
        counts["named"] = int((fault & alarm & (sensor == bad)).sum())
    if truth is not None:
        err = np.hypot(x_mm - np.interp(t, truth[:, 0], truth[:, 1]),
                       y_mm - np.interp(t, truth[:, 0], truth[:, 2]))  # fmt: skip
        score.squared_error_mm2 = float(np.sum(err**2))
        score.poses = len(err)
        score.end_errors_mm = [float(err[-1])]
    return Replay(job, score, statistic[moving], threshold[moving])


def replay(job: ReplayJob) -> Replay:
    """Replay ``job.log`` with the job's setting and score it (a worker's job)."""
    params = load_params(job.params)
    return replay_frames(job, read_frames(job.log, params), params)


def first_disagreement(run: Replay, pfa: float) -> int | None:
    """The first tested frame (0-based) of ``run`` where a gate at ``pfa`` decides
    otherwise (pass against alarm), or None: then ``pfa``'s replay is ``run`` exactly.
    A frame's threshold is the chi-squared quantile of 3 degrees of freedom (three
    sensors) or 1 (two); which one is read from the threshold the frame met."""
    thr = run.threshold
    tested = np.isfinite(thr) & np.isfinite(run.statistic)
    three = np.isclose(thr, chi2_upper_quantile(3, run.job.pfa), rtol=1e-12, atol=0.0)
    one = np.isclose(thr, chi2_upper_quantile(1, run.job.pfa), rtol=1e-12, atol=0.0)
    if np.any(tested & ~three & ~one):
        raise ValueError(f"{run.job.log}: a threshold of no known test")
    own = np.where(three, chi2_upper_quantile(3, pfa), chi2_upper_quantile(1, pfa))
    differs = tested & ((run.statistic > thr) != (run.statistic > own))
    hits = np.flatnonzero(differs)
    return int(hits[0]) if hits.size else None


@dataclass
class LogSweep:
    """One log's scores per probability, its replays, and where a probability was re-run
    (the first tested frame where it disagrees with every earlier replay)."""

    scores: dict[float, Score]
    replays: int
    disagreements: dict[float, int]


def sweep_log(job: ReplayJob, probabilities: Sequence[float]) -> LogSweep:
    """Every probability on one log: the frames read once, a replay at the smallest
    probability, then, smallest first, each probability that disagrees with every replay
    so far replayed (and a reference for the larger ones in turn)."""
    params = load_params(job.params)
    frames = read_frames(job.log, params)
    runs: list[Replay] = []
    scores: dict[float, Score] = {}
    disagreements: dict[float, int] = {}
    for p in sorted(probabilities):
        first = None
        for run in runs:
            frame = first_disagreement(run, p)
            if frame is None:
                scores[p] = replace(run.score, pfa=p, replayed_logs=0)
                break
            first = frame if first is None else max(first, frame)
        else:
            if first is not None:
                disagreements[p] = first
            runs.append(replay_frames(replace(job, pfa=p), frames, params))
            scores[p] = runs[-1].score
    return LogSweep(scores, len(runs), disagreements)


def _sweep_job(job_and_probabilities: tuple[ReplayJob, tuple[float, ...]]) -> LogSweep:
    return sweep_log(*job_and_probabilities)


@dataclass
class Sweep:
    """The sweep's scores summed over the logs, in the probabilities' order."""

    rows: list[Score]
    replays: int  # parity replays run, over all logs and settings
    disagreements: dict[float, list[tuple[str, int]]]  # pfa: (log, first frame) re-run


def sweep(jobs: Sequence[ReplayJob], probabilities: Sequence[float], pool: Pool,
          desc: str = "tune-gate") -> Sweep:  # fmt: skip
    """Score every probability on every log of ``jobs`` (their ``pfa`` unused), one job
    per log on ``pool``."""
    probabilities = tuple(sorted(probabilities))
    per_log = pool.map(_sweep_job, [(job, probabilities) for job in jobs], desc=desc,
                       unit="log")  # fmt: skip
    rows = []
    for p in probabilities:
        total = Score(p)
        for found in per_log:
            total.add(found.scores[p])
        rows.append(total)
    disagreements: dict[float, list[tuple[str, int]]] = {}
    for job, found in zip(jobs, per_log, strict=True):
        for p, frame in found.disagreements.items():
            disagreements.setdefault(p, []).append((job.log, frame))
    return Sweep(rows, sum(f.replays for f in per_log), disagreements)


def distance_gate(jobs: Sequence[ReplayJob], pool: Pool, desc: str = "tune-gate") -> Score:
    """The thesis's +-0.5 mm distance rule in place of the parity gate, summed over logs."""
    results = pool.map(replay, [replace(job, gate=Gate.DISTANCE.value) for job in jobs],
                       desc=f"{desc} (distance gate)", unit="log")  # fmt: skip
    total = Score(math.nan)
    for result in results:
        total.add(result.score)
    return total


def recommend(rows: Sequence[Score], margin: float, min_detection: float
              ) -> tuple[Score, str]:  # fmt: skip
    """The recommended setting and why. The rule: the largest probability whose
    false-alarm rate on fault-free frames is at most ``margin`` times the probability (the
    chi-squared model holds there) and whose detection rate is at least
    ``min_detection``; else the calibrated one that detects most; else, when none is
    calibrated, the one with the fewest false alarms."""
    calibrated = [r for r in rows if not (r.false_alarm > margin * r.pfa)]
    labelled = any(r.counts["fault_frames"] for r in rows)
    if calibrated and labelled:
        detecting = [r for r in calibrated if r.detection >= min_detection]
        if detecting:
            best = max(detecting, key=lambda r: r.pfa)
            return best, (
                f"the largest probability whose false-alarm rate ({best.false_alarm:.2e}) "
                f"is within {margin:g}x its target while detection ({best.detection:.3f}) "
                f"stays >= {min_detection:g}"
            )
        best = max(calibrated, key=lambda r: (r.detection, -r.pfa))
        return best, (
            f"no setting detects >= {min_detection:g} of the faulty frames within its "
            f"false-alarm target; this one detects most ({best.detection:.3f}) with a "
            f"false-alarm rate ({best.false_alarm:.2e}) within {margin:g}x its target"
        )
    if calibrated:
        best = max(calibrated, key=lambda r: r.pfa)
        return best, (
            f"no fault labels: the largest probability whose alarm rate "
            f"({best.false_alarm:.2e}) is within {margin:g}x its target"
        )
    best = min(rows, key=lambda r: (r.false_alarm, r.pfa))
    return best, (
        f"no setting's false-alarm rate is within {margin:g}x its target (the noise model "
        f"is too optimistic for these logs); this one has the fewest ({best.false_alarm:.2e})"
    )

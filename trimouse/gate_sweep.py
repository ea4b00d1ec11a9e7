"""The parity gate's false-alarm probability swept over labelled logs, every probability's
results exactly those of its own replay, for a fraction of their cost.

A frame's parity statistic depends on the estimate before it, so on the gate's earlier
decisions, but not on the threshold itself: two probabilities give the same replay up to
the first frame whose statistic falls between their two thresholds. So a log is read and
framed once, and all its probabilities start as one branch: one estimator (at the
branch's smallest probability) stepped through the frames chunk by chunk. After each
chunk, every other probability of the branch has its pass/alarm decisions checked against
the statistics and thresholds the estimator met; those that decide otherwise at a frame
leave the branch there: a copy of the branch's estimator as it stood just before that
frame (the chunk's start copy stepped through the frames before it) goes on at their
probability, as a branch of their own, which may split in turn. Probabilities that agree
on every frame stay in one branch and share its results exactly; a branch is never split
again once it holds one probability. Only the pass/alarm test depends on the probability:
what an alarm does (isolate a sensor or coast) depends on ``gate_isolation_prob``, not
swept.

Scores per frame (a moving frame: one the gate tested or screened): an alarm is an
isolation or a coast; a frame is faulty when it overlaps a fault interval of the
``simulation.json`` beside the log (its resolution steps excepted: not a gate fault), in
the guard when it overlaps the ``guard_s`` after one, else fault-free.
Pose error against ``truth.tum`` beside the log (or the truth given for a single log).
"""

from __future__ import annotations

import copy
import functools
import json
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, fields, is_dataclass, replace
from pathlib import Path

import numpy as np

from trimouse.devices.columnar_framer import ColumnarFramer
from trimouse.devices.source import open_reports
from trimouse.devices.source_columns import frame_batches
from trimouse.devices.tum import read_tum
from trimouse.estimator._ekf_batch_kernel import CF_THR3
from trimouse.estimator._ekf_kernels import C_THR3
from trimouse.estimator._lsq_kernel import N_THR3
from trimouse.estimator.chi2 import chi2_upper_quantile
from trimouse.estimator.errors import InputError, read_text
from trimouse.estimator.factory import make_estimator
from trimouse.estimator.gate import ParityGate
from trimouse.estimator.method_types import Decision, FrameEstimator, Gate, Method
from trimouse.estimator.params import RobotParams
from trimouse.estimator.params_toml import load_params
from trimouse.estimator.records import FrameBatch
from trimouse.estimator.step_batch import DECISION_CODE, StepBatch, run_batch
from trimouse.work_pool import Pool

COUNTS = ("moving", "alarms", "coast", "fault_frames", "detected", "named", "clean_frames",
          "false_alarms", "guard_frames")  # fmt: skip
AFTER_FAULT = 0  # fault_labels' answer for a frame in the guard after a fault
CLEAN = -1  # fault_labels' answer for a fault-free frame
CHUNK_FRAMES = 256  # frames a branch steps between checks (1 s at 4 ms, 2 s at 8 ms)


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
    replayed_logs: int = 0  # logs this setting had an estimator of its own on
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


@dataclass(frozen=True)
class LabelledLog:
    """A log read once: its frames, parameters, fault labels and truth."""

    job: ReplayJob
    params: RobotParams
    frames: list[FrameBatch]
    labels: FrameLabels | None
    truth: np.ndarray | None

    @classmethod
    def read(cls, job: ReplayJob) -> LabelledLog:
        params = load_params(job.params)
        truth = read_tum(job.truth) if job.truth is not None else None
        return cls(job, params, read_frames(job.log, params),
                   fault_labels(Path(job.log), job.guard_s), truth)  # fmt: skip

    def estimator(self, pfa: float, start_time_s: float) -> FrameEstimator:
        """A fresh estimator of the job's method and gate at false-alarm probability ``pfa``."""
        config = replace(self.params.estimator, gate_false_alarm_prob=pfa)
        return make_estimator(Method(self.job.method), replace(self.params, estimator=config),
                              gate=Gate(self.job.gate), start_time_s=start_time_s)  # fmt: skip


@dataclass(frozen=True)
class Rows:
    """What a run of frames gave, the columns the scores need."""

    t_s: np.ndarray
    x_mm: np.ndarray
    y_mm: np.ndarray
    statistic: np.ndarray
    threshold: np.ndarray
    decision: np.ndarray
    sensor: np.ndarray

    @classmethod
    def of(cls, steps: StepBatch) -> Rows:
        return cls(steps.t_s, steps.pose[:, 0], steps.pose[:, 1], steps.statistic,
                   steps.threshold, steps.decision, steps.sensor)  # fmt: skip

    def __getitem__(self, rows: slice) -> Rows:
        return Rows(*(getattr(self, f.name)[rows] for f in fields(self)))

    @property
    def moving(self) -> np.ndarray:
        return self.decision != DECISION_CODE[Decision.IDLE]


def score(log: LabelledLog, pfa: float, pieces: Sequence[Rows]) -> Score:
    """The score of one run over ``log``'s frames, ``pieces`` its rows in order."""
    score = Score(pfa, has_truth=log.truth is not None)
    if not pieces:
        return score
    t, x_mm, y_mm, decision, sensor = (
        np.concatenate([getattr(p, name) for p in pieces])
        for name in ("t_s", "x_mm", "y_mm", "decision", "sensor")
    )
    moving = decision != DECISION_CODE[Decision.IDLE]
    isolate = decision == DECISION_CODE[Decision.ISOLATE]
    alarm = isolate | (decision == DECISION_CODE[Decision.COAST])
    counts = score.counts
    counts["moving"] = int(moving.sum())
    counts["alarms"] = int(alarm.sum())
    counts["coast"] = int((decision == DECISION_CODE[Decision.COAST]).sum())
    score.isolated = [int((isolate & (sensor == j)).sum()) for j in (1, 2, 3)]
    if log.labels is not None:
        bad = log.labels(t - log.params.estimator.frame_period_s, t)
        clean, guard = moving & (bad == CLEAN), moving & (bad == AFTER_FAULT)
        fault = moving & (bad > 0)
        counts["clean_frames"] = int(clean.sum())
        counts["false_alarms"] = int((clean & alarm).sum())
        counts["guard_frames"] = int(guard.sum())
        counts["fault_frames"] = int(fault.sum())
        counts["detected"] = int((fault & alarm).sum())
        counts["named"] = int((fault & alarm & (sensor == bad)).sum())
    if log.truth is not None:
        truth = log.truth
        err = np.hypot(x_mm - np.interp(t, truth[:, 0], truth[:, 1]),
                       y_mm - np.interp(t, truth[:, 0], truth[:, 2]))  # fmt: skip
        score.squared_error_mm2 = float(np.sum(err**2))
        score.poses = len(err)
        score.end_errors_mm = [float(err[-1])]
    return score


def replay(job: ReplayJob) -> Score:
    """Replay ``job.log`` with the job's setting, a fresh estimator through all of its
    frames, and score it (a worker's job; what the sweep gives at ``job.pfa``)."""
    log = LabelledLog.read(job)
    pieces: list[Rows] = []
    estimator = None
    for batch in log.frames:
        if estimator is None:
            estimator = log.estimator(job.pfa, float(batch.t_start_s[0]))
        pieces.append(Rows.of(run_batch(estimator, batch)))
    return replace(score(log, job.pfa, pieces), replayed_logs=1)


def frame_rows(frames: FrameBatch, rows: slice) -> FrameBatch:
    """Frames ``rows`` of ``frames`` (views)."""
    return FrameBatch(*(getattr(frames, f.name)[rows] for f in fields(frames)))


def copy_estimator(estimator: FrameEstimator) -> FrameEstimator:
    """An independent copy of ``estimator``, state and all (``copy.deepcopy``), sharing
    what never changes: its frozen dataclasses (the parameters) and read-only arrays (a
    writable copy of those would also be another type to the compiled kernels, a second
    compilation)."""
    memo: dict[int, object] = {}
    _share_immutable(estimator, memo, depth=3)
    return copy.deepcopy(estimator, memo)


def _share_immutable(value: object, memo: dict[int, object], depth: int) -> None:
    if isinstance(value, np.ndarray):
        if not value.flags.writeable:
            memo[id(value)] = value
        return
    if is_dataclass(value) and not isinstance(value, type) and value.__dataclass_params__.frozen:
        memo[id(value)] = value
        return
    if depth == 0:
        return
    if isinstance(value, tuple | list):
        items: Sequence[object] = value
    elif hasattr(value, "__dict__") and not isinstance(value, type):
        items = list(vars(value).values())
    else:
        return
    for item in items:
        _share_immutable(item, memo, depth - 1)


def set_false_alarm_prob(estimator: FrameEstimator, pfa: float) -> None:
    """Make ``estimator`` (the EKF or lsq, with the parity gate) test at false-alarm
    probability ``pfa`` from its next frame on, its state untouched: every value the
    probability sets at construction (``ParityGate.__init__``, the kernels' constants)
    as a fresh estimator at ``pfa`` has them (``tests/test_gate_sweep.py`` compares the
    two attribute by attribute)."""
    gate = getattr(estimator, "_gate", None)
    if type(gate) is not ParityGate:
        raise TypeError(f"{type(estimator).__name__}: no parity gate to set")
    gate.threshold3 = chi2_upper_quantile(3, pfa)
    gate.threshold1_detect = chi2_upper_quantile(1, pfa)
    config = getattr(estimator, "config", None)
    if config is not None:
        estimator.config = replace(config, gate_false_alarm_prob=pfa)  # type: ignore[attr-defined]
        estimator.params = replace(estimator.params, estimator=estimator.config)  # type: ignore[attr-defined]
    kernel_config = getattr(estimator, "_kcfg", None)  # the EKF's (its _k_args hold it too)
    if kernel_config is not None:
        kernel_config[C_THR3] = gate.threshold3
        kept = getattr(estimator, "_batch_constants", None)  # built at its first batch
        if kept is not None:
            kept[0][CF_THR3] = gate.threshold3
    kernel_args = getattr(estimator, "_kernel_args", None)  # lsq's
    if kernel_args is not None:
        kernel_args[1][N_THR3] = gate.threshold3


@functools.lru_cache(maxsize=256)
def _quantiles(pfa: float) -> tuple[float, float]:
    """The parity test's thresholds at ``pfa``: three sensors (3 dof) and two (1 dof)."""
    return chi2_upper_quantile(3, pfa), chi2_upper_quantile(1, pfa)


def first_differences(rows: Rows, pfa: float, others: Sequence[float]
                      ) -> dict[int, list[float]]:  # fmt: skip
    """For each probability of ``others`` whose gate would decide otherwise (pass against
    alarm) than ``rows``' gate at ``pfa`` on some frame of them: the first such row,
    probabilities grouped by it. A frame's threshold is the chi-squared quantile of 3
    degrees of freedom (three sensors) or 1 (two); which one is read from the threshold
    the frame met."""
    stat, thr = rows.statistic, rows.threshold
    tested = rows.moving & np.isfinite(thr) & np.isfinite(stat)
    q3, q1 = _quantiles(pfa)
    three = np.isclose(thr, q3, rtol=1e-12, atol=0.0)
    one = np.isclose(thr, q1, rtol=1e-12, atol=0.0)
    if np.any(tested & ~three & ~one):
        raise ValueError("a threshold of no known test")
    alarm = stat > thr
    out: dict[int, list[float]] = {}
    for p in others:
        own3, own1 = _quantiles(p)
        hits = np.flatnonzero(tested & (alarm != (stat > np.where(three, own3, own1))))
        if hits.size:
            out.setdefault(int(hits[0]), []).append(p)
    return out


@dataclass
class Branch:
    """Probabilities whose replays of a log have been one so far: one estimator, at the
    smallest of them (``pfa``), and its rows."""

    pfa: float
    members: list[float]
    estimator: FrameEstimator | None
    pieces: list[Rows] = field(default_factory=list)
    moving: int = 0  # moving frames so far
    forked_at: int | None = None  # the moving frame where it left the branch it was in


@dataclass
class LogSweep:
    """One log's scores per probability, its branches (estimators run), where a
    probability left the branch it was in (moving frame), and the frames stepped by all
    its estimators against the log's frames (the cost, in replays of one setting)."""

    scores: dict[float, Score]
    replays: int
    disagreements: dict[float, int]
    frames_stepped: int
    frames: int


class _LogSweeper:
    def __init__(self, log: LabelledLog, probabilities: Sequence[float]) -> None:
        ordered = sorted(set(probabilities))
        self.log = log
        self.branches = [Branch(ordered[0], ordered, None)]
        self.stepped = 0

    def step(self, estimator: FrameEstimator, frames: FrameBatch) -> Rows:
        self.stepped += len(frames)
        return Rows.of(run_batch(estimator, frames))

    def run(self, chunk_frames: int) -> LogSweep:
        root = self.branches[0]
        total = 0
        for batch in self.log.frames:
            total += len(batch)
            for start in range(0, len(batch), chunk_frames):
                frames = frame_rows(batch, slice(start, start + chunk_frames))
                if root.estimator is None:
                    root.estimator = self.log.estimator(root.pfa, float(frames.t_start_s[0]))
                for branch in list(self.branches):
                    self.advance(branch, frames)
        scores: dict[float, Score] = {}
        for branch in self.branches:
            found = score(self.log, branch.pfa, branch.pieces)
            for p in branch.members:
                scores[p] = replace(found, pfa=p, replayed_logs=int(p == branch.pfa))
        forks = {b.pfa: b.forked_at for b in self.branches if b.forked_at is not None}
        return LogSweep(scores, len(self.branches), forks, self.stepped, total)

    def advance(self, branch: Branch, frames: FrameBatch) -> None:
        """Step ``branch`` through ``frames``; the probabilities that part from it there
        go on as branches of their own, forked where they part."""
        assert branch.estimator is not None
        start = copy_estimator(branch.estimator) if len(branch.members) > 1 else None
        pieces, moving = list(branch.pieces), branch.moving
        rows = self.step(branch.estimator, frames)
        branch.pieces.append(rows)
        branch.moving += int(rows.moving.sum())
        if start is None:
            return
        parting = first_differences(rows, branch.pfa, branch.members[1:])
        done = 0
        for i, at in enumerate(sorted(parting)):
            if at > done:  # the frames before it, as the branch stepped them
                self.step(start, frame_rows(frames, slice(done, at)))
                done = at
            forked = start if i == len(parting) - 1 else copy_estimator(start)
            members = parting[at]
            set_false_alarm_prob(forked, members[0])
            child = Branch(members[0], members, forked, [*pieces, rows[:at]],
                           moving + int(rows[:at].moving.sum()))  # fmt: skip
            child.forked_at = child.moving
            branch.members = [p for p in branch.members if p not in members]
            self.branches.append(child)
            self.advance(child, frame_rows(frames, slice(at, None)))


def sweep_log(job: ReplayJob, probabilities: Sequence[float],
              chunk_frames: int = CHUNK_FRAMES) -> LogSweep:  # fmt: skip
    """Every probability on one log, read once, as branches of one replay
    (module docstring)."""
    return _LogSweeper(LabelledLog.read(job), probabilities).run(chunk_frames)


def _sweep_job(job_and_probabilities: tuple[ReplayJob, tuple[float, ...]]) -> LogSweep:
    return sweep_log(*job_and_probabilities)


@dataclass
class Sweep:
    """The sweep's scores summed over the logs, in the probabilities' order."""

    rows: list[Score]
    replays: int  # estimators run (branches), over all logs
    disagreements: dict[float, list[tuple[str, int]]]  # pfa: (log, moving frame) forked
    frames_stepped: int  # by all the estimators, over all logs
    frames: int  # the logs' frames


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
    stepped = sum(f.frames_stepped for f in per_log)
    return Sweep(rows, sum(f.replays for f in per_log), disagreements, stepped,
                 sum(f.frames for f in per_log))  # fmt: skip


def distance_gate(jobs: Sequence[ReplayJob], pool: Pool, desc: str = "tune-gate") -> Score:
    """The thesis's +-0.5 mm distance rule in place of the parity gate, summed over logs."""
    results = pool.map(replay, [replace(job, gate=Gate.DISTANCE.value) for job in jobs],
                       desc=f"{desc} (distance gate)", unit="log")  # fmt: skip
    total = Score(math.nan)
    for result in results:
        total.add(result)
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

"""The parity gate's scores: what one run of an estimator over a labelled log gave.

Scores per frame (a moving frame: one the gate tested or screened): an alarm is an
isolation or a coast; a frame counts as faulty, in the guard after a fault or fault-free
as the log's labels say (:mod:`trimouse.gate_labels`). Pose error against the log's truth.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field, fields, replace

import numpy as np

from trimouse.estimator.method_types import Decision
from trimouse.estimator.step_batch import DECISION_CODE, StepBatch, run_batch
from trimouse.gate_labels import AFTER_FAULT, CLEAN, LabelledLog, ReplayJob, frame_truth

COUNTS = ("moving", "alarms", "coast", "fault_frames", "detected", "named", "clean_frames",
          "false_alarms", "guard_frames")  # fmt: skip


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
    known = log.at_frames
    if not np.array_equal(known.t_s, t):  # rows of other frames than the log's own
        known = frame_truth(log, t)
    if known.labels is not None:
        bad = known.labels
        clean, guard = moving & (bad == CLEAN), moving & (bad == AFTER_FAULT)
        fault = moving & (bad > 0)
        counts["clean_frames"] = int(clean.sum())
        counts["false_alarms"] = int((clean & alarm).sum())
        counts["guard_frames"] = int(guard.sum())
        counts["fault_frames"] = int(fault.sum())
        counts["detected"] = int((fault & alarm).sum())
        counts["named"] = int((fault & alarm & (sensor == bad)).sum())
    if known.x_mm is not None:
        err = np.hypot(x_mm - known.x_mm, y_mm - known.y_mm)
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

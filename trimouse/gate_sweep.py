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
again once it holds one probability, and then steps the rest of each of the log's batches
in one call (a call costs ~50 us besides its frames). Only the pass/alarm test depends on
the probability: what an alarm does (isolate a sensor or coast) depends on
``gate_isolation_prob``, not swept. A branch's rows are scored as a replay's
(:mod:`trimouse.gate_scores`).
"""

from __future__ import annotations

import functools
import math
from collections.abc import Sequence
from dataclasses import dataclass, field, fields, replace

import numpy as np

from trimouse.estimator.chi2 import chi2_upper_quantile
from trimouse.estimator.method_types import FrameEstimator, Gate
from trimouse.estimator.records import FrameBatch
from trimouse.estimator.step_batch import run_batch
from trimouse.estimator_fork import copy_estimator, set_false_alarm_prob
from trimouse.gate_labels import LabelledLog, ReplayJob
from trimouse.gate_scores import Rows, Score, replay, score
from trimouse.work_pool import Pool

CHUNK_FRAMES = 256  # frames a branch steps between checks (1 s at 4 ms, 2 s at 8 ms)


def frame_rows(frames: FrameBatch, rows: slice) -> FrameBatch:
    """Frames ``rows`` of ``frames`` (views)."""
    return FrameBatch(*(getattr(frames, f.name)[rows] for f in fields(frames)))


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
    three = np.abs(thr - q3) <= 1e-12 * q3  # np.isclose(rtol=1e-12), at a tenth of its cost
    one = np.abs(thr - q1) <= 1e-12 * q1
    if np.any(tested & ~three & ~one):
        raise ValueError("a threshold of no known test")
    alarm = stat > thr
    out: dict[int, list[float]] = {}
    if not others:
        return out
    own = np.array([_quantiles(p) for p in others])  # (members, 2): 3 and 1 dof
    theirs = np.where(three, own[:, :1], own[:, 1:])  # (members, rows)
    differ = tested & (alarm != (stat > theirs))
    first = np.argmax(differ, axis=1)
    for p, row, any_ in zip(others, first, differ.any(axis=1), strict=True):
        if any_:
            out.setdefault(int(row), []).append(p)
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
    through: int = 0  # the frame of the log's current batch it has stepped to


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
            for branch in self.branches:
                branch.through = 0
            for start in range(0, len(batch), chunk_frames):
                end = min(start + chunk_frames, len(batch))
                if root.estimator is None:
                    root.estimator = self.log.estimator(root.pfa, float(batch.t_start_s[start]))
                for branch in list(self.branches):
                    if branch.through < end:
                        self.advance(branch, batch, start, end)
        scores: dict[float, Score] = {}
        for branch in self.branches:
            found = score(self.log, branch.pfa, branch.pieces)
            for p in branch.members:
                scores[p] = replace(found, pfa=p, replayed_logs=int(p == branch.pfa))
        forks = {b.pfa: b.forked_at for b in self.branches if b.forked_at is not None}
        return LogSweep(scores, len(self.branches), forks, self.stepped, total)

    def advance(self, branch: Branch, batch: FrameBatch, lo: int, hi: int) -> None:
        """Step ``branch`` through frames ``lo`` to ``hi`` of ``batch``; the probabilities
        that part from it there go on as branches of their own, forked where they part. A
        branch of one probability, which never parts, steps the batch's rest at once."""
        assert branch.estimator is not None
        if len(branch.members) == 1:
            hi = len(batch)
        frames = frame_rows(batch, slice(lo, hi))
        branch.through = hi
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
            self.advance(child, batch, lo + at, hi)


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


def distance_gate(jobs: Sequence[ReplayJob], limits_mm: Sequence[float], pool: Pool,
                  desc: str = "tune-gate") -> list[tuple[float, Score]]:  # fmt: skip
    """The thesis's distance rule in place of the parity gate at each of ``limits_mm``,
    summed over the logs: one replay per log and limit (a handful of limits, for
    comparison, where shared replays as the probabilities' would save little)."""
    limits = [float(mm) for mm in limits_mm]
    work = [replace(job, gate=Gate.DISTANCE.value, distance_mm=mm)
            for mm in limits for job in jobs]  # fmt: skip
    results = pool.map(replay, work, desc=f"{desc} (distance rule)", unit="log")
    out = []
    for k, mm in enumerate(limits):
        total = Score(math.nan)
        for result in results[k * len(jobs) : (k + 1) * len(jobs)]:
            total.add(result)
        out.append((mm, total))
    return out

"""Labelled logs for tuning the parity gate: a log read and framed once, with its fault
labels and its truth.

A frame is faulty when it overlaps a fault interval of the ``simulation.json`` beside the
log (its resolution steps excepted: not a gate fault), in the guard when it overlaps the
``guard_s`` after one, else fault-free. The truth is ``truth.tum`` beside the log (or the
truth given for a single log).
"""

from __future__ import annotations

import functools
import json
from collections.abc import Callable
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from trimouse.devices.columnar_framer import ColumnarFramer
from trimouse.devices.report_files import open_reports
from trimouse.devices.source_columns import frame_batches
from trimouse.devices.tum import read_tum
from trimouse.estimator.errors import InputError, read_text
from trimouse.estimator.factory import make_estimator
from trimouse.estimator.method_types import FrameEstimator, Gate, Method
from trimouse.estimator.params import RobotParams
from trimouse.estimator.params_toml import load_params
from trimouse.estimator.records import FrameBatch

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
    distance_mm: float | None = None  # the distance rule's limit (None: the parameters')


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

    @functools.cached_property
    def at_frames(self) -> FrameTruth:
        """The labels and the true position at the end of each of the log's frames, made
        once: every setting's run of the log is scored against them."""
        t = np.concatenate([b.t_end_s for b in self.frames]) if self.frames else np.zeros(0)
        return frame_truth(self, t)

    def estimator(self, pfa: float, start_time_s: float) -> FrameEstimator:
        """A fresh estimator of the job's method and gate at false-alarm probability ``pfa``."""
        config = replace(self.params.estimator, gate_false_alarm_prob=pfa)
        if self.job.distance_mm is not None:
            config = replace(config, distance_gate_mm=self.job.distance_mm)
        return make_estimator(Method(self.job.method), replace(self.params, estimator=config),
                              gate=Gate(self.job.gate), start_time_s=start_time_s)  # fmt: skip


@dataclass(frozen=True)
class FrameTruth:
    """At frame ends ``t_s``: the fault label of each frame (None: unlabelled) and the true
    position (None: no truth), mm."""

    t_s: np.ndarray
    labels: np.ndarray | None
    x_mm: np.ndarray | None
    y_mm: np.ndarray | None


def frame_truth(log: LabelledLog, t_s: np.ndarray) -> FrameTruth:
    """:class:`FrameTruth` for frames ending at ``t_s`` of ``log``."""
    labels = None
    if log.labels is not None:
        labels = log.labels(t_s - log.params.estimator.frame_period_s, t_s)
    x = y = None
    if log.truth is not None:
        x = np.interp(t_s, log.truth[:, 0], log.truth[:, 1])
        y = np.interp(t_s, log.truth[:, 0], log.truth[:, 2])
    return FrameTruth(t_s, labels, x, y)

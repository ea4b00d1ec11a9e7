"""Replay: source -> framer -> estimator -> outputs, in chunks (memory flat in log length).

The replay's path is columnar: the source's items as arrays (a reports CSV read by numpy,
devices.reports_csv_columns), framed chunk by chunk (devices.columnar_framer), the
estimator stepping through each chunk of frames in compiled calls (estimator.step_batch),
the outputs written from the columns (devices.tum, trimouse.sidecars). :func:`stream_steps` is the
streaming path the live pipeline runs, frame object by frame object; both give the same
frames and the same steps (tests/test_columnar.py).
"""

from __future__ import annotations

import contextlib
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from trimouse.devices.columnar_framer import ColumnarFramer
from trimouse.devices.framer import Framer
from trimouse.devices.report_files import open_reports
from trimouse.devices.source import ReportSource
from trimouse.devices.source_columns import frame_batches
from trimouse.devices.tum import NonFiniteOutput
from trimouse.estimator.atomic import atomic_write
from trimouse.estimator.errors import InputError
from trimouse.estimator.factory import make_estimator
from trimouse.estimator.method_types import Decision, FrameEstimator, Gate, Method, StepResult
from trimouse.estimator.params import RobotParams
from trimouse.estimator.records import FrameBatch, PoseSample
from trimouse.estimator.step_batch import DECISION_CODE, DECISIONS, StepBatch, run_batch
from trimouse.sidecars import (
    COVARIANCE_HEADER,
    write_covariance_rows,
    write_gate_rows,
    write_tum_rows,
)


def make_framer(params: RobotParams, source: ReportSource) -> Framer:
    """The framer for ``source``. Report intervals: the parameters' ``report_interval_s`` if
    set, else what the source knows of its mice, else measured from the data."""
    return Framer(params.estimator.frame_period_s, _known_intervals(params, source))


def _known_intervals(params: RobotParams, source: ReportSource) -> list[float | None]:
    from_source = getattr(source, "report_interval_s", (None, None, None))
    return [params.estimator.report_interval_s or s or None for s in from_source]


def log_frames(log: str | Path, params: RobotParams) -> FrameBatch:
    """A whole log's frames, as the replay frames them (for an analysis of all of them)."""
    source = open_reports(log)
    framer = ColumnarFramer(params.estimator.frame_period_s, _known_intervals(params, source))
    with source:
        chunks = list(frame_batches(source, params.estimator.frame_period_s, framer=framer))
    return FrameBatch.concatenate(chunks)


@dataclass
class ReplaySummary:
    frames: int = 0
    moving_frames: int = 0
    decisions: dict[str, int] = field(default_factory=dict)
    isolated_by_sensor: list[int] = field(default_factory=lambda: [0, 0, 0])
    final_pose: PoseSample | None = None
    report_intervals_s: tuple[float, ...] = ()
    dropped: list[int] = field(default_factory=lambda: [0, 0, 0])
    # the plausibility screen: frames with a sensor left out, per sensor, and coasted
    implausible_frames: int = 0
    implausible_by_sensor: list[int] = field(default_factory=lambda: [0, 0, 0])
    implausible_coasted: int = 0
    truncated: bool = False  # a recording cut short (no footer): read to its last record


def stream_steps(
    source: ReportSource,
    params: RobotParams,
    method: Method,
    gate: Gate,
    *,
    self_calibration: bool = True,
    summary: ReplaySummary | None = None,
) -> Iterator[StepResult]:
    """The streaming path (the live pipeline's): one StepResult per frame of ``source``."""
    framer = make_framer(params, source)
    estimator = None
    with source:
        for frame in framer.frames(source):
            if estimator is None:
                estimator = make_estimator(
                    method,
                    params,
                    gate=gate,
                    self_calibration=self_calibration,
                    start_time_s=frame.t_start_s,
                )
            step = estimator.update(frame)
            if summary is not None:
                summary.frames += 1
                summary.moving_frames += frame.moving
                if step.gate is not None:
                    key = step.gate.decision.value
                    summary.decisions[key] = summary.decisions.get(key, 0) + 1
                    if step.gate.decision is Decision.ISOLATE and step.gate.sensor:
                        summary.isolated_by_sensor[step.gate.sensor - 1] += 1
                summary.final_pose = step.pose
            yield step
    if summary is not None:
        summary.report_intervals_s = framer.report_intervals_s
        summary.dropped = list(framer.dropped)
        if estimator is not None:
            _summarise_screen(summary, estimator)


def replay_batches(
    source: ReportSource,
    params: RobotParams,
    method: Method,
    gate: Gate,
    *,
    self_calibration: bool = True,
    summary: ReplaySummary | None = None,
) -> Iterator[tuple[FrameBatch, StepBatch]]:
    """The columnar path: (frames, steps) chunk by chunk (the estimator starts at the
    origin at the first frame's start)."""
    config = params.estimator
    framer = ColumnarFramer(config.frame_period_s, _known_intervals(params, source))
    estimator = None
    with source:
        for frames in frame_batches(source, config.frame_period_s, framer=framer):
            if estimator is None:
                estimator = make_estimator(
                    method,
                    params,
                    gate=gate,
                    self_calibration=self_calibration,
                    start_time_s=float(frames.t_start_s[0]),
                )
            steps = run_batch(estimator, frames)
            if summary is not None:
                _summarise(summary, frames, steps)
            yield frames, steps
    if summary is not None:
        summary.report_intervals_s = framer.report_intervals_s
        summary.dropped = list(framer.dropped)
        if estimator is not None:
            _summarise_screen(summary, estimator)


def _summarise_screen(summary: ReplaySummary, estimator: FrameEstimator) -> None:
    screen = estimator.screen
    summary.implausible_frames = screen.frames
    summary.implausible_by_sensor = screen.by_sensor.tolist()
    summary.implausible_coasted = screen.coasted


def _summarise(summary: ReplaySummary, frames: FrameBatch, steps: StepBatch) -> None:
    summary.frames += len(frames)
    summary.moving_frames += int(np.count_nonzero(np.any(frames.counts != 0.0, axis=1)))
    if steps.gate is not None:
        codes, n = np.unique(steps.decision, return_counts=True)
        for code, count in zip(codes.tolist(), n.tolist(), strict=True):
            key = DECISIONS[code].value
            summary.decisions[key] = summary.decisions.get(key, 0) + count
        isolated = steps.decision == DECISION_CODE[Decision.ISOLATE]
        for sensor in steps.sensor[isolated].tolist():
            if sensor:
                summary.isolated_by_sensor[sensor - 1] += 1
    summary.final_pose = steps.step(len(steps) - 1).pose


def replay_steps(
    source: ReportSource,
    params: RobotParams,
    method: Method,
    gate: Gate,
    *,
    self_calibration: bool = True,
    summary: ReplaySummary | None = None,
) -> Iterator[StepResult]:
    """One StepResult per frame of ``source``, on the columnar path (the estimator starts
    at the origin)."""
    for _, steps in replay_batches(
        source, params, method, gate, self_calibration=self_calibration, summary=summary
    ):
        yield from steps.steps()


def replay_to_files(
    log: str | Path,
    params: RobotParams,
    out_tum: str | Path,
    *,
    method: Method,
    gate: Gate,
    self_calibration: bool = True,
    gate_log: str | Path | None = None,
    covariance_out: str | Path | None = None,
    on_chunk: Callable[[float], None] | None = None,
) -> ReplaySummary:
    """Replay ``log`` and write the TUM trajectory (and sidecars), each whole or not at all;
    ``on_chunk`` is told each chunk's last frame time (a progress bar)."""
    summary = ReplaySummary()
    try:
        _replay_to_files(log, params, out_tum, method, gate, self_calibration, gate_log,
                         covariance_out, summary, on_chunk)  # fmt: skip
    except NonFiniteOutput as err:
        raise InputError(
            log,
            f"{err} (with these parameters and counts the {method.value} estimate "
            "diverged): no output written",
        ) from None
    return summary


def _replay_to_files(
    log: str | Path,
    params: RobotParams,
    out_tum: str | Path,
    method: Method,
    gate: Gate,
    self_calibration: bool,
    gate_log: str | Path | None,
    covariance_out: str | Path | None,
    summary: ReplaySummary,
    on_chunk: Callable[[float], None] | None,
) -> None:
    with contextlib.ExitStack() as stack:
        tum = stack.enter_context(atomic_write(out_tum))
        gates = stack.enter_context(atomic_write(gate_log)) if gate_log else None
        covs = stack.enter_context(atomic_write(covariance_out)) if covariance_out else None
        if covs is not None:
            covs.write(COVARIANCE_HEADER)
        source = open_reports(log)
        batches = replay_batches(
            source,
            params,
            method,
            gate,
            self_calibration=self_calibration,
            summary=summary,
        )
        for _, steps in batches:
            write_tum_rows(tum, steps.t_s, steps.pose)
            if gates is not None:
                write_gate_rows(gates, steps)
            if covs is not None:
                write_covariance_rows(covs, steps.t_s, steps.cov)
            if on_chunk is not None and len(steps):
                on_chunk(float(steps.t_s[-1]))
        summary.truncated = bool(getattr(source, "truncated", False))

"""Replay: source -> framer -> estimator -> outputs, streamed (memory flat in log length)."""

from __future__ import annotations

import contextlib
import json
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from devices.framer import Framer
from devices.source import ReportSource, open_reports
from devices.tum import tum_line
from estimator.atomic import atomic_write
from estimator.methods import Decision, Gate, Method, StepResult, make_estimator
from estimator.params import RobotParams
from estimator.records import PoseSample


def make_framer(params: RobotParams, source: ReportSource) -> Framer:
    """The framer for ``source``. Report intervals: the parameters' ``report_interval_s`` if
    set, else what the source knows of its mice, else measured from the data."""
    config = params.estimator
    from_source = getattr(source, "report_interval_s", (None, None, None))
    known = [config.report_interval_s or s or None for s in from_source]
    return Framer(config.frame_period_s, known)


@dataclass
class ReplaySummary:
    frames: int = 0
    moving_frames: int = 0
    decisions: dict[str, int] = field(default_factory=dict)
    isolated_by_sensor: list[int] = field(default_factory=lambda: [0, 0, 0])
    final_pose: PoseSample | None = None
    report_intervals_s: tuple[float, ...] = ()
    dropped: list[int] = field(default_factory=lambda: [0, 0, 0])


def replay_steps(
    source: ReportSource,
    params: RobotParams,
    method: Method,
    gate: Gate,
    *,
    self_calibration: bool = True,
    summary: ReplaySummary | None = None,
) -> Iterator[StepResult]:
    """Yield one StepResult per frame of ``source`` (the estimator starts at the origin)."""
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


def _covariance_row(pose: PoseSample) -> str:
    cov = pose.covariance if pose.covariance is not None else np.full((3, 3), np.nan)
    upper = (cov[0, 0], cov[0, 1], cov[0, 2], cov[1, 1], cov[1, 2], cov[2, 2])
    return f"{pose.t_s:.9f}," + ",".join(f"{v:.9g}" for v in upper) + "\n"


COVARIANCE_HEADER = "t,xx_mm2,xy_mm2,xphi_mm_rad,yy_mm2,yphi_mm_rad,phiphi_rad2\n"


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
) -> ReplaySummary:
    """Replay ``log`` and write the TUM trajectory (and sidecars), each whole or not at all."""
    summary = ReplaySummary()
    with contextlib.ExitStack() as stack:
        tum = stack.enter_context(atomic_write(out_tum))
        gates = stack.enter_context(atomic_write(gate_log)) if gate_log else None
        covs = stack.enter_context(atomic_write(covariance_out)) if covariance_out else None
        if covs is not None:
            covs.write(COVARIANCE_HEADER)
        steps = replay_steps(
            open_reports(log),
            params,
            method,
            gate,
            self_calibration=self_calibration,
            summary=summary,
        )
        for step in steps:
            tum.write(tum_line(step.pose))
            if gates is not None and step.gate is not None:
                gates.write(json.dumps(step.gate.to_json_dict()) + "\n")
            if covs is not None:
                covs.write(_covariance_row(step.pose))
    return summary

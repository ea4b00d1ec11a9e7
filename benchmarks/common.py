"""Shared helpers of the benchmarks: simulate, frame, run the three methods, score."""

from __future__ import annotations

import sys
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from trimouse.devices.framer import frames_from_items
from trimouse.devices.simulator import SimConfig, simulate
from trimouse.estimator.config import EstimatorConfig
from trimouse.estimator.factory import make_estimator
from trimouse.estimator.method_types import Gate, Method, StepResult
from trimouse.estimator.params import RobotParams
from trimouse.estimator.records import Frame, FrameBatch
from trimouse.estimator.step_batch import run_batch

METHODS = (Method.THESIS, Method.LSQ, Method.EKF)


def default_gate(method: Method) -> Gate:
    return Gate.DISTANCE if method is Method.THESIS else Gate.PARITY


@dataclass
class Sim:
    frames: list[Frame]
    truth: np.ndarray  # (N, 4) t, x, y, phi
    final: np.ndarray
    result: object
    params: RobotParams  # true parameters with the default estimator settings


def run_sim(scenario: str, config: SimConfig, seed: int) -> Sim:
    res = simulate(scenario, config, seed)
    params = replace(res.true_params, estimator=config.nominal.estimator)
    src = res.source()
    frames = list(
        frames_from_items(res.reports, params.estimator.frame_period_s, src.report_interval_s)
    )
    return Sim(frames, res.truth_array(), res.final_pose, res, params)


def estimate(method: Method, sim: Sim, *, gate: Gate | None = None, params=None,
             self_calibration: bool = True, keep=False):
    params = params or sim.params
    est = make_estimator(method, params, gate=gate or default_gate(method),
                         self_calibration=self_calibration)
    # the batch path (estimator.step_batch): the per-frame results, to the bit, compiled
    batch = run_batch(est, FrameBatch.from_frames(sim.frames))
    out = np.column_stack([batch.t_s, batch.pose]) if len(sim.frames) else np.zeros((0, 4))
    steps: list[StepResult] = list(batch.steps()) if keep else []
    return out, steps, est


def return_error(traj: np.ndarray, sim: Sim) -> np.ndarray:
    return traj[-1, 1:3] - sim.final[:2]


def ate_mm(traj: np.ndarray, sim: Sim) -> float:
    t = sim.truth[:, 0]
    ex = np.interp(t, traj[:, 0], traj[:, 1]) - sim.truth[:, 1]
    ey = np.interp(t, traj[:, 0], traj[:, 2]) - sim.truth[:, 2]
    return float(np.sqrt(np.mean(ex**2 + ey**2)))


def e_max(cw: list[np.ndarray], ccw: list[np.ndarray]) -> float:
    return float(max(np.linalg.norm(np.mean(cw, axis=0)), np.linalg.norm(np.mean(ccw, axis=0))))


def markdown_table(rows: list[list[str]], head: list[str]) -> str:
    """The same rows as a Markdown table (for the README)."""
    out = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    return "\n".join(out + ["| " + " | ".join(str(c) for c in r) + " |" for r in rows])


def table(rows: list[list[str]], head: list[str]) -> str:
    w = [max(len(str(r[i])) for r in [head, *rows]) for i in range(len(head))]
    line = lambda r: "  ".join(str(c).ljust(w[i]) for i, c in enumerate(r))  # noqa: E731
    return "\n".join([line(head), "  ".join("-" * x for x in w), *map(line, rows)])


def parse_settings(items: list[str]) -> dict:
    """KEY=VALUE items as [estimator] settings, each checked by EstimatorConfig (its type
    and range); ValueError names the item."""
    out = {}
    defaults = EstimatorConfig()
    for item in items:
        key, sep, text = item.strip().partition("=")
        key = key.strip()
        if not sep or key not in EstimatorConfig.__dataclass_fields__:
            raise ValueError(f"{item!r}: expected KEY=VALUE with KEY an [estimator] setting")
        try:
            value = type(getattr(defaults, key))(text)
            replace(defaults, **{key: value})
        except ValueError as err:
            raise ValueError(f"{item!r}: {err}") from None
        out[key] = value
    return out


def lag_autocorrelation(frame: np.ndarray, value: np.ndarray,
                        lags: tuple[int, ...]) -> np.ndarray:
    """The correlation of ``value`` with itself ``lag`` frames later, per lag (len(lags),):
    ``frame`` (N,) the ascending frame indices the values were taken at (a frame without
    a value leaves a gap, and a pair across it is not counted); nan where a lag has
    fewer than three pairs."""
    frame = np.asarray(frame, dtype=np.int64)
    seq = np.full(int(frame.max()) + 1 if frame.size else 0, np.nan)
    seq[frame] = value
    out = np.full(len(lags), np.nan)
    for i, lag in enumerate(lags):
        a, b = seq[:-lag], seq[lag:]
        both = np.isfinite(a) & np.isfinite(b)
        if both.sum() >= 3:
            out[i] = np.corrcoef(a[both], b[both])[0, 1]
    return out

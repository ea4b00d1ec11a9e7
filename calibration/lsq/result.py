"""The calibrator's result: parameters with stds, warnings, and each run's residuals."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from trimouse.calibration.lsq.residuals import (
    Problem,
    integrate_path,
    solve_twists,
    truth_error,
    twist_matrix_at,
)
from trimouse.calibration.lsq.uncertainty import covariance, describe, undetermined
from trimouse.calibration.lsq.unknowns import (
    N_MAIN,
    PARAM_NAMES,
    PER_SENSOR,
    physical,
    to_params,
)
from trimouse.estimator.params import RobotParams
from trimouse.estimator.records import N_SENSORS

MINIMUM_RUN_SET = (
    "minimum run set for all parameters: translations along two non-parallel body "
    "directions (e.g. direction_deg 0 and 120) with known distance, plus one rotation "
    "about the reference point (or a pose run that turns, ending at a known position)"
)


@dataclass(frozen=True)
class RunResidual:
    name: str
    kind: str
    frames: int
    count_rms: float  # rms count residual (counts)
    end_error: tuple[float, float, float]  # truth - integrated: (x mm, y mm, phi deg)
    scale: tuple[float, float, float]  # exp(g): this run's resolution factor per sensor
    count_residuals: np.ndarray  # (F, 6) raw count residuals, for plots


@dataclass(frozen=True)
class LsqResult:
    params: RobotParams
    names: tuple[str, ...]
    values: np.ndarray  # physical: res mm/count, psi rad, x mm, y mm
    std: np.ndarray  # same units; nan where undetermined
    undetermined: tuple[str, ...]
    combinations: tuple[str, ...]
    warnings: tuple[str, ...]
    runs: tuple[RunResidual, ...]
    sigma_g: float
    cost: float
    nfev: int
    message: str
    refused: tuple[str, ...] = ()  # one line per run refused, naming it and why


def _physical_std(cov: np.ndarray, values: np.ndarray, weak: list[str]) -> np.ndarray:
    """Stds in the physical units of ``values``; nan for the parameters named in ``weak``."""
    std = np.sqrt(np.maximum(np.diag(cov), 0.0))
    # resolution std: r = r0 exp(-l) -> sigma_r = r sigma_l
    for i in range(N_SENSORS):
        for a_ in (0, 1):
            j = len(PER_SENSOR) * i + a_
            std[j] = values[j] * std[j]
    return np.where([n in weak for n in PARAM_NAMES], np.nan, std)


def _warnings(weak: list[str], combos: tuple[str, ...], problem: Problem) -> list[str]:
    """What the runs leave undetermined, and a missing rotation."""
    warnings = []
    if weak:
        warnings.append(
            "WARNING: the runs leave undetermined (kept at the starting value, no std): "
            + ", ".join(weak)
        )
        for text in combos:
            warnings.append(f"WARNING: undetermined combination: {text}")
        warnings.append("WARNING: " + MINIMUM_RUN_SET)
    kinds = {r.run.kind for r in problem.runs}
    if "rotation" not in kinds and "pose" not in kinds:
        warnings.append(
            "WARNING: no rotation run: the reference point and the sensor positions are "
            "not determined"
        )
    return warnings


def _run_residuals(u: np.ndarray, problem: Problem, base: RobotParams) -> list[RunResidual]:
    """Each run's count residuals and end error at the solution ``u``."""
    runs = []
    for r, d in enumerate(problem.runs):
        g = problem.g_of(u, r)
        h = twist_matrix_at(u, base, g)
        xi, _ = solve_twists(h, d.counts, d.twist_weights())
        res = d.counts - xi @ h.T
        path = integrate_path(xi)
        runs.append(
            RunResidual(
                name=d.run.name,
                kind=d.run.kind,
                frames=len(d.counts),
                count_rms=float(np.sqrt(np.mean(res**2))) if res.size else 0.0,
                end_error=truth_error(path, d.run),
                scale=tuple(float(v) for v in np.exp(g)),  # type: ignore[arg-type]
                count_residuals=res,
            )
        )
    return runs


def build_result(
    u: np.ndarray,
    result: object,
    jac: np.ndarray,
    fun: np.ndarray,
    problem: Problem,
    base: RobotParams,
    loss: str,
) -> LsqResult:
    """The result at the solution ``u`` of least_squares' ``result``, with the covariance
    from the effective ``jac`` and ``fun``."""
    cov = covariance(jac, fun, problem.n)[:N_MAIN, :N_MAIN]
    weak, evecs, weak_directions = undetermined(jac, fun, problem)
    combos = tuple(describe(evecs[:, k]) for k in weak_directions)
    values = physical(u, base)
    std = _physical_std(cov, values, weak)
    return LsqResult(
        params=to_params(values, std, base),
        names=PARAM_NAMES,
        values=values,
        std=std,
        undetermined=tuple(weak),
        combinations=combos,
        warnings=tuple(_warnings(weak, combos, problem)),
        runs=tuple(_run_residuals(u, problem, base)),
        sigma_g=problem.sigma_g,
        cost=float(result.cost),  # type: ignore[attr-defined]
        nfev=int(result.nfev),  # type: ignore[attr-defined]
        message=f"{result.message} (loss {loss})",  # type: ignore[attr-defined]
    )

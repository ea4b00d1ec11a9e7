"""The calibrator: frames the runs, solves in stages, holds what stays undetermined.

Linear loss: four passes of MINPACK Levenberg-Marquardt, the count weights refreshed
from the residuals between them. soft_l1: two linear passes for a start, then three
robust passes (trf) with scales and IRLS weights fixed from a robust pass at the current
solution. After each pass from the second on, the spread of the run effects is
re-estimated (EM-like). Parameters the runs leave undetermined are then held at the start
in a last solve, so that no wandering number is returned.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import replace

import numpy as np
from scipy.optimize import least_squares
from trimouse.calibration import plausibility
from trimouse.calibration.lsq.data import DEFAULT_FRAME_S, RunData, frame_run
from trimouse.calibration.lsq.residuals import Problem, jacobian, n_data, residuals
from trimouse.calibration.lsq.result import LsqResult, build_result
from trimouse.calibration.lsq.robust import (
    ROBUST_F_SCALE,
    RobustLoss,
    robust_effective,
    set_robust_weights,
)
from trimouse.calibration.lsq.uncertainty import covariance, undetermined
from trimouse.calibration.lsq.unknowns import N_MAIN, PARAM_NAMES, PRIOR, start_vector
from trimouse.calibration.lsq.weights import set_weights
from trimouse.calibration.manifest import Manifest
from trimouse.estimator.errors import InputError
from trimouse.estimator.params import RobotParams

LOSSES = ("linear", "soft_l1")


def calibrate_lsq(
    manifest: Manifest,
    *,
    loss: str = "linear",
    frame_period_s: float | None = None,
    progress: Callable[[str], None] | None = None,
    runs_data: Sequence[RunData] | None = None,
    start: RobotParams | None = None,
    tr_solver: str = "exact",
    run_framed: Callable[[], None] | None = None,
) -> LsqResult:
    """Calibrate from the manifest's runs (see the package's docstring for the formulation).
    ``progress`` is told each stage in words, ``run_framed`` called as each run is framed
    (a progress bar)."""
    say = progress or (lambda _msg: None)
    base = start or manifest.params
    period = frame_period_s or max(base.estimator.frame_period_s, DEFAULT_FRAME_S)
    if runs_data is None:
        data = _frame_runs(manifest, period, say, run_framed)
    else:
        data = [replace(d) for d in runs_data]
    data, refusals = _usable_runs(manifest, data, say)
    contradictions = [
        w
        for d in data
        if (w := plausibility.contradicted_truth(d.run, d.counts.sum(axis=0), base)) is not None
    ]
    u0 = start_vector(base)
    problem = Problem(data, base, u0)
    u = np.concatenate([u0, np.zeros(problem.n - N_MAIN)])
    if loss not in LOSSES:
        raise ValueError(f"unknown loss {loss!r}: linear or soft_l1")
    robust = loss != "linear"
    u, result = _solve_in_stages(u, problem, robust, say, tr_solver)
    u, result = _hold_undetermined(u, result, problem, robust, say, tr_solver)
    jac, fun = _effective(u, result, problem, robust)
    out = build_result(u, result, jac, fun, problem, base, loss)
    flagged = plausibility.far_from_start(out.params, base)
    warnings = (*refusals, *contradictions, *out.warnings, *flagged)
    return replace(out, warnings=warnings, refused=tuple(refusals))


def _frame_runs(
    manifest: Manifest,
    period: float,
    say: Callable[[str], None],
    run_framed: Callable[[], None] | None,
) -> list[RunData]:
    data = []
    for k, run in enumerate(manifest.runs, 1):
        say(f"framing run {k}/{len(manifest.runs)}: {run.name}")
        data.append(frame_run(run, period))
        if run_framed is not None:
            run_framed()
    return data


def _usable_runs(
    manifest: Manifest, data: list[RunData], say: Callable[[str], None]
) -> tuple[list[RunData], list[str]]:
    """The runs with a frame to fit, and one refusal line for each of the others."""
    refusals = [
        plausibility.refused(d.run, "no frame in which two sensors saw motion")
        for d in data
        if len(d.counts) == 0
    ]
    data = [d for d in data if len(d.counts) > 0]
    if not data:
        raise InputError(manifest.path, "every run refused: no frame with motion", field="run")
    say(f"using {len(data)} of {len(data) + len(refusals)} runs")
    return data, refusals


def _solve_in_stages(
    u: np.ndarray,
    problem: Problem,
    robust: bool,
    say: Callable[[str], None],
    tr_solver: str,
) -> tuple[np.ndarray, object]:
    """The linear passes, then (soft_l1) the robust ones; the solution and the last
    least_squares result."""
    n_linear = 2 if robust else 4
    n_stages = n_linear + (3 if robust else 0)
    result = None
    for stage in range(n_stages):
        if stage < n_linear:
            # linear loss; the per-run scales from the residuals (robust: only the start)
            set_weights(u, problem, first=stage == 0)
            say(f"least squares, pass {stage + 1}/{n_stages} ({problem.n} unknowns, "
                f"{len(problem.runs)} runs)")
            result = _solve(u, problem, robust=False, tr_solver=tr_solver)
        else:
            # soft_l1: scales and IRLS weights from a robust pass at the current solution,
            # held fixed during the solve (they are refreshed between passes only)
            set_robust_weights(u, problem)
            say(f"robust least squares (soft_l1), pass {stage + 1}/{n_stages}")
            result = _solve(u, problem, robust=True, tr_solver=tr_solver)
        u = result.x  # type: ignore[attr-defined]
        if stage >= 1:
            _update_run_spread(u, result, problem, robust and stage >= n_linear)
    assert result is not None
    return u, result


def _update_run_spread(u: np.ndarray, result: object, problem: Problem, robust: bool) -> None:
    """Re-estimate the spread of the run effects from their values and variances."""
    jac, fun = _effective(u, result, problem, robust)
    cov_full = covariance(jac, fun, problem.n)
    g = u[N_MAIN:]
    var_g = np.diag(cov_full)[N_MAIN:]
    problem.sigma_g = float(np.clip(math.sqrt(np.mean(g**2 + var_g)), 1e-4, 0.05))


def _hold_undetermined(
    u: np.ndarray,
    result: object,
    problem: Problem,
    robust: bool,
    say: Callable[[str], None],
    tr_solver: str,
) -> tuple[np.ndarray, object]:
    """Hold what the runs do not determine at the starting value (a tight prior) and solve
    once more for the rest; unchanged when everything is determined."""
    jac, fun = _effective(u, result, problem, robust)
    weak = undetermined(jac, fun, problem)[0]
    if not weak:
        return u, result
    say("holding undetermined parameters at the start: " + ", ".join(weak))
    for name in weak:
        j = PARAM_NAMES.index(name)
        problem.prior[j] = PRIOR[j] * 1e-9
        u[j] = problem.u0[j]
    if robust:
        set_robust_weights(u, problem)
    result = _solve(u, problem, robust=robust, tr_solver=tr_solver)
    return result.x, result  # type: ignore[attr-defined]


def _solve(u: np.ndarray, problem: Problem, *, robust: bool, tr_solver: str) -> object:
    if not robust:
        # MINPACK's Levenberg-Marquardt (QR) is much cheaper than trf's SVD per step on
        # these tall Jacobians.
        return least_squares(
            residuals, u, jac=jacobian, args=(problem,), method="lm", x_scale="jac",
            xtol=1e-12, ftol=1e-12, gtol=1e-10, max_nfev=50,
        )
    return least_squares(
        residuals, u, jac=jacobian, args=(problem,),
        loss=RobustLoss(n_data(problem)), f_scale=ROBUST_F_SCALE,
        method="trf", x_scale="jac", tr_solver=tr_solver,
        xtol=1e-10, ftol=1e-10, gtol=1e-8, max_nfev=30,
    )


def _effective(
    u: np.ndarray, result: object, problem: Problem, robust: bool
) -> tuple[np.ndarray, np.ndarray]:
    """(Jacobian, residuals) for the covariance and the undetermined test."""
    if robust:
        return robust_effective(u, problem)
    return result.jac, result.fun  # type: ignore[attr-defined]

r"""The count weights of each run and the stds of its truth residuals (linear loss).

A count's variance is :math:`c_r\,\sigma^2`, :math:`\sigma^2` the estimator's count noise
(:class:`estimator.noise.CountNoise`, with the settings of the parameters'
``[estimator]``): the moving axis's quantisation, ``quantisation_count_rms`` squared with
the model's floor (which keeps every variance positive), plus the floor's texture,
``distance_noise_mm_per_sqrt_m`` squared per metre of the sensor's travel, on both of its
axes. The model's edge terms that need a frame's predicted counts (sparse reports, report
jitter, the poll window's interpolation) are left out: the calibration's frames are long
(0.1 s), where they are small beside the texture's, and the measured count of a resting
axis is no prediction. The per-run scale :math:`c_r` comes from the residuals (three
degrees of freedom per frame), inflated by the lag-one autocorrelation :math:`\rho` of
the residuals, :math:`(1+\rho)/(1-\rho)`, since neighbouring frames share floor and
timing errors.
"""

from __future__ import annotations

import math

import numpy as np
from trimouse.calibration.lsq.data import RunData
from trimouse.calibration.lsq.residuals import (
    Problem,
    integrate_path,
    solve_twists,
    twist_matrix_at,
)
from trimouse.estimator.noise import FLOOR_COUNT2, CountNoise


def count_noise(problem: Problem) -> CountNoise:
    """The estimator's noise model for the starting parameters (their settings and
    resolutions, as the estimator takes them from its parameters)."""
    return CountNoise(problem.base.estimator, 1.0 / problem.base.resolutions_mm())


def run_count_model(
    u: np.ndarray, problem: Problem, r: int, noise: CountNoise
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Run ``r``'s H_v at the unknowns ``u``, its counts' variance before the run's scale
    (:func:`count_variance`) and which counts were read (:func:`present_counts`)."""
    d = problem.runs[r]
    h = twist_matrix_at(u, problem.base, problem.g_of(u, r))
    return h, count_variance(d, noise), present_counts(d)


def count_variance(d: RunData, noise: CountNoise) -> np.ndarray:
    """The variance (F, 6) of each of the run's counts, before the run's scale."""
    texture = np.array([noise.process_variance(z) for z in d.counts]).reshape(-1, 6)
    return noise.quant2 + FLOOR_COUNT2 + texture


def present_counts(d: RunData) -> np.ndarray:
    """(F, 6): which counts were read (both axes of each present sensor)."""
    return np.repeat(d.present, 2, axis=1).astype(bool)


def lag_one_correlation(n: np.ndarray, previous: float) -> float:
    """Lag-one autocorrelation of the normalised residuals ``n`` (F, 6) over frames,
    clipped to [0, 0.9]; ``previous`` where there are too few frames to tell."""
    if len(n) <= 2:
        return previous
    num = float(np.sum(n[1:] * n[:-1]))
    den = float(np.sum(n * n))
    return float(np.clip(num / den if den > 0 else 0.0, 0.0, 0.9))


def inflated_weights(d: RunData, base_var: np.ndarray, present: np.ndarray) -> np.ndarray:
    """The counts' weights with the run's scale and its correlation's inflation."""
    inflate = d.scale_c * (1.0 + d.rho) / (1.0 - d.rho)
    return present / (base_var * inflate)


def set_weights(u: np.ndarray, problem: Problem, first: bool) -> None:
    """Count weights per run from the current residuals; truth stds with propagated noise.

    ``first``: no residuals yet, the scale and correlation stay as they are."""
    noise = count_noise(problem)
    for r, d in enumerate(problem.runs):
        h, base_var, present = run_count_model(u, problem, r, noise)
        if not first:
            w = present / base_var
            xi, _ = solve_twists(h, d.counts, w)
            res = (d.counts - xi @ h.T) * np.sqrt(w)
            dof = max(3 * len(d.counts), 1)
            d.scale_c = max(float(np.sum(res**2)) / dof, 1e-3)
            d.rho = lag_one_correlation(res / math.sqrt(d.scale_c), d.rho)
        d.weights = inflated_weights(d, base_var, present)
        d.robust = np.ones_like(d.weights)
        xi, info = solve_twists(h, d.counts, d.weights)
        set_truth_std(d, xi, info)


def _propagated(xi: np.ndarray, info: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The frames' twist covariances (F, 3, 3) and the end pose's covariance (3, 3)
    propagated from them along the path."""
    cov = np.linalg.inv(info)
    path = integrate_path(xi)
    phi = path[:-1, 2]
    c, s = np.cos(phi), np.sin(phi)
    rot = np.zeros((len(phi), 3, 3))
    rot[:, 0, 0], rot[:, 0, 1], rot[:, 1, 0], rot[:, 1, 1] = c, -s, s, c
    rot[:, 2, 2] = 1.0
    lever = path[-1, :2] - path[1:, :2]
    rot[:, 0, 2] = -lever[:, 1]
    rot[:, 1, 2] = lever[:, 0]
    return cov, np.einsum("fij,fjk,flk->il", rot, cov, rot)


def set_truth_std(d: RunData, xi: np.ndarray, info: np.ndarray) -> None:
    """The truth residuals' stds: the manifest's uncertainty and the propagated count noise."""
    cov, prop = _propagated(xi, info)
    run = d.run
    if run.kind == "translation":
        dist = run.distance_mm or 0.0
        truth = np.array(
            [
                run.std_value("distance_std_mm"),
                dist * math.radians(run.std_value("direction_std_deg")),
                math.radians(run.std_value("heading_std_deg")),
            ]
        )
        a = math.radians(run.direction_deg or 0.0)
        ur = np.array([[math.cos(a), math.sin(a)], [-math.sin(a), math.cos(a)]])
        pxy = ur @ prop[:2, :2] @ ur.T
        prop_std = np.sqrt([pxy[0, 0], pxy[1, 1], prop[2, 2]])
    elif run.kind == "rotation":
        truth = np.array([0.0, 0.0, math.radians(run.std_value("angle_std_deg"))])
        prop_std = np.sqrt(np.maximum(np.diag(prop), 0.0))
        var_v = 0.5 * float(np.sum(cov[:, 0, 0] + cov[:, 1, 1]))
        d.center_std = np.full(2, math.sqrt(run.std_value("center_std_mm") ** 2 + var_v))
    else:
        std = run.end_pose_std()
        truth = np.array([std[0], std[1], math.radians(std[2])])
        prop_std = np.sqrt(np.maximum(np.diag(prop), 0.0))
    d.end_std = np.sqrt(truth**2 + prop_std**2)
    d.end_std = np.maximum(d.end_std, 1e-9)

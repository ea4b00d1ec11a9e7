"""The robust loss (soft_l1) against wild frames: its fixed scales, IRLS twists and loss.

Per run, the noise scale comes from the MAD of the leverage-standardised count residuals
and the correlation from residuals clipped at 3, both at the current solution and held
fixed during the following solve; per count, soft_l1's IRLS weight enters each frame's
twist. The loss is soft_l1 on the data residuals, quadratic on the run effects and the
prior; the covariance at the optimum is Huber's (:func:`robust_effective`).
"""

from __future__ import annotations

import math

import numpy as np
from trimouse.calibration.lsq.residuals import Problem, jacobian, n_data, residuals, solve_twists
from trimouse.calibration.lsq.weights import (
    count_noise,
    inflated_weights,
    lag_one_correlation,
    run_count_model,
    set_truth_std,
)
from trimouse.estimator.records import N_SENSORS

ROBUST_F_SCALE = 1.0  # residuals are in units of their (robustly estimated) noise
_MAD_TO_STD = 1.4826
_IRLS_ITERATIONS = 10
ISOLATE_T = 3.0  # normalised residual beyond which a count is not explained


def _soft_l1_weight(n2: np.ndarray) -> np.ndarray:
    """IRLS weight psi(r)/r of soft_l1 at squared normalised residual ``n2``."""
    return 1.0 / np.sqrt(1.0 + n2 / ROBUST_F_SCALE**2)


def robust_twists(
    h: np.ndarray, z: np.ndarray, w: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per-frame robust twists: (xi (F, 3), weights (F, 6) of the counts in the twist
    solve, info (F, 3, 3)).

    A wild sensor (both its counts off by tens or hundreds of noise units) is not
    rejected by soft_l1 alone: the frame's soft_l1 problem is convex, and its minimum can
    trade the wild counts for a wrong rotation that spreads them over the good sensors (six
    counts, three unknowns). So, as the estimator's parity gate does, a sensor is first
    isolated where leaving it out explains the frame clearly better: the all-sensor and
    the three leave-one-sensor-out solutions are compared by their truncated quadratic
    cost sum(min(n^2, T^2)) over all six counts (the number of counts the twist explains),
    and a sensor is left out only for a gain of at least T^2 (one count). The twist is then
    the soft_l1 M-estimate (IRLS) on the counts kept; an isolated sensor's counts get
    weight zero in the twist but stay in the residuals, where soft_l1 bounds them.
    """
    t2 = ISOLATE_T**2

    def cost(xi: np.ndarray) -> np.ndarray:
        return np.sum(np.minimum((z - xi @ h.T) ** 2 * w, t2), axis=1)

    xi, _ = solve_twists(h, z, w)
    best = cost(xi) - t2
    keep = np.ones_like(w)
    for drop in range(N_SENSORS):
        wd = w.copy()
        wd[:, 2 * drop : 2 * drop + 2] = 0.0
        ok = np.count_nonzero(wd, axis=1) >= 4  # two sensors left: one redundancy
        cand, _ = solve_twists(h, z, wd)
        c = cost(cand)
        better = ok & (c < best)
        xi[better], best[better] = cand[better], c[better]
        keep[better] = 1.0
        keep[better, 2 * drop : 2 * drop + 2] = 0.0
    for _ in range(_IRLS_ITERATIONS + 1):
        wr = keep * _soft_l1_weight((z - xi @ h.T) ** 2 * w)
        xi, info = solve_twists(h, z, w * wr)
    return xi, wr, info


def _mad_scale(h: np.ndarray, z: np.ndarray, base_var: np.ndarray, present: np.ndarray) -> float:
    """The run's noise scale c from the MAD of its leverage-standardised count residuals
    (each frame's twist takes three of its six degrees of freedom), iterated three times."""
    c = 1.0
    for _ in range(3):
        w = present / (base_var * c)
        xi, wr, info = robust_twists(h, z, w)
        n = (z - xi @ h.T) * np.sqrt(w)
        hat = np.einsum("ci,fij,cj->fc", h, np.linalg.inv(info), h) * w * wr
        t = n / np.sqrt(np.clip(1.0 - hat, 0.05, 1.0))
        mad = _MAD_TO_STD * float(np.median(np.abs(t[present]))) if present.any() else 1.0
        c *= max(mad, 1e-2) ** 2
    return c


def set_robust_weights(u: np.ndarray, problem: Problem) -> None:
    """Per run: noise scale from the MAD, correlation from clipped residuals, IRLS weights.

    A wild frame then shows as a large residual instead of lowering its run's weight. The
    scales found here are held fixed during the following solve: re-estimated inside it,
    they would let an outlier hide by lowering its run's weight, and a median inside the
    residual function makes trf diverge.
    """
    noise = count_noise(problem)
    for r, d in enumerate(problem.runs):
        h, base_var, present = run_count_model(u, problem, r, noise)
        d.scale_c = max(_mad_scale(h, d.counts, base_var, present), 1e-3)
        w = present / (base_var * d.scale_c)
        xi, _, _ = robust_twists(h, d.counts, w)
        n = np.clip((d.counts - xi @ h.T) * np.sqrt(w), -3.0, 3.0)
        d.rho = lag_one_correlation(n, d.rho)
        d.weights = inflated_weights(d, base_var, present)
        xi, d.robust, info = robust_twists(h, d.counts, d.weights)
        set_truth_std(d, xi, info)


class RobustLoss:
    """soft_l1 on the data residuals, linear on the run effects and the prior (a callable
    loss for least_squares: rows (rho, rho', rho'') at z = f**2)."""

    def __init__(self, n_data: int) -> None:
        self.n_data = n_data

    def __call__(self, z: np.ndarray) -> np.ndarray:
        out = np.empty((3, z.size))
        zd = z[: self.n_data]
        t = 1.0 + zd
        out[0, : self.n_data] = 2.0 * (np.sqrt(t) - 1.0)
        out[1, : self.n_data] = t**-0.5
        out[2, : self.n_data] = -0.5 * t**-1.5
        out[0, self.n_data :] = z[self.n_data :]
        out[1, self.n_data :] = 1.0
        out[2, self.n_data :] = 0.0
        return out


def robust_effective(u: np.ndarray, problem: Problem) -> tuple[np.ndarray, np.ndarray]:
    """Jacobian and residuals whose plain formulas give the M-estimator's covariance.

    Huber's: cov = (J' diag(psi') J)^-1 * sum(psi^2) / (m - n) / mean(psi'), psi the
    soft_l1 influence of each data residual (identity for run effects and prior), at the
    optimum with the robust weights: an outlier contributes at most f_scale.
    """
    fun = residuals(u, problem)
    jac = jacobian(u, problem)
    k = n_data(problem)
    psi = fun.copy()
    dpsi = np.ones_like(fun)
    t = 1.0 + fun[:k] ** 2
    psi[:k] = fun[:k] / np.sqrt(t)
    dpsi[:k] = t**-1.5
    return jac * np.sqrt(dpsi)[:, None], psi / math.sqrt(float(np.mean(dpsi)))

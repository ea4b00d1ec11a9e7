"""The solution's covariance, and what the runs leave undetermined.

A parameter, or a combination, is undetermined when the data's information (not the weak
prior's), the run effects marginalised, leaves it more uncertain than
:data:`UNDETERMINED_FACTOR` times its tolerance (:data:`unknowns.TOLERANCE`).
"""

from __future__ import annotations

import numpy as np
from trimouse.calibration.lsq.residuals import Problem
from trimouse.calibration.lsq.unknowns import N_MAIN, PARAM_NAMES, TOLERANCE

UNDETERMINED_FACTOR = 10.0


def covariance(jac: np.ndarray, fun: np.ndarray, n: int) -> np.ndarray:
    """(J'J)^-1 times the residual variance over ``n`` unknowns; directions without
    information get zero."""
    m = len(fun)
    dof = max(m - n, 1)
    s2 = float(np.sum(fun**2)) / dof
    ev, vecs = np.linalg.eigh(jac.T @ jac)
    tiny = ev <= ev[-1] * 1e-26
    inv = np.where(tiny, 0.0, 1.0 / np.where(tiny, 1.0, ev))
    return (vecs * inv) @ vecs.T * max(s2, 1e-12)


def describe(vec: np.ndarray) -> str:
    """A null-space direction in tolerance units, as a readable combination."""
    v = vec / np.max(np.abs(vec))
    terms = []
    for j in np.argsort(-np.abs(v)):
        if abs(v[j]) < 0.25:
            break
        terms.append(f"{v[j]:+.2f}*{PARAM_NAMES[j]}")
    return " ".join(terms)


def undetermined(
    jac: np.ndarray, fun: np.ndarray, problem: Problem
) -> tuple[list[str], np.ndarray, list[int]]:
    """Parameters and directions the data leave more uncertain than 10x the tolerances.

    Uses the data's information alone (not the weak prior), the run effects
    marginalised (Schur complement), in units of the tolerances. Returns the parameters'
    names, the eigenvectors and the indices of the weak ones among them.
    """
    jd = jac[:-N_MAIN]
    m = len(fun)
    s2 = max(float(np.sum(fun**2)) / max(m - problem.n, 1), 1e-12)
    info = jd.T @ jd / s2
    a = info[:N_MAIN, :N_MAIN]
    b = info[:N_MAIN, N_MAIN:]
    c = info[N_MAIN:, N_MAIN:]
    schur = a - b @ np.linalg.solve(c, b.T) if c.size else a
    scaled = schur * np.outer(TOLERANCE, TOLERANCE)
    evals, evecs = np.linalg.eigh(0.5 * (scaled + scaled.T))
    limit = 1.0 / UNDETERMINED_FACTOR**2  # std > factor * tolerance
    weak = [k for k in range(N_MAIN) if evals[k] < limit]
    names = []
    if weak:
        space = evecs[:, weak]
        names = [PARAM_NAMES[j] for j in range(N_MAIN) if np.linalg.norm(space[j]) > 0.3]
    return names, evecs, weak

"""The residual vector of the least squares and its Jacobian (the package's docstring).

Per run: the frames' weighted count residuals after each frame's twist is eliminated,
then the truth residuals of the path integrated from those twists; after all runs the
run effects over their spread, and the weak prior towards the start.
"""

from __future__ import annotations

import math

import numpy as np
from trimouse.calibration.lsq.data import RunData
from trimouse.calibration.lsq.unknowns import G_STEP, N_MAIN, PRIOR, STEP, geometry
from trimouse.calibration.manifest import Run
from trimouse.estimator import kinematics
from trimouse.estimator.params import RobotParams
from trimouse.estimator.records import N_SENSORS


class Problem:
    """Everything the residual needs, passed to least_squares through ``args``."""

    def __init__(self, runs: list[RunData], base: RobotParams, u0: np.ndarray) -> None:
        self.runs = runs
        self.base = base
        self.u0 = u0
        self.sigma_g = 0.005
        self.prior = PRIOR.copy()
        self.n = N_MAIN + N_SENSORS * len(runs)

    def g_of(self, u: np.ndarray, r: int) -> np.ndarray:
        start = N_MAIN + N_SENSORS * r
        return u[start : start + N_SENSORS]


def integrate_path(xi: np.ndarray) -> np.ndarray:
    """Poses (F+1, 3) from per-frame increments xi (F, 3) = (v_x T, v_y T, omega T).

    The SE(2) exponential of :mod:`estimator.se2`, vectorised over frames.
    """
    th = xi[:, 2]
    small = np.abs(th) < 1e-6
    ts = np.where(small, 1.0, th)
    a = np.where(small, 1.0 - th**2 / 6.0, np.sin(ts) / ts)
    b = np.where(small, th / 2.0 - th**3 / 24.0, (1.0 - np.cos(ts)) / ts)
    ix = a * xi[:, 0] - b * xi[:, 1]
    iy = b * xi[:, 0] + a * xi[:, 1]
    phi = np.concatenate([[0.0], np.cumsum(th)])
    c, s = np.cos(phi[:-1]), np.sin(phi[:-1])
    x = np.concatenate([[0.0], np.cumsum(c * ix - s * iy)])
    y = np.concatenate([[0.0], np.cumsum(s * ix + c * iy)])
    return np.stack([x, y, phi], axis=1)


def solve_twists(h: np.ndarray, z: np.ndarray, w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per-frame WLS twists (F, 3) and the information matrices (F, 3, 3)."""
    a = np.einsum("ci,fc,cj->fij", h, w, h)
    a = a + np.eye(3) * (1e-12 * np.trace(a, axis1=1, axis2=2)[:, None, None] + 1e-300)
    b = np.einsum("ci,fc->fi", h, w * z)
    return np.linalg.solve(a, b[:, :, None])[:, :, 0], a


def twist_matrix_at(u: np.ndarray, base: RobotParams, g: np.ndarray) -> np.ndarray:
    """H_v (6, 3) of the rig at the unknowns ``u`` (with a run's scale ``g``)."""
    return kinematics.twist_jacobian(geometry(u, base, g))


def run_residual(u: np.ndarray, g: np.ndarray, data: RunData, base: RobotParams) -> np.ndarray:
    """One run's count residuals (weighted, flattened) and its truth residuals."""
    h = twist_matrix_at(u, base, g)
    xi, _ = solve_twists(h, data.counts, data.twist_weights())
    count_res = (data.counts - xi @ h.T) * np.sqrt(data.weights)
    path = integrate_path(xi)
    return np.concatenate([count_res.ravel(), truth_residual(path, xi, data)])


def truth_residual(path: np.ndarray, xi: np.ndarray, data: RunData) -> np.ndarray:
    """The run's known truth minus its integrated path, over their stds (three values)."""
    run = data.run
    end = path[-1]
    if run.kind == "translation":
        a = math.radians(run.direction_deg or 0.0)
        ux, uy = math.cos(a), math.sin(a)
        along = end[0] * ux + end[1] * uy
        cross = -end[0] * uy + end[1] * ux
        err = np.array([(run.distance_mm or 0.0) - along, -cross, -end[2]])
        return err / data.end_std
    if run.kind == "rotation":
        heading = np.array([math.radians(run.angle_deg or 0.0) - end[2]]) / data.end_std[2]
        return np.concatenate([heading, -xi[:, :2].sum(axis=0) / data.center_std])
    known = run.known_end_pose()
    err = np.array([known[0] - end[0], known[1] - end[1], math.radians(known[2]) - end[2]])
    return err / data.end_std


def truth_error(path: np.ndarray, run: Run) -> tuple[float, float, float]:
    """Known end pose minus the integrated one: (x mm, y mm, phi deg)."""
    known = run.known_end_pose()
    end = path[-1]
    return (known[0] - end[0], known[1] - end[1], known[2] - math.degrees(end[2]))


def residuals(u: np.ndarray, problem: Problem) -> np.ndarray:
    """The full residual vector (see the package's docstring)."""
    parts = [
        run_residual(u, problem.g_of(u, r), d, problem.base) for r, d in enumerate(problem.runs)
    ]
    parts.append(u[N_MAIN:] / problem.sigma_g)
    parts.append((u[:N_MAIN] - problem.u0) / problem.prior)
    return np.concatenate(parts)


def jacobian(u: np.ndarray, problem: Problem) -> np.ndarray:
    """Forward differences, run by run (a run's residuals see only the 15 and its own g)."""
    blocks = []
    for r, d in enumerate(problem.runs):
        g = problem.g_of(u, r)
        f0 = run_residual(u, g, d, problem.base)
        jb = np.zeros((f0.size, problem.n))
        for j in range(N_MAIN):
            du = u.copy()
            du[j] += STEP[j]
            jb[:, j] = (run_residual(du, g, d, problem.base) - f0) / STEP[j]
        for i in range(N_SENSORS):
            dg = g.copy()
            dg[i] += G_STEP
            jb[:, N_MAIN + N_SENSORS * r + i] = (
                run_residual(u, dg, d, problem.base) - f0
            ) / G_STEP
        blocks.append(jb)
    n_g = problem.n - N_MAIN
    jg = np.zeros((n_g, problem.n))
    jg[:, N_MAIN:] = np.eye(n_g) / problem.sigma_g
    jp = np.zeros((N_MAIN, problem.n))
    jp[:, :N_MAIN] = np.diag(1.0 / problem.prior)
    return np.vstack(blocks + [jg, jp])


def n_data(problem: Problem) -> int:
    """Length of the data part of the residual vector (counts and truth, all runs)."""
    n = 0
    for d in problem.runs:
        n += d.counts.size + 3  # three truth residuals per run, whatever the kind
    return n

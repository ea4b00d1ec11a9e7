r"""The robot's rigid motion on the fine time grid, and each sensor's motion in its own frame.

The pose is integrated step by step with the SE(2) exponential of the step's twist (written
out here: this is the truth model, it never calls :mod:`estimator.kinematics`). Sensor i's
field position is :math:`P_i(t_k) = t(t_k) + R(\phi_k) p_i`; its displacement in its own
frame over step k is the chord :math:`R(-(\bar\phi_k + \psi_i))\,(P_i(t_{k+1}) - P_i(t_k))`
with :math:`\bar\phi_k` the step's mid heading (relative error :math:`(\omega\,dt)^2/24`,
about 1e-9 at 90 deg/s and 0.1 ms).
"""

from __future__ import annotations

import numpy as np
from trimouse.devices.simulator.motion import MotionPlan, TwistPlan


def integrate_pose(plan: MotionPlan | TwistPlan, n_steps: int,
                    dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Poses (n+1, 3) on the fine grid by the SE(2) exponential of each step's mean twist."""
    t = np.arange(n_steps + 1) * dt
    xi = plan.increments(t)  # twist * dt per step, body frame
    theta = xi[:, 2]
    small = np.abs(theta) < 1e-6
    th = np.where(small, 1.0, theta)
    a = np.where(small, 1.0 - theta**2 / 6.0, np.sin(th) / th)
    b = np.where(small, theta / 2.0, (1.0 - np.cos(th)) / th)
    inc_x = a * xi[:, 0] - b * xi[:, 1]
    inc_y = b * xi[:, 0] + a * xi[:, 1]
    phi = np.concatenate([[0.0], np.cumsum(theta)])
    c, s_ = np.cos(phi[:-1]), np.sin(phi[:-1])
    x = np.concatenate([[0.0], np.cumsum(c * inc_x - s_ * inc_y)])
    y = np.concatenate([[0.0], np.cumsum(s_ * inc_x + c * inc_y)])
    return t, np.stack([x, y, phi], axis=1)


def sensor_steps(pose: np.ndarray, p: np.ndarray, psi: float) -> np.ndarray:
    """Displacement of the sensor at p (body) over each fine step, in its own frame (n, 2)."""
    c, s = np.cos(pose[:, 2]), np.sin(pose[:, 2])
    px = pose[:, 0] + c * p[0] - s * p[1]
    py = pose[:, 1] + s * p[0] + c * p[1]
    dx, dy = np.diff(px), np.diff(py)
    ang = 0.5 * (pose[:-1, 2] + pose[1:, 2]) + psi
    ca, sa = np.cos(ang), np.sin(ang)
    return np.stack([ca * dx + sa * dy, -sa * dx + ca * dy], axis=1)

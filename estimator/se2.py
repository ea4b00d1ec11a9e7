r"""SE(2): the exponential and logarithm for planar rigid motion.

Symbols: a pose is (x, y, phi) of the body frame C in the field frame F, mm and rad,
phi counter-clockwise positive. A twist is (v_x, v_y, omega) in the body frame,
mm/s and rad/s. Over a time T with constant twist the body moves by

.. math::  \exp\big((v, \omega) T\big) = \big(V(\omega T)\, v T,\ \omega T\big),\quad
           V(\theta) = \frac{1}{\theta}\begin{pmatrix}\sin\theta & -(1-\cos\theta)\\
           1-\cos\theta & \sin\theta\end{pmatrix}

expressed in the body frame at the start of the motion (V -> I as theta -> 0).
"""

from __future__ import annotations

import math

import numpy as np

_SMALL_ANGLE = 1e-6  # below this |theta|, series expansions (error ~ theta^4 relative)


def _sinc_terms(theta: float) -> tuple[float, float]:
    """Return (sin(theta)/theta, (1 - cos(theta))/theta), accurate near zero."""
    if abs(theta) < _SMALL_ANGLE:
        t2 = theta * theta
        return 1.0 - t2 / 6.0, theta / 2.0 - theta * t2 / 24.0
    half = 0.5 * theta
    # 1 - cos(theta) = 2 sin^2(theta/2): no cancellation just above the series' range
    return math.sin(theta) / theta, 2.0 * math.sin(half) ** 2 / theta


def left_jacobian(theta: float) -> np.ndarray:
    """V(theta), shape (2, 2): maps v*T to the translation of the SE(2) exponential."""
    a, b = _sinc_terms(theta)
    return np.array([[a, -b], [b, a]])


def exp(twist_times_t: np.ndarray) -> np.ndarray:
    """SE(2) exponential of (v_x T, v_y T, omega T): the body-frame increment (dx, dy, dphi).

    Shape (3,) -> (3,).
    """
    ux, uy, theta = (float(c) for c in twist_times_t)
    a, b = _sinc_terms(theta)
    return np.array([a * ux - b * uy, b * ux + a * uy, theta])


def log(increment: np.ndarray) -> np.ndarray:
    """Inverse of :func:`exp` for |dphi| < pi: (dx, dy, dphi) -> (v_x T, v_y T, omega T)."""
    dx, dy, theta = (float(c) for c in increment)
    a, b = _sinc_terms(theta)
    det = a * a + b * b
    return np.array([(a * dx + b * dy) / det, (-b * dx + a * dy) / det, theta])


def compose(pose: np.ndarray, increment: np.ndarray) -> np.ndarray:
    """Pose (x, y, phi) in F moved by a body-frame increment (dx, dy, dphi); phi not wrapped."""
    x, y, phi = (float(c) for c in pose)
    dx, dy, dphi = (float(c) for c in increment)
    c, s = math.cos(phi), math.sin(phi)
    return np.array([x + c * dx - s * dy, y + s * dx + c * dy, phi + dphi])


def between(pose_a: np.ndarray, pose_b: np.ndarray) -> np.ndarray:
    """The body-frame increment that takes pose_a to pose_b (inverse of :func:`compose`)."""
    xa, ya, pa = (float(c) for c in pose_a)
    xb, yb, pb = (float(c) for c in pose_b)
    c, s = math.cos(pa), math.sin(pa)
    ex, ey = xb - xa, yb - ya
    return np.array([c * ex + s * ey, -s * ex + c * ey, pb - pa])


def wrap_angle(angle_rad: float) -> float:
    """Angle wrapped to [-pi, pi)."""
    return (angle_rad + math.pi) % (2.0 * math.pi) - math.pi


def exp_jacobian_into(ux: float, uy: float, theta: float, out: np.ndarray) -> None:
    """d exp(u) / du for u = (ux, uy, theta), written into ``out`` (3, 3).

    Plain arithmetic on scalars and an output array, so numba compiles this same function
    for the EKF kernel (estimator._ekf_kernels) while the numpy path calls it as is.
    """
    if abs(theta) < 1e-2:  # series: the closed forms cancel catastrophically near zero
        t2 = theta * theta
        a = 1.0 - t2 / 6.0 + t2 * t2 / 120.0
        b = theta * (0.5 - t2 / 24.0 + t2 * t2 / 720.0)
        da = theta * (-1.0 / 3.0 + t2 / 30.0)
        db = 0.5 - t2 / 8.0 + t2 * t2 / 144.0
    else:
        sn, cs = math.sin(theta), math.cos(theta)
        half = math.sin(0.5 * theta)
        one_minus_cos = 2.0 * half * half
        a, b = sn / theta, one_minus_cos / theta
        da = (theta * cs - sn) / (theta * theta)
        db = (theta * sn - one_minus_cos) / (theta * theta)
    out[0, 0] = a
    out[0, 1] = -b
    out[0, 2] = da * ux - db * uy
    out[1, 0] = b
    out[1, 1] = a
    out[1, 2] = db * ux + da * uy
    out[2, 0] = 0.0
    out[2, 1] = 0.0
    out[2, 2] = 1.0


def exp_jacobian(u: np.ndarray) -> np.ndarray:
    """d exp(u) / du, shape (3, 3), u = (v_x T, v_y T, omega T)."""
    out = np.empty((3, 3))
    exp_jacobian_into(float(u[0]), float(u[1]), float(u[2]), out)
    return out


def compose_jacobians(
    phi: float, increment: np.ndarray, u: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """The Jacobians of ``compose(pose, exp(u))`` at heading ``phi``, where ``increment`` is
    ``exp(u)``: (d pose' / d pose (3, 3), d pose' / d u (3, 3))."""
    c, s = math.cos(phi), math.sin(phi)
    dx, dy = float(increment[0]), float(increment[1])
    fp = np.array([[1.0, 0.0, -s * dx - c * dy], [0.0, 1.0, c * dx - s * dy], [0.0, 0.0, 1.0]])
    ej = exp_jacobian(u)
    fu = np.empty((3, 3))
    fu[0] = c * ej[0] - s * ej[1]
    fu[1] = s * ej[0] + c * ej[1]
    fu[2] = ej[2]
    return fp, fu

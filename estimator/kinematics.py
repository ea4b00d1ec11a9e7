r"""The exact count model: what each mouse reports for a body twist held over a frame.

Symbols (docs/model.md, "The measurement model"):
    v = (v_x, v_y) body velocity of the reference point, mm/s; omega, rad/s (CCW > 0)
    p_i  position of sensor i in the body frame C, mm
    psi_i  angle of sensor i's x axis in C, rad
    k_i = (1/r_x,i, 1/r_y,i)  counts per mm along the sensor's axes
    s_i = -1 if flip_y else +1  (evdev REL_Y grows towards the user)
    J = [[0, -1], [1, 0]]

The point of sensor i moves, seen in C, with the constant velocity u_i = v + omega J p_i,
and the sensor's frame turns with the body, so over a frame of length T it integrates
exactly

.. math::  d_i = R(-\psi_i)\,(v + \omega J p_i)\,T,\qquad
           z_i = \mathrm{diag}(k_{x,i},\ s_i k_{y,i})\, d_i .

The six counts are linear in the twist: z = H_v(theta) [v_x, v_y, omega]^T T with
H_v of shape (6, 3), rows ordered (s1 x, s1 y, s2 x, s2 y, s3 x, s3 y).

Calibration parameters per sensor, in the order used by the Jacobians:
``(k_x, k_y, psi, p_x, p_y)`` (counts/mm, counts/mm, rad, mm, mm): counts per mm rather
than mm per count so that the model is bilinear, not reciprocal.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from trimouse.estimator.params import RobotParams
from trimouse.estimator.records import N_SENSORS

J = np.array([[0.0, -1.0], [1.0, 0.0]])
CALIB_PER_SENSOR = ("k_x", "k_y", "psi", "p_x", "p_y")
N_CALIB_PER_SENSOR = len(CALIB_PER_SENSOR)


@dataclass(frozen=True)
class Geometry:
    """The parameters as arrays, for the hot path.

    positions_mm (3, 2), orientations_rad (3,), counts_per_mm (3, 2), y_signs (3,).
    """

    positions_mm: np.ndarray
    orientations_rad: np.ndarray
    counts_per_mm: np.ndarray
    y_signs: np.ndarray

    @classmethod
    def from_params(cls, params: RobotParams) -> Geometry:
        return cls(
            positions_mm=params.positions_mm(),
            orientations_rad=params.orientations_rad(),
            counts_per_mm=1.0 / params.resolutions_mm(),
            y_signs=params.y_signs(),
        )


def rotation(angle_rad: float) -> np.ndarray:
    """R(angle), shape (2, 2)."""
    c, s = np.cos(angle_rad), np.sin(angle_rad)
    return np.array([[c, -s], [s, c]])


def sensor_twist_matrix(geometry: Geometry, sensor_index: int) -> np.ndarray:
    """H_i, shape (2, 3): counts of sensor ``sensor_index`` (0-2) per unit (v_x, v_y, omega) T.

    .. math:: H_i = \\mathrm{diag}(k_x, s k_y)\\, R(-\\psi_i)\\, [I_2 \\mid J p_i]
    """
    p = geometry.positions_mm[sensor_index]
    a = np.hstack([np.eye(2), (J @ p)[:, None]])
    scale = np.diag(
        geometry.counts_per_mm[sensor_index] * np.array([1.0, geometry.y_signs[sensor_index]])
    )
    return scale @ rotation(-geometry.orientations_rad[sensor_index]) @ a


def twist_jacobian(geometry: Geometry) -> np.ndarray:
    """H_v, shape (6, 3): z = H_v @ (v_x, v_y, omega) * T. Also the Jacobian dz/d(twist T)."""
    return np.vstack([sensor_twist_matrix(geometry, i) for i in range(N_SENSORS)])


def twist_matrix(
    counts_per_mm: np.ndarray, orientations_rad: np.ndarray, y_signs: np.ndarray, jp: np.ndarray
) -> np.ndarray:
    """H_v (6, 3) at any calibration: counts per mm (3, 2), orientations (3,), y signs (3,)
    and J p_i (3, 2) = (-p_y, p_x) per sensor. The same matrix as :func:`twist_jacobian`,
    element by element (the EKF's form, and its kernel's, to the bit)."""
    c, s = np.cos(orientations_rad), np.sin(orientations_rad)
    kx = counts_per_mm[:, 0]
    ky = y_signs * counts_per_mm[:, 1]
    jx, jy = jp[:, 0], jp[:, 1]
    h = np.empty((N_SENSORS, 2, 3))
    # R(-psi) = [[c, s], [-s, c]] applied to [I | J p]
    h[:, 0, 0] = kx * c
    h[:, 0, 1] = kx * s
    h[:, 0, 2] = kx * (c * jx + s * jy)
    h[:, 1, 0] = -ky * s
    h[:, 1, 1] = ky * c
    h[:, 1, 2] = ky * (-s * jx + c * jy)
    return h.reshape(2 * N_SENSORS, 3)


def predicted_counts(geometry: Geometry, twist: np.ndarray, dt_s: float) -> np.ndarray:
    """Counts (raw, as the mice report) for ``twist`` (v_x, v_y, omega) held over ``dt_s``.

    Shape (6,) ordered (s1 x, s1 y, s2 x, s2 y, s3 x, s3 y); exact for constant twist.
    """
    return twist_jacobian(geometry) @ np.asarray(twist, dtype=float) * dt_s


def calibration_jacobian(geometry: Geometry, twist: np.ndarray, dt_s: float) -> np.ndarray:
    """dz/dtheta, shape (6, 15): theta = per sensor (k_x, k_y, psi, p_x, p_y), sensors 1-3.

    Block-diagonal in sensors: sensor i's counts depend only on its own parameters.

    .. math::
        \\partial z_i/\\partial k_x = (R(-\\psi)u\\,T)_x e_x,\\quad
        \\partial z_i/\\partial k_y = s (R(-\\psi)u\\,T)_y e_y,\\quad
        \\partial z_i/\\partial \\psi = -K R(-\\psi) J u\\,T,\\quad
        \\partial z_i/\\partial p = K R(-\\psi)\\,\\omega J\\,T
    """
    v = np.asarray(twist[:2], dtype=float)
    omega = float(twist[2])
    out = np.zeros((2 * N_SENSORS, N_CALIB_PER_SENSOR * N_SENSORS))
    for i in range(N_SENSORS):
        p = geometry.positions_mm[i]
        rot = rotation(-geometry.orientations_rad[i])
        k = geometry.counts_per_mm[i]
        sign = geometry.y_signs[i]
        scale = np.diag(k * np.array([1.0, sign]))
        u = v + omega * (J @ p)
        d = rot @ u * dt_s
        rows = slice(2 * i, 2 * i + 2)
        col = N_CALIB_PER_SENSOR * i
        out[rows, col + 0] = [d[0], 0.0]
        out[rows, col + 1] = [0.0, sign * d[1]]
        out[rows, col + 2] = -scale @ rot @ J @ u * dt_s
        out[rows, col + 3 : col + 5] = scale @ rot @ (omega * J) * dt_s
    return out


def counts_to_sensor_mm(geometry: Geometry, counts: np.ndarray) -> np.ndarray:
    """Raw counts (3, 2) -> displacement in each sensor's right-handed frame (3, 2), mm."""
    counts = np.asarray(counts, dtype=float).reshape(N_SENSORS, 2)
    out = counts / geometry.counts_per_mm
    out[:, 1] *= geometry.y_signs
    return out


def sensor_mm_to_counts(geometry: Geometry, displacement_mm: np.ndarray) -> np.ndarray:
    """Inverse of :func:`counts_to_sensor_mm`: (3, 2) mm in sensor frames -> raw counts."""
    d = np.array(displacement_mm, dtype=float).reshape(N_SENSORS, 2)
    d[:, 1] *= geometry.y_signs
    return d * geometry.counts_per_mm


def sensor_mm_to_body(geometry: Geometry, displacement_mm: np.ndarray) -> np.ndarray:
    """Sensor-frame displacements (3, 2) -> the same vectors in the body frame C (3, 2)."""
    d = np.asarray(displacement_mm, dtype=float).reshape(N_SENSORS, 2)
    return np.stack([rotation(geometry.orientations_rad[i]) @ d[i] for i in range(N_SENSORS)])


def twist_matrix_into(
    counts_per_mm: np.ndarray,
    orientations_rad: np.ndarray,
    y_signs: np.ndarray,
    jp_mm: np.ndarray,
    out: np.ndarray,
) -> None:
    """H_v (6, 3) of :func:`twist_jacobian` into ``out``, entry by entry.

    ``counts_per_mm`` (3, 2), ``orientations_rad`` (3,), ``y_signs`` (3,) and ``jp_mm``
    (3, 2) = J p_i: :math:`H_i = \\mathrm{diag}(k_x, s k_y)\\, R(-\\psi_i)\\, [I_2 \\mid J p_i]`
    written out. Plain arithmetic on scalars and arrays, so numba compiles this same
    function for the compiled kernels while numpy code can call it as is.
    """
    for i in range(N_SENSORS):
        c, s = math.cos(orientations_rad[i]), math.sin(orientations_rad[i])
        kx = counts_per_mm[i, 0]
        ky = y_signs[i] * counts_per_mm[i, 1]
        jx, jy = jp_mm[i, 0], jp_mm[i, 1]
        out[2 * i, 0] = kx * c
        out[2 * i, 1] = kx * s
        out[2 * i, 2] = kx * (c * jx + s * jy)
        out[2 * i + 1, 0] = -ky * s
        out[2 * i + 1, 1] = ky * c
        out[2 * i + 1, 2] = ky * (-s * jx + c * jy)

"""The unknowns of the least squares: their layout, scales, and conversions to parameters.

The vector u holds per sensor (ln k_x, ln k_y, psi, x, y) relative to the starting
parameters' resolutions (:data:`PARAM_NAMES`, the first :data:`N_MAIN`), then per run
and sensor the run effect g (a log scale of both of that sensor's resolutions).
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
from trimouse.estimator import kinematics
from trimouse.estimator.params import RobotParams
from trimouse.estimator.records import N_SENSORS

PER_SENSOR = ("res_x", "res_y", "psi", "x", "y")
PARAM_NAMES = tuple(f"{n}{i}" for i in range(1, N_SENSORS + 1) for n in PER_SENSOR)
N_MAIN = len(PARAM_NAMES)
# Tolerances the parameters are wanted to (relative res, rad, mm): "undetermined" means the
# runs leave a parameter (or combination) more uncertain than UNDETERMINED_FACTOR of these.
TOLERANCE = np.array([0.003, 0.003, math.radians(0.1), 0.5, 0.5] * N_SENSORS)
# The weak prior's stds towards the start: it only holds what the runs do not determine.
PRIOR = np.array([0.5, 0.5, math.radians(20.0), 100.0, 100.0] * N_SENSORS)
# Forward-difference steps of the Jacobian: the parameters', then the run effects'.
STEP = np.array([1e-6, 1e-6, 1e-6, 1e-5, 1e-5] * N_SENSORS)
G_STEP = 1e-6


def geometry(u: np.ndarray, base: RobotParams, g: np.ndarray | None = None) -> kinematics.Geometry:
    """The count model's geometry at ``u``, with one run's effects ``g`` when given."""
    th = u[:N_MAIN].reshape(N_SENSORS, len(PER_SENSOR))
    k0 = 1.0 / base.resolutions_mm()
    k = k0 * np.exp(th[:, 0:2])
    if g is not None:
        k = k * np.exp(g)[:, None]
    return kinematics.Geometry(
        positions_mm=th[:, 3:5].copy(),
        orientations_rad=th[:, 2].copy(),
        counts_per_mm=k,
        y_signs=base.y_signs(),
    )


def start_vector(params: RobotParams) -> np.ndarray:
    """The first :data:`N_MAIN` unknowns at ``params`` (relative resolutions 0)."""
    out = []
    for s in params.sensors:
        out += [0.0, 0.0, s.orientation_rad, s.x_mm, s.y_mm]
    return np.array(out, dtype=float)


def physical(u: np.ndarray, base: RobotParams) -> np.ndarray:
    """The 15 physical values at ``u``: res mm/count, psi rad, x mm, y mm per sensor."""
    th = u[:N_MAIN].reshape(N_SENSORS, len(PER_SENSOR)).copy()
    res = base.resolutions_mm() * np.exp(-th[:, 0:2])
    th[:, 0:2] = res
    return th.ravel()


def param_vector(params: RobotParams) -> np.ndarray:
    """The 15 physical values (res_x, res_y, psi, x, y per sensor) of ``params``."""
    out = []
    for s in params.sensors:
        out += [s.res_x_mm, s.res_y_mm, s.orientation_rad, s.x_mm, s.y_mm]
    return np.array(out, dtype=float)


def to_params(values: np.ndarray, std: np.ndarray, base: RobotParams) -> RobotParams:
    """``base`` with the physical ``values`` and their ``std`` (nan: no std written)."""
    sensors = []
    for i, s in enumerate(base.sensors):
        v = values[5 * i : 5 * i + 5]
        e = std[5 * i : 5 * i + 5]

        def _s(x: float) -> float | None:
            return None if not np.isfinite(x) else float(x)

        sensors.append(
            replace(
                s,
                res_x_mm=float(v[0]),
                res_y_mm=float(v[1]),
                orientation_rad=float(v[2]),
                x_mm=float(v[3]),
                y_mm=float(v[4]),
                res_x_mm_std=_s(e[0]),
                res_y_mm_std=_s(e[1]),
                orientation_rad_std=_s(e[2]),
                x_mm_std=_s(e[3]),
                y_mm_std=_s(e[4]),
            )
        )
    return replace(base, sensors=tuple(sensors), name=f"{base.name or 'robot'}-calibrated")  # type: ignore[arg-type]

"""What a simulated sensor sees of its own motion, in raw counts.

Each model is off in :meth:`SimConfig.perfect`: the resolution modulated by floor height,
an Ornstein-Uhlenbeck process in the sensor's own travelled distance, and stepped at a
configured time; noise as a random walk whose variance grows with distance; the faults of
:mod:`devices.simulator.faults`. Raw counts are as evdev gives them:
``(d_x / r_x, s_i d_y / r_y)``, ``s_i = -1`` when ``flip_y``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
from trimouse.devices.simulator.faults import (
    FaultConfig,
    FaultInterval,
    FaultKind,
    ResolutionStep,
    apply_faults,
)
from trimouse.devices.simulator.floor import Surface
from trimouse.estimator.params import SensorParams


def ou_in_distance(dist_mm: np.ndarray, std: float, corr_mm: float,
                   rng: np.random.Generator) -> np.ndarray:
    """A stationary Ornstein-Uhlenbeck process (std, correlation length) at distances."""
    if std <= 0.0:
        return np.zeros_like(dist_mm)
    spacing = min(1.0, corr_mm / 20.0)
    n = int(math.ceil((dist_mm[-1] if dist_mm.size else 0.0) / spacing)) + 2
    rho = math.exp(-spacing / corr_mm)
    eps = rng.normal(size=n) * std * math.sqrt(1.0 - rho * rho)
    eps[0] = rng.normal() * std
    # scipy.signal takes a while to import and only the height model needs it
    from scipy.signal import lfilter

    grid = lfilter([1.0], [1.0, -rho], eps)
    return np.interp(dist_mm, np.arange(n) * spacing, grid)


def resolution_factor(dist_mm: np.ndarray, t_mid: np.ndarray, duration_s: float, sensor: int,
                      surface: Surface, steps: Sequence[ResolutionStep],
                      rng: np.random.Generator) -> tuple[np.ndarray, list[FaultInterval]]:
    """The factor on the sensor's resolutions at each fine step (floor height, then the
    resolution steps), and the steps as fault intervals to the end of the run."""
    factor = 1.0 + ou_in_distance(dist_mm, surface.height_std_frac, surface.height_corr_mm, rng)
    stepped: list[FaultInterval] = []
    for st in steps:
        if st.sensor == sensor:
            factor = np.where(t_mid >= st.t_s, factor * (1.0 + st.fraction), factor)
            stepped.append(FaultInterval(sensor, st.t_s, duration_s, FaultKind.RESOLUTION_STEP))
    return factor, stepped


def sensed_counts(steps_mm: np.ndarray, t_mid: np.ndarray, dt: float, duration_s: float,
                  sensor: SensorParams, sensor_id: int, surface: Surface, faults: FaultConfig,
                  rngs: dict[str, np.random.Generator]) -> tuple[np.ndarray, list[FaultInterval]]:
    """Raw count-space motion (n, 2) of the sensor over each fine step, from its true motion
    ``steps_mm`` (n, 2) in its own frame, and the faults that fell on it."""
    step_len = np.hypot(steps_mm[:, 0], steps_mm[:, 1])
    dist = np.cumsum(step_len) - 0.5 * step_len  # travelled distance at each step's middle
    meas = steps_mm.copy()
    noise = rngs["noise"].normal(size=meas.shape)  # drawn always: streams stay aligned
    if surface.noise_mm2_per_mm > 0.0:
        meas += noise * np.sqrt(surface.noise_mm2_per_mm * step_len)[:, None]
    factor, fault_list = resolution_factor(dist, t_mid, duration_s, sensor_id, surface,
                                           faults.resolution_steps, rngs["height"])
    fault_list += apply_faults(meas, step_len, t_mid, dt, duration_s, sensor_id,
                               surface.max_speed_mm_s, faults, rngs)
    counts_inc = meas / (np.array([sensor.res_x_mm, sensor.res_y_mm])[None, :] * factor[:, None])
    counts_inc[:, 1] *= sensor.y_sign
    return counts_inc, fault_list

"""Shared arithmetic of the simulator's tests: a run's counts against its truth."""

from __future__ import annotations

import numpy as np
from trimouse.devices.simulator import SimulationResult
from trimouse.estimator.records import Report

MIXED = (125.0, 500.0, 1000.0)  # poll rates (Hz) of three mice on different clocks


def true_resolution(result: SimulationResult, sensor: int) -> np.ndarray:
    """The sensor's true resolutions (mm/count), x and y."""
    sp = result.true_params.sensors[sensor - 1]
    return np.array([sp.res_x_mm, sp.res_y_mm])


def raw_counts(result: SimulationResult, sensor: int, travel_mm: np.ndarray) -> np.ndarray:
    """Sensor-frame mm -> raw counts by the true parameters (flip_y on y)."""
    sp = result.true_params.sensors[sensor - 1]
    return np.asarray(travel_mm) / true_resolution(result, sensor) * np.array([1.0, sp.y_sign])


def report_sums(result: SimulationResult) -> np.ndarray:
    """The sum of each sensor's reports, (3, 2) counts."""
    sums = np.zeros((3, 2), dtype=np.int64)
    for item in result.reports:
        if isinstance(item, Report):
            sums[item.sensor - 1] += (item.dx, item.dy)
    return sums


def counts_in(result: SimulationResult, sensor: int, t0: float, t1: float) -> np.ndarray:
    """What each poll of the sensor in ``(t0, t1]`` sent, (M, 2) counts."""
    truth = result.sensors[sensor - 1]
    mask = (truth.poll_times_s > t0) & (truth.poll_times_s <= t1)
    return truth.poll_counts[mask]


def ideal_in(result: SimulationResult, sensor: int, t0: float, t1: float) -> np.ndarray:
    """The true travel between the sensor's polls in ``(t0, t1]`` as raw counts, (M, 2)."""
    truth = result.sensors[sensor - 1]
    mask = (truth.poll_times_s > t0) & (truth.poll_times_s <= t1)
    travel = np.diff(truth.poll_true_travel_mm, axis=0, prepend=np.zeros((1, 2)))[mask]
    return raw_counts(result, sensor, travel)

"""The simulator's floor models (devices/simulator/floor.py, sensor_model.py, true_robot.py):
height modulation, distance noise and the true robot drawn off nominal.

GIVEN / WHEN / THEN, seeded, no timing.
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
from simulated_counts import true_resolution
from trimouse.devices.simulator import (
    MOUNT_TYPICAL,
    SURFACES,
    MountErrors,
    SimConfig,
    draw_true_params,
    simulate,
)
from trimouse.estimator.params import to_thesis_view


def test_floor_height_modulation_is_correlated_along_the_path() -> None:
    # GIVEN the carpet's height modulation alone (3 %, 300 mm correlation), a 2000 mm run
    surface = replace(SURFACES["carpet"], res_std_frac=0.0, noise_mm2_per_mm=0.0)
    config = SimConfig.perfect(surface=surface)
    result = simulate("straight", config, seed=17)
    # WHEN the local scale (reported counts / ideal counts) is taken over 25 mm windows
    truth = result.sensors[0]  # sensor 1 travels along its x axis
    travel = truth.poll_true_travel_mm[:, 0]
    edges = np.arange(100.0, travel[-1] - 100.0, 25.0)
    idx = np.searchsorted(travel, edges)
    counts = np.cumsum(truth.poll_counts[:, 0])[idx]
    ideal = travel[idx] / true_resolution(result, 1)[0]
    scale = np.diff(counts) / np.diff(ideal) - 1.0
    # THEN it varies by about the configured 3 % and is strongly correlated window to window
    assert 0.005 < scale.std() < 0.08
    z = scale - scale.mean()
    lag1 = float(np.dot(z[:-1], z[1:]) / np.dot(z, z))
    assert lag1 > 0.8  # exp(-25/300) = 0.92; white noise would give ~0


def test_distance_noise_variance_grows_with_distance() -> None:
    # GIVEN only the distance noise (variance 0.01 mm^2 per mm per axis), a 2000 mm run
    q = 0.01
    config = SimConfig.perfect(surface=replace(SURFACES["perfect"], noise_mm2_per_mm=q))
    result = simulate("straight", config, seed=19)
    truth = result.sensors[0]  # sensor 1 travels along its x axis: y sees only the noise
    res_y = true_resolution(result, 1)[1]
    error_mm = -truth.poll_measured_counts[:, 1] * res_y - truth.poll_true_travel_mm[:, 1]
    travel = np.hypot(*truth.poll_true_travel_mm.T)
    for window_mm in (10.0, 40.0):
        idx = np.searchsorted(travel, np.arange(0.0, travel[-1], window_mm))
        steps = np.diff(error_mm[idx])
        # THEN the error over disjoint windows is a random walk: std sqrt(q * window)
        assert steps.std() == pytest.approx(math.sqrt(q * window_mm), rel=0.25)


def test_true_parameters_are_drawn_off_nominal_within_the_surface_spread() -> None:
    carpet = SURFACES["carpet"]
    nominal = SimConfig().nominal
    ratios, remainders = [], []
    for seed in range(100):
        true = draw_true_params(nominal, MOUNT_TYPICAL, carpet, np.random.default_rng(seed))
        ratios += [s.res_x_mm / n.res_x_mm - 1.0 for s, n in
                   zip(true.sensors, nominal.sensors, strict=True)]
        remainders += list(to_thesis_view(true).axis_remainder_rad)
    ratios = np.array(ratios)
    assert np.abs(ratios).max() <= carpet.res_clip_frac + 1e-12
    assert ratios.std() == pytest.approx(carpet.res_std_frac, rel=0.2)
    assert np.std(remainders) == pytest.approx(MOUNT_TYPICAL.axis_std_rad, rel=0.2)
    perfect = draw_true_params(nominal, MountErrors(), SURFACES["perfect"],
                               np.random.default_rng(0))
    assert perfect.sensors == nominal.sensors


def test_the_smooth_floor_leaves_the_mice_only_their_own_errors() -> None:
    # GIVEN the same 2000 mm run on the smooth floor and on the flat one
    for surface, exact in (("smooth", True), ("flat", False)):
        result = simulate("straight", SimConfig.for_surface(surface), seed=23)
        for i, truth in enumerate(result.sensors):
            sensor = result.true_params.sensors[i]
            # WHEN each sensor's count-space travel is taken back to mm at its resolution
            back_mm = truth.measured_counts * np.array([sensor.res_x_mm,
                                                       sensor.y_sign * sensor.res_y_mm])
            error_mm = float(np.abs(back_mm - truth.true_travel_mm).max())
            # THEN on the smooth floor it is the true travel (no ripple, no texture: what
            # is left is the mice's readout), on the flat one it is not
            if exact:
                assert error_mm < 1e-9 * float(np.abs(truth.true_travel_mm).max())
            else:
                assert error_mm > 0.05

"""The simulator's motion (devices/simulator/) against closed forms from the geometry.

GIVEN / WHEN / THEN, seeded, no timing. The closed forms here are written from the geometry,
not from :mod:`estimator.kinematics`; that module appears only as the thing checked
against the simulator's own fine integration.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from simulated_counts import MIXED
from trimouse.devices.simulator import (
    MotionConfig,
    Scenario,
    SimConfig,
    arc,
    simulate,
)
from trimouse.estimator import kinematics


def _rotate(angle: float, v: np.ndarray) -> np.ndarray:
    c, s = math.cos(angle), math.sin(angle)
    return np.array([c * v[0] - s * v[1], s * v[0] + c * v[1]])


def test_pure_spin_moves_each_sensor_tangentially_by_radius_times_angle() -> None:
    # GIVEN a mis-mounted robot spinning 4 pi about its reference point
    result = simulate("spin", SimConfig.perfect(mount=SimConfig().mount), seed=8)
    angle = 4.0 * math.pi
    assert result.final_pose[2] == pytest.approx(angle, abs=1e-9)
    for truth, sp in zip(result.sensors, result.true_params.sensors, strict=True):
        radius = math.hypot(sp.x_mm, sp.y_mm)
        # the tangent (CCW) at the sensor, seen in the sensor's frame
        tangent = math.atan2(sp.y_mm, sp.x_mm) + math.pi / 2.0 - sp.orientation_rad
        expected = radius * angle * np.array([math.cos(tangent), math.sin(tangent)])
        # THEN its travel in its own frame is Ra * angle along that tangent
        np.testing.assert_allclose(truth.true_travel_mm, expected, rtol=0, atol=1e-6 * radius)


def test_straight_line_travel_is_the_displacement_rotated_into_the_sensor() -> None:
    # GIVEN a 1000 mm run along sensor 3's nominal x axis
    result = simulate("calib-trans-3", SimConfig.perfect(mount=SimConfig().mount), seed=9)
    psi3 = result.nominal_params.sensors[2].orientation_rad
    displacement = 1000.0 * np.array([math.cos(psi3), math.sin(psi3)])
    np.testing.assert_allclose(result.final_pose[:2], displacement, atol=1e-9)
    for truth, sp in zip(result.sensors, result.true_params.sensors, strict=True):
        # THEN each sensor travels d = R(-psi) * displacement
        np.testing.assert_allclose(truth.true_travel_mm, _rotate(-sp.orientation_rad, displacement),
                                   atol=1e-8)


def test_arc_ends_where_the_circle_says() -> None:
    # GIVEN a quarter circle of radius 800 mm turning left, moving along body +x
    scenario = Scenario("q", (arc(800.0, math.pi / 2.0),))
    result = simulate(scenario, SimConfig.perfect(), seed=0)
    # THEN it ends at (R, R) heading +90 deg
    np.testing.assert_allclose(result.final_pose, [800.0, 800.0, math.pi / 2.0], atol=1e-7)


def test_umbmark_square_returns_to_the_start() -> None:
    result = simulate("umbmark-cw", SimConfig.perfect(), seed=0)
    np.testing.assert_allclose(result.final_pose, [0.0, 0.0, -2.0 * math.pi], atol=1e-7)
    corners = result.truth_array()
    assert corners[:, 2].min() == pytest.approx(-4000.0, abs=1e-6)  # clockwise: to -y
    assert corners[:, 1].max() == pytest.approx(4000.0, abs=1e-6)
    assert corners[-1, 0] == pytest.approx(result.duration_s)


def test_profiles_respect_speed_and_acceleration_limits() -> None:
    motion = MotionConfig(speed_mm_s=350.0, accel_mm_s2=400.0, turn_rate_deg_s=60.0,
                          turn_accel_deg_s2=120.0)
    result = simulate("random", SimConfig.perfect(motion=motion), seed=13)
    t = np.arange(0.0, result.duration_s, 1e-3)
    twist = result.plan.twist_at(t)
    speed = np.hypot(twist[:, 0], twist[:, 1])
    assert speed.max() <= 350.0 + 1e-9
    assert np.abs(twist[:, 2]).max() <= math.radians(60.0) + 1e-9
    accel = np.abs(np.diff(speed)) / 1e-3
    assert accel.max() <= 400.0 * 1.01


# ---------------------------------------------------------------------------- cross-check


@pytest.mark.parametrize("scenario", ["arc", "random"])
def test_kinematics_model_agrees_with_the_simulator_on_constant_twist(scenario: str) -> None:
    # GIVEN ideal sensors on a mis-mounted robot, the model fed with the TRUE parameters
    result = simulate(scenario, SimConfig.perfect(mount=SimConfig().mount).with_rates(MIXED),
                      seed=21)
    geometry = kinematics.Geometry.from_params(result.true_params)
    checked = 0
    for t_from, t_to, twist in result.plan.cruise_windows():
        for truth in result.sensors:
            polls = truth.poll_sample_times_s  # the instants the sensor was read
            inside = np.flatnonzero((polls >= t_from) & (polls <= t_to))
            if inside.size < 3:
                continue
            rows = slice(2 * truth.sensor - 2, 2 * truth.sensor)
            # WHEN the model predicts the counts over each poll window of the cruise
            per_second = kinematics.predicted_counts(geometry, twist, 1.0)[rows]
            windows = np.diff(polls[inside])
            pred = windows[:, None] * per_second[None, :]
            # THEN the simulator's count-space travel matches to integration accuracy ...
            got = np.diff(truth.poll_measured_counts[inside], axis=0)
            np.testing.assert_allclose(got, pred, rtol=1e-6, atol=1e-6)
            # ... and its integer reports are the prediction within quantisation
            assert np.all(np.abs(truth.poll_counts[inside[1:]] - pred) < 2.0)
            checked += windows.size
    assert checked > 1000

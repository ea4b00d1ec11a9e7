"""The count model against independent computations: a fine integration of the rigid
motion, finite differences, and the closed forms of SE(2)."""

from __future__ import annotations

import math

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from trimouse.estimator import se2
from trimouse.estimator.kinematics import (
    Geometry,
    calibration_jacobian,
    counts_to_sensor_mm,
    predicted_counts,
    sensor_mm_to_counts,
    twist_jacobian,
)
from trimouse.estimator.params import (
    RobotParams,
    SensorParams,
    ThesisSensor,
    ThesisView,
    from_thesis_view,
    nominal,
    to_thesis_view,
)


def off_nominal_params(rng: np.random.Generator) -> RobotParams:
    sensors = []
    for k in range(3):
        angle = math.radians(90 + 120 * k) + rng.normal(0, 0.05)
        radius = 60 * (1 + rng.normal(0, 0.03))
        sensors.append(
            SensorParams(
                x_mm=radius * math.cos(angle) + rng.normal(0, 2),
                y_mm=radius * math.sin(angle) + rng.normal(0, 2),
                orientation_rad=math.radians(120 * k) + rng.normal(0, 0.03),
                res_x_mm=0.0635 * (1 + rng.normal(0, 0.1)),
                res_y_mm=0.0635 * (1 + rng.normal(0, 0.1)),
                flip_y=bool(k != 1),
            )
        )
    return RobotParams(sensors=tuple(sensors))


def integrate_sensor_travel(params: RobotParams, twist: np.ndarray, dt_s: float, steps: int):
    """Each sensor's displacement in its own rotating frame, by summing the rigid motion of
    its point in the field frame over ``steps`` sub-steps (midpoint rule on the frame angle).
    Independent of estimator.kinematics: it moves the body with the SE(2) exponential."""
    out = np.zeros((3, 2))
    times = np.linspace(0.0, dt_s, steps + 1)
    poses = np.array([se2.exp(np.asarray(twist) * t) for t in times])  # start pose = identity
    for i, s in enumerate(params.sensors):
        c, sn = np.cos(poses[:, 2]), np.sin(poses[:, 2])
        px = poses[:, 0] + c * s.x_mm - sn * s.y_mm
        py = poses[:, 1] + sn * s.x_mm + c * s.y_mm
        step = np.stack([np.diff(px), np.diff(py)], axis=1)
        frame_angle = 0.5 * (poses[1:, 2] + poses[:-1, 2]) + s.orientation_rad
        ca, sa = np.cos(frame_angle), np.sin(frame_angle)
        out[i, 0] = np.sum(ca * step[:, 0] + sa * step[:, 1])
        out[i, 1] = np.sum(-sa * step[:, 0] + ca * step[:, 1])
    return out


def test_count_model_matches_fine_integration_of_rigid_motion():
    # GIVEN off-nominal geometry and several constant twists, some with large rotations
    rng = np.random.default_rng(7)
    for _ in range(6):
        params = off_nominal_params(rng)
        geometry = Geometry.from_params(params)
        twist = np.array([rng.normal(0, 400), rng.normal(0, 400), rng.normal(0, 3)])
        dt = 0.05
        # WHEN the motion is integrated finely (Richardson-extrapolated midpoint rule)
        coarse = integrate_sensor_travel(params, twist, dt, 4000)
        fine = integrate_sensor_travel(params, twist, dt, 8000)
        travel = fine + (fine - coarse) / 3.0
        integrated = sensor_mm_to_counts(geometry, travel).reshape(6)
        # THEN the exact model's counts agree to 1e-9 relative
        model = predicted_counts(geometry, twist, dt)
        scale = np.max(np.abs(integrated))
        assert np.max(np.abs(model - integrated)) / scale <= 1e-9


def test_rel_y_sign_convention_of_evdev_mice():
    # GIVEN sensor 1 of the nominal robot (x axis along body +x, y axis along body +y)
    # and an ordinary USB mouse (flip_y: REL_Y grows towards the user)
    geometry = Geometry.from_params(nominal(60.0, 400.0))
    # WHEN the robot moves forward along its +y axis (away from the user, for the mouse)
    counts = predicted_counts(geometry, np.array([0.0, 100.0, 0.0]), 1.0).reshape(3, 2)
    # THEN sensor 1 reports negative REL_Y, like a desk mouse pushed forward
    assert counts[0, 1] < 0 and abs(counts[0, 0]) < 1e-9
    assert math.isclose(counts[0, 1], -100.0 / 0.0635, rel_tol=1e-12)
    # and the raw counts convert back to +100 mm along the sensor's y axis
    assert np.allclose(counts_to_sensor_mm(geometry, counts)[0], [0.0, 100.0])


def test_pure_rotation_moves_each_sensor_tangentially_by_radius_times_angle():
    geometry = Geometry.from_params(nominal(60.0, 400.0, flip_y=False))
    counts = predicted_counts(geometry, np.array([0.0, 0.0, 1.0]), math.pi / 2).reshape(3, 2)
    travel = counts_to_sensor_mm(geometry, counts)
    # x axes are tangential clockwise: a CCW turn moves every sensor along its -x
    assert np.allclose(travel[:, 0], -60.0 * math.pi / 2)
    assert np.allclose(travel[:, 1], 0.0, atol=1e-9)


def finite_difference(fun, x0: np.ndarray, step: float) -> np.ndarray:
    cols = []
    for j in range(len(x0)):
        e = np.zeros_like(x0)
        e[j] = step
        cols.append((fun(x0 + e) - fun(x0 - e)) / (2 * step))
    return np.stack(cols, axis=1)


def geometry_from_theta(theta: np.ndarray, y_signs: np.ndarray) -> Geometry:
    t = theta.reshape(3, 5)
    return Geometry(
        positions_mm=t[:, 3:5].copy(),
        orientations_rad=t[:, 2].copy(),
        counts_per_mm=t[:, 0:2].copy(),
        y_signs=y_signs,
    )


def test_calibration_jacobian_against_finite_differences():
    rng = np.random.default_rng(3)
    for _ in range(5):
        geometry = Geometry.from_params(off_nominal_params(rng))
        theta = np.hstack(
            [
                geometry.counts_per_mm,
                geometry.orientations_rad[:, None],
                geometry.positions_mm,
            ]
        ).reshape(-1)
        twist = np.array([rng.normal(0, 300), rng.normal(0, 300), rng.normal(0, 2)])
        dt = 0.008

        def counts_of(th, twist=twist, signs=geometry.y_signs, dt=dt):
            return predicted_counts(geometry_from_theta(th, signs), twist, dt)

        numeric = finite_difference(counts_of, theta, 1e-6)
        analytic = calibration_jacobian(geometry, twist, dt)
        assert np.allclose(analytic, numeric, rtol=1e-6, atol=1e-6)


def test_twist_jacobian_is_linear_map_of_counts():
    rng = np.random.default_rng(4)
    geometry = Geometry.from_params(off_nominal_params(rng))
    twist = np.array([120.0, -40.0, 0.7])
    numeric = finite_difference(lambda tw: predicted_counts(geometry, tw, 1.0), twist, 1e-3)
    assert np.allclose(twist_jacobian(geometry), numeric, rtol=1e-9, atol=1e-9)


def test_se2_exp_against_fine_integration():
    twist = np.array([300.0, -120.0, 2.5])
    t = 0.4
    steps = 200000
    dt = t / steps
    phi = np.arange(steps) * 2.5 * dt + 0.5 * 2.5 * dt  # midpoint headings
    x = np.sum(np.cos(phi) * 300 * dt - np.sin(phi) * -120 * dt)
    y = np.sum(np.sin(phi) * 300 * dt + np.cos(phi) * -120 * dt)
    assert np.allclose(se2.exp(twist * t), [x, y, 1.0], rtol=1e-9, atol=1e-7)


finite = st.floats(min_value=-500.0, max_value=500.0, allow_nan=False)
angles = st.floats(min_value=-3.0, max_value=3.0, allow_nan=False)


@settings(max_examples=200, deadline=None)
@given(finite, finite, angles)
def test_se2_exp_log_round_trip(ux, uy, theta):
    xi = np.array([ux, uy, theta])
    assert np.allclose(se2.log(se2.exp(xi)), xi, rtol=1e-9, atol=1e-9)


@settings(max_examples=100, deadline=None)
@given(finite, finite, angles, finite, finite, angles)
def test_se2_compose_between_round_trip(x, y, phi, dx, dy, dphi):
    pose = np.array([x, y, phi])
    inc = np.array([dx, dy, dphi])
    assert np.allclose(se2.between(pose, se2.compose(pose, inc)), inc, atol=1e-9)


radius = st.floats(min_value=10.0, max_value=300.0)
delta = st.floats(min_value=-0.3, max_value=0.3)
res = st.floats(min_value=0.005, max_value=0.2)


@settings(max_examples=100, deadline=None)
@given(st.lists(st.tuples(radius, delta, res, res), min_size=3, max_size=3))
def test_thesis_view_round_trip(values):
    view = ThesisView(sensors=tuple(ThesisSensor(*v) for v in values))
    back = to_thesis_view(from_thesis_view(view))
    assert back.exact
    for a, b in zip(view.sensors, back.sensors, strict=True):
        assert math.isclose(a.radius_mm, b.radius_mm, rel_tol=1e-12)
        assert math.isclose(a.delta_rad, b.delta_rad, abs_tol=1e-12)
        assert (a.res_x_mm, a.res_y_mm) == (b.res_x_mm, b.res_y_mm)


@settings(max_examples=100, deadline=None)
@given(st.lists(st.tuples(radius, delta, delta), min_size=3, max_size=3))
def test_general_view_round_trip_keeps_axis_remainder(values):
    sensors = []
    for k, (r, pos_angle, axis_extra) in enumerate(values):
        angle = math.radians(90 + 120 * k) + pos_angle
        sensors.append(
            SensorParams(
                x_mm=r * math.cos(angle),
                y_mm=r * math.sin(angle),
                orientation_rad=angle - math.pi / 2 + axis_extra,
                res_x_mm=0.05,
                res_y_mm=0.06,
            )
        )
    params = RobotParams(sensors=tuple(sensors))
    view = to_thesis_view(params)
    assert np.allclose(view.axis_remainder_rad, [v[2] for v in values], atol=1e-12)
    back = from_thesis_view(view)
    assert np.allclose(back.positions_mm(), params.positions_mm(), atol=1e-9)
    turn = back.orientations_rad() - params.orientations_rad()
    assert np.allclose(np.angle(np.exp(1j * turn)), 0.0, atol=1e-12)  # equal modulo 2 pi


def test_thesis_disorientation_is_clockwise_along_the_circle():
    # The thesis's eq. 19 puts sensor 1 at (Ra sin d, Ra cos d): a positive delta moves it
    # clockwise (towards +x) and turns its axes with it.
    d = 0.1
    params = from_thesis_view(
        (ThesisSensor(60, d, 0.05, 0.05),) + (ThesisSensor(60, 0, 0.05, 0.05),) * 2
    )
    s1 = params.sensors[0]
    assert math.isclose(s1.x_mm, 60 * math.sin(d), rel_tol=1e-12)
    assert math.isclose(s1.y_mm, 60 * math.cos(d), rel_tol=1e-12)
    assert math.isclose(s1.orientation_rad, -d, rel_tol=1e-12)


def test_se2_left_jacobian_is_accurate_across_the_series_switch():
    # (1 - cos t)/t computed directly loses ~1e-4 relative accuracy just above 1e-6;
    # reference: its Taylor series sum_k (-1)^(k+1) t^(2k-1)/(2k)!, summed exactly (fsum)
    for theta in (3e-7, 9.9e-7, 1.01e-6, 3e-6, 1e-5, 1e-3, 0.5, 3.0):
        terms = [
            (-1) ** (k + 1) * theta ** (2 * k - 1) / math.factorial(2 * k) for k in range(1, 30)
        ]
        exact = math.fsum(terms)
        got = se2.left_jacobian(theta)[1, 0]
        assert abs(got - exact) <= 1e-14 * abs(exact), (theta, got, exact)

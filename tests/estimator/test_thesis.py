"""The thesis's algorithm (estimator.thesis): where it is exact, and how far it departs.

Counts come from the exact count model (estimator.kinematics), so every departure measured
here is the thesis's own approximation, not the data's.
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from trimouse.estimator import se2
from trimouse.estimator.factory import make_estimator
from trimouse.estimator.kinematics import Geometry, predicted_counts
from trimouse.estimator.method_types import Decision, Gate, Method
from trimouse.estimator.params import (
    RobotParams,
    SensorParams,
    ThesisSensor,
    ThesisView,
    from_thesis_view,
    nominal,
    to_thesis_view,
)
from trimouse.estimator.records import Frame
from trimouse.estimator.thesis import (
    DISTANCE_PAIRS,
    ResolutionAxes,
    ThesisOdometry,
    UnresolvedFaults,
    sensor_distances_mm,
)

DT_S = 0.0025  # the thesis's 400 frames/s
ALL = np.ones(3, dtype=bool)

radius = st.floats(50.0, 70.0)
delta = st.floats(-0.1, 0.1)
resolution = st.floats(0.025, 0.035)  # 0.0254 mm/count = 1000 CPI ... ~730 CPI
thesis_sensor = st.builds(ThesisSensor, radius, delta, resolution, resolution)
thesis_view = st.tuples(thesis_sensor, thesis_sensor, thesis_sensor)


def frame(counts: np.ndarray, k: int = 0, present: np.ndarray = ALL, dt_s: float = DT_S) -> Frame:
    return Frame(k * dt_s, (k + 1) * dt_s, np.asarray(counts, dtype=float).reshape(3, 2), present)


def counts_for(params: RobotParams, twist: tuple[float, float, float], dt_s: float = DT_S):
    return predicted_counts(Geometry.from_params(params), np.array(twist), dt_s).reshape(3, 2)


def centroid_params(rng: np.random.Generator) -> RobotParams:
    """Off-nominal sensors whose centroid is the reference point, axes tangential/radial."""
    angles = np.radians([90.0, 210.0, 330.0]) + rng.uniform(-0.1, 0.1, 3)
    pos = rng.uniform(50.0, 70.0, 3)[:, None] * np.c_[np.cos(angles), np.sin(angles)]
    pos -= pos.mean(axis=0)
    sensors = tuple(
        SensorParams(
            x_mm=float(x),
            y_mm=float(y),
            orientation_rad=math.atan2(y, x) - math.pi / 2,
            res_x_mm=float(rng.uniform(0.025, 0.035)),
            res_y_mm=float(rng.uniform(0.025, 0.035)),
        )
        for x, y in pos
    )
    params = RobotParams(sensors=sensors)  # type: ignore[arg-type]
    assert to_thesis_view(params).exact
    return params


# ---------------------------------------------------------------- parameters and conventions


@settings(max_examples=50, deadline=None)
@given(thesis_view)
def test_thesis_view_round_trip_and_the_thesis_positions(sensors):
    # GIVEN the thesis's twelve parameters, WHEN converted to the general view and back
    params = from_thesis_view(sensors)
    back = to_thesis_view(params)
    odo = ThesisOdometry(params)
    # THEN they come back exactly, and the odometry uses exactly them
    assert back.exact
    for got, want in zip(back.sensors, sensors, strict=True):
        assert got.radius_mm == pytest.approx(want.radius_mm, abs=1e-12)
        assert got.delta_rad == pytest.approx(want.delta_rad, abs=1e-12)
        assert (got.res_x_mm, got.res_y_mm) == (want.res_x_mm, want.res_y_mm)
    # and the positions are the thesis's eqs. 19, 21, 23 (delta clockwise positive)
    (r1, d1), (r2, d2), (r3, d3) = ((s.radius_mm, s.delta_rad) for s in sensors)
    want_pos = [
        (r1 * math.sin(d1), r1 * math.cos(d1)),
        (-r2 * math.cos(math.pi / 6 - d2), -r2 * math.sin(math.pi / 6 - d2)),
        (r3 * math.cos(math.pi / 6 + d3), -r3 * math.sin(math.pi / 6 + d3)),
    ]
    np.testing.assert_allclose(odo.positions_mm, want_pos, atol=1e-12)
    np.testing.assert_allclose(params.positions_mm(), want_pos, atol=1e-12)


@settings(max_examples=50, deadline=None)
@given(thesis_view)
def test_distances_of_eqs_27_32_equal_the_positions_distances(sensors):
    view = ThesisView(sensors=sensors)
    pos = from_thesis_view(view).positions_mm()
    want = [np.linalg.norm(pos[i] - pos[j]) for i, j in DISTANCE_PAIRS]
    np.testing.assert_allclose(sensor_distances_mm(view), want, rtol=1e-13)


def test_a_ccw_spin_gives_positive_phi():
    # GIVEN the nominal robot, WHEN it spins counter-clockwise for 100 frames
    params = nominal(60.0, 400.0)
    odo = ThesisOdometry(params)
    omega = 2.0  # rad/s
    for k in range(100):
        result = odo.update(frame(counts_for(params, (0.0, 0.0, omega)), k))
    # THEN our heading is positive, the thesis's own (clockwise positive) negative
    assert result.pose.phi_rad > 0.0
    assert odo.heading_thesis_rad == pytest.approx(-result.pose.phi_rad)
    assert result.pose.phi_rad == pytest.approx(100 * math.atan(omega * DT_S), rel=1e-12)
    assert result.pose.t_s == pytest.approx(100 * DT_S)


def test_eq_18_uses_the_previous_heading():
    # GIVEN a robot turned to +90 deg, WHEN it moves along its body x axis
    params = nominal(60.0, 400.0)
    odo = ThesisOdometry(params, gate=Gate.NONE)
    quarter = math.tan(math.pi / 2 / 10) / DT_S  # 10 frames of atan(omega T) = 9 deg
    for k in range(10):
        odo.update(frame(counts_for(params, (0.0, 0.0, quarter)), k))
    assert odo.pose.phi_rad == pytest.approx(math.pi / 2, abs=1e-12)
    pose = odo.update(frame(counts_for(params, (400.0, 0.0, 0.0)), 10)).pose
    # THEN the field displacement is along +y (body x rotated by +90 deg, CCW)
    assert (pose.x_mm, pose.y_mm) == pytest.approx((0.0, 1.0), abs=1e-9)
    # and a step that both turns and moves is rotated by the heading BEFORE it
    odo2 = ThesisOdometry(params, gate=Gate.NONE)
    step = odo2.update(frame(counts_for(params, (400.0, 0.0, 3.0)))).pose
    inc = ThesisOdometry(params).increment(counts_for(params, (400.0, 0.0, 3.0)))
    assert (step.x_mm, step.y_mm) == (inc.dx_mm, inc.dy_mm)


def test_parity_gate_is_refused_and_make_estimator_builds_it():
    params = nominal(60.0, 400.0)
    with pytest.raises(ValueError, match="supports --gate distance|none"):
        ThesisOdometry(params, gate=Gate.PARITY)
    with pytest.raises(ValueError, match="supports --gate distance|none"):
        make_estimator(Method.THESIS, params, gate=Gate.PARITY)
    assert make_estimator(Method.THESIS, params).gate is Gate.DISTANCE  # its own default
    est = make_estimator(Method.THESIS, params, gate=Gate.DISTANCE, start_time_s=1.5)
    assert isinstance(est, ThesisOdometry)
    assert est.pose.t_s == 1.5


# ---------------------------------------------------------------- where it is exact


@settings(max_examples=60, deadline=None)
@given(
    thesis_view,
    st.floats(0.0, 2.0 * math.pi),
    st.floats(1.0, 1500.0),
    st.sampled_from([Gate.DISTANCE, Gate.NONE]),
)
def test_exact_on_pure_translation(sensors, direction_rad, speed_mm_s, gate):
    # GIVEN off-nominal radii, disorientations and per-axis resolutions, and a translation
    view = ThesisView(
        sensors=tuple(
            ThesisSensor(s.radius_mm, s.delta_rad, s.res_x_mm, s.res_y_mm * 1.07) for s in sensors
        )
    )
    params = from_thesis_view(view)
    v = speed_mm_s * np.array([math.cos(direction_rad), math.sin(direction_rad)])
    counts = counts_for(params, (v[0], v[1], 0.0))
    odo = ThesisOdometry(params, gate=gate)
    # WHEN the thesis's algorithm runs 20 frames
    for k in range(20):
        result = odo.update(frame(counts, k))
    # THEN the pose is the exact motion (to rounding), and the gate accepts every frame
    np.testing.assert_allclose((result.pose.x_mm, result.pose.y_mm), 20 * v * DT_S, atol=1e-10)
    assert abs(result.pose.phi_rad) < 1e-13
    if gate is Gate.DISTANCE:
        assert result.gate.decision is Decision.ACCEPT and result.gate.sensor is None
        assert result.gate.statistic < 1e-10
    else:
        assert result.gate is None


@settings(max_examples=40, deadline=None)
@given(st.integers(0, 2**32 - 1), st.floats(-10.0, 10.0).filter(lambda w: abs(w) > 1e-3))
def test_rotation_about_the_centroid(seed, omega):
    # GIVEN sensors whose centroid is the reference point, WHEN the robot spins about it
    params = centroid_params(np.random.default_rng(seed))
    inc = ThesisOdometry(params).increment(counts_for(params, (0.0, 0.0, omega)))
    # THEN the centre does not move, exactly, and the rotation per frame is atan(omega T):
    # the thesis puts each sensor's arc (measured along its turning axes) on the tangent,
    # so its new position is p + omega T J p, at angle atan(omega T) from p.
    assert math.hypot(inc.dx_mm, inc.dy_mm) < 1e-12
    assert inc.dphi_rad == pytest.approx(math.atan(omega * DT_S), rel=1e-11, abs=1e-15)
    # The departure from the exact omega T is (omega T)^3 / 3 per frame: at the largest
    # rate here, omega T = 0.025 rad, 5.2e-6 rad per frame; at 2 rad/s, 4.2e-8 rad.
    theta = omega * DT_S
    assert theta - inc.dphi_rad == pytest.approx(theta**3 / 3, rel=2 * theta**2, abs=1e-15)


# ---------------------------------------------------------------- where it departs


def exact_increment(twist, dt_s=DT_S):
    return se2.exp(np.asarray(twist) * dt_s)


@pytest.mark.parametrize("omega", [0.5, 2.0, 8.0])
@pytest.mark.parametrize("speed", [200.0, 1000.0])
def test_departure_on_combined_translation_and_rotation(omega, speed):
    # GIVEN the reference point at the centroid, WHEN the robot translates and turns at once
    params = centroid_params(np.random.default_rng(7))
    twist = (0.6 * speed, 0.8 * speed, omega)
    inc = ThesisOdometry(params).increment(counts_for(params, twist))
    exact = exact_increment(twist)
    theta = omega * DT_S
    # THEN the heading is atan(omega T) exactly (translation leaves q_i unchanged), and the
    # translation is the first-order v T instead of V(omega T) v T:
    # |error| = |(I - V(theta)) v T| = |v| T sqrt((1 - sin(t)/t)^2 + ((1 - cos(t))/t)^2),
    # about |v| T theta / 2. Measured at T = 2.5 ms: 1000 mm/s, 2 rad/s -> 6.25e-3 mm per
    # frame (|v|T = 2.5 mm, theta = 5e-3), i.e. 2.5 mm per second of such an arc, a
    # heading lag of theta / 2 on every step; 8 rad/s -> 0.025 mm per frame.
    assert inc.dphi_rad == pytest.approx(math.atan(theta), rel=1e-11)
    err = math.hypot(inc.dx_mm - exact[0], inc.dy_mm - exact[1])
    a, b = math.sin(theta) / theta, (1.0 - math.cos(theta)) / theta
    assert err == pytest.approx(speed * DT_S * math.hypot(1.0 - a, b), rel=1e-6)
    assert err == pytest.approx(speed * DT_S * theta / 2.0, rel=theta**2)
    if (speed, omega) == (1000.0, 2.0):
        assert err == pytest.approx(6.25e-3, rel=1e-5)


@pytest.mark.parametrize("offset_mm", [0.5, 2.0, 8.0])
@pytest.mark.parametrize("omega", [0.5, 4.0])
def test_departure_with_the_reference_point_off_the_centroid(offset_mm, omega):
    # GIVEN sensors whose centroid is offset_mm from the reference point (a radius error:
    # Table II's radii 59.9/60.2/58.1 mm put it 0.66 mm off), WHEN the robot spins on
    # its reference point
    base = centroid_params(np.random.default_rng(3))
    shift = offset_mm * np.array([0.6, -0.8])
    params = RobotParams(
        sensors=tuple(
            SensorParams(
                s.x_mm + shift[0],
                s.y_mm + shift[1],
                math.atan2(s.y_mm + shift[1], s.x_mm + shift[0]) - math.pi / 2,
                s.res_x_mm,
                s.res_y_mm,
            )
            for s in base.sensors
        )
    )
    centroid = params.positions_mm().mean(axis=0)
    inc = ThesisOdometry(params).increment(counts_for(params, (0.0, 0.0, omega)))
    theta = omega * DT_S
    # THEN the thesis moves the centroid, not the reference point: x_c = theta J c,
    # an error of theta * offset per frame (first order in both). Measured: 8 mm off at
    # 4 rad/s (theta = 0.01 rad) -> 0.08 mm per frame; over a turn it sums to a circle of
    # radius |c| (the estimate ends up to 2|c| from the truth, never more).
    np.testing.assert_allclose(
        (inc.dx_mm, inc.dy_mm), theta * np.array([-centroid[1], centroid[0]]), rtol=1e-9
    )
    assert math.hypot(inc.dx_mm, inc.dy_mm) == pytest.approx(theta * offset_mm, rel=1e-9)
    # and each sensor's angle, seen from the moved centre, turns by
    # atan(theta (|p|^2 - p.c) / (|p|^2 + theta p x c)): a heading error of about
    # -theta mean(p.c / |p|^2) - theta^2 mean(p x c / |p|^2) - theta^3 / 3 (the first two
    # second order in the offset for equal radii; the last the centroid case's).
    # Measured: 8 mm off at 4 rad/s -> 1.5e-5 rad per frame.
    pos = params.positions_mm()
    p2 = np.sum(pos**2, axis=1)
    dot = pos @ centroid
    cross = pos[:, 0] * centroid[1] - pos[:, 1] * centroid[0]
    want = np.mean(np.arctan(theta * (p2 - dot) / (p2 + theta * cross)))
    assert inc.dphi_rad == pytest.approx(want, rel=1e-10)
    approx = theta * np.mean(dot / p2) + theta**2 * np.mean(cross / p2) + theta**3 / 3
    assert theta - inc.dphi_rad == pytest.approx(approx, rel=0.05, abs=1e-9)
    if (offset_mm, omega) == (8.0, 4.0):
        assert theta - inc.dphi_rad == pytest.approx(1.5e-5, rel=0.05)


def test_full_turn_off_the_centroid_stays_within_twice_the_offset():
    params = nominal(60.0, 400.0).with_sensor(1, y_mm=63.0)  # centroid 1 mm up
    params = params.with_sensor(1, orientation_rad=0.0)
    odo = ThesisOdometry(params, gate=Gate.NONE)
    omega = 2.0 * math.pi  # one turn per second
    counts = counts_for(params, (0.0, 0.0, omega))
    worst = 0.0
    for k in range(400):
        pose = odo.update(frame(counts, k)).pose
        worst = max(worst, math.hypot(pose.x_mm, pose.y_mm))
    # Measured: 2.000 mm at the half turn (2|c| with |c| = 1 mm), back to ~0 after the turn.
    assert worst == pytest.approx(2.0, rel=1e-3)


def test_literal_eq_17_resolutions_on_body_axes_depart_on_translation():
    # GIVEN per-axis resolutions differing by 10 % on sensor 2 only
    view = to_thesis_view(nominal(60.0, 400.0))
    s2 = view.sensors[1]
    sensors = (
        view.sensors[0],
        ThesisSensor(s2.radius_mm, 0.0, s2.res_x_mm, s2.res_x_mm * 1.1),
        view.sensors[2],
    )
    params = from_thesis_view(sensors)
    v = (0.0, 500.0, 0.0)
    counts = counts_for(params, v)
    sensor_axes = ThesisOdometry(params, gate=Gate.NONE).increment(counts)
    literal = ThesisOdometry(params, gate=Gate.NONE, resolution_axes=ResolutionAxes.BODY)
    lit = literal.increment(counts)
    # THEN the sensor-axes reading is exact, the literal print is not: measured +2.5 %
    # along-track, -1.3 % cross-track and 0.59 mrad of spurious (clockwise) rotation per
    # frame of 1.25 mm, i.e. 0.47 rad per metre driven. (With Table II's resolutions the
    # literal print matters little: sensors 2 and 3 have r_x ~ r_y, sensor 1 has A_1 ~ I.)
    assert (sensor_axes.dx_mm, sensor_axes.dy_mm) == pytest.approx((0.0, 1.25), abs=1e-12)
    assert lit.dy_mm / 1.25 - 1.0 == pytest.approx(0.025, rel=1e-9)
    assert lit.dx_mm / 1.25 == pytest.approx(-0.01312, rel=1e-3)
    assert lit.dphi_rad == pytest.approx(-5.8775e-4, rel=1e-4)
    # and the two agree when each sensor's two resolutions are equal
    equal = from_thesis_view(view)
    c = counts_for(equal, (300.0, -200.0, 1.0))
    a = ThesisOdometry(equal).increment(c)
    b = ThesisOdometry(equal, resolution_axes=ResolutionAxes.BODY).increment(c)
    assert (a.dx_mm, a.dy_mm, a.dphi_rad) == pytest.approx(
        (b.dx_mm, b.dy_mm, b.dphi_rad), abs=1e-14
    )


# ---------------------------------------------------------------- the distance gate


def bad_reading(params: RobotParams, counts: np.ndarray, k: int, rng: np.random.Generator):
    """Sensor k (1-3) reads a random spurious displacement of 2-20 mm, in or out, within
    20 deg of the bisector of its two edges, so that both of its distances change by
    more than 0.5 mm (each edge is within about 50 deg of the error)."""
    g = Geometry.from_params(params)
    p = g.positions_mm
    i = k - 1
    u = [(p[i] - p[j]) / np.linalg.norm(p[i] - p[j]) for j in range(3) if j != i]
    bisector = math.atan2(*(u[0] + u[1])[::-1])
    angle = bisector + rng.choice([0.0, math.pi]) + rng.uniform(-0.35, 0.35)
    err_body = rng.uniform(2.0, 20.0) * np.array([math.cos(angle), math.sin(angle)])
    psi = g.orientations_rad[i]
    c, s = math.cos(psi), math.sin(psi)
    err_sensor = np.array([c * err_body[0] + s * err_body[1], -s * err_body[0] + c * err_body[1]])
    out = counts.copy()
    out[i] += err_sensor * g.counts_per_mm[i] * np.array([1.0, g.y_signs[i]])
    return out


@settings(max_examples=60, deadline=None)
@given(
    thesis_view,
    st.integers(1, 3),
    st.tuples(st.floats(-1500, 1500), st.floats(-1500, 1500), st.floats(-6.0, 6.0)),
    st.integers(0, 2**32 - 1),
)
def test_distance_gate_names_the_faulty_sensor_and_passes_clean_frames(sensors, k, twist, seed):
    params = from_thesis_view(sensors)
    clean = counts_for(params, twist)
    odo = ThesisOdometry(params)
    # GIVEN a clean frame THEN it is accepted (rigid motion keeps the distances)
    rec = odo.update(frame(clean)).gate
    assert rec.gate == "distance" and rec.threshold == 0.5
    assert rec.decision in (Decision.ACCEPT, Decision.IDLE) and rec.sensor is None
    assert rec.statistic < 0.5
    # GIVEN a random reading on sensor k THEN the gate names k
    rec = odo.update(frame(bad_reading(params, clean, k, np.random.default_rng(seed)), 1)).gate
    assert rec.decision is Decision.ISOLATE and rec.sensor == k
    assert rec.statistic > 0.5


@settings(max_examples=60, deadline=None)
@given(thesis_view, st.integers(1, 3), st.floats(0.0, 2 * math.pi), st.integers(0, 2**32 - 1))
def test_correction_recovers_pure_translation_with_one_bad_sensor(sensors, k, direction, seed):
    # GIVEN a translation at 1 m/s and sensor k reading garbage every frame
    params = from_thesis_view(sensors)
    v = 1000.0 * np.array([math.cos(direction), math.sin(direction)])
    clean = counts_for(params, (v[0], v[1], 0.0))
    rng = np.random.default_rng(seed)
    odo = ThesisOdometry(params)
    for n in range(10):
        result = odo.update(frame(bad_reading(params, clean, k, rng), n))
        assert result.gate.sensor == k
    # THEN the rebuilt sensor gives back the true motion
    np.testing.assert_allclose((result.pose.x_mm, result.pose.y_mm), 10 * v * DT_S, atol=1e-9)
    assert abs(result.pose.phi_rad) < 1e-12
    # while without the gate the garbage goes into the pose: a third of the >= 2 mm error
    raw = ThesisOdometry(params, gate=Gate.NONE).increment(bad_reading(params, clean, k, rng))
    assert math.hypot(raw.dx_mm - v[0] * DT_S, raw.dy_mm - v[1] * DT_S) > 0.6


@pytest.mark.parametrize("k", [1, 2, 3])
def test_an_absent_sensor_is_rebuilt_with_the_gate_and_zero_without(k):
    params = from_thesis_view(to_thesis_view(nominal(60.0, 400.0)).sensors)
    v = (300.0, -400.0, 0.0)
    counts = counts_for(params, v)
    counts[k - 1] = 0.0
    present = ALL.copy()
    present[k - 1] = False
    result = ThesisOdometry(params).update(frame(counts, present=present))
    assert result.gate.decision is Decision.ISOLATE and result.gate.sensor == k
    assert result.gate.detail["absent"] == [k]
    assert (result.pose.x_mm, result.pose.y_mm) == pytest.approx((0.75, -1.0), abs=1e-12)
    # without the gate the absent sensor counts as zero motion: the mean is 2/3 of it
    pose = ThesisOdometry(params, gate=Gate.NONE).update(frame(counts, present=present)).pose
    assert (pose.x_mm, pose.y_mm) == pytest.approx((0.5, -2.0 / 3.0), abs=1e-12)


def test_two_faulty_sensors_use_the_data_or_skip_the_frame():
    params = nominal(60.0, 400.0)
    clean = counts_for(params, (500.0, 0.0, 0.0))
    rng = np.random.default_rng(1)
    bad = bad_reading(params, bad_reading(params, clean, 1, rng), 2, rng)
    used = ThesisOdometry(params).update(frame(bad))
    as_is = ThesisOdometry(params, gate=Gate.NONE).update(frame(bad))
    assert used.gate.decision is Decision.ACCEPT and used.gate.sensor is None
    assert used.gate.detail["faulty"] == "several"
    assert used.gate.detail["mismatched"] == [1, 2, 3]
    assert used.pose == as_is.pose
    skip = ThesisOdometry(params, unresolved=UnresolvedFaults.SKIP).update(frame(bad))
    assert skip.gate.decision is Decision.COAST
    assert (skip.pose.x_mm, skip.pose.y_mm, skip.pose.phi_rad) == (0.0, 0.0, 0.0)


def test_idle_frames_cost_nothing_and_move_nothing():
    odo = ThesisOdometry(nominal(60.0, 400.0))
    result = odo.update(frame(np.zeros((3, 2))))
    assert result.gate.decision is Decision.IDLE
    assert (result.pose.x_mm, result.pose.y_mm, result.pose.phi_rad) == (0.0, 0.0, 0.0)


def test_gate_record_serialises():
    params = nominal(60.0, 400.0)
    rec = ThesisOdometry(params).update(frame(counts_for(params, (100.0, 0.0, 1.0)))).gate
    row = rec.to_json_dict()
    assert row["gate"] == "distance" and row["decision"] == "accept"
    assert len(row["distance_change_mm"]) == 3


@pytest.mark.parametrize("method", [Method.THESIS, Method.EKF])
def test_the_distance_rule_tests_at_the_parameters_limit(method: Method) -> None:
    # GIVEN a robot, and a frame whose sensor 1 reads 1 mm more than the motion along the
    # bisector of its two distances (both change by about 0.9 mm)
    params = centroid_params(np.random.default_rng(5))
    g = Geometry.from_params(params)
    p = g.positions_mm
    edges = [(p[0] - p[j]) / np.linalg.norm(p[0] - p[j]) for j in (1, 2)]
    err_body = (edges[0] + edges[1]) / np.linalg.norm(edges[0] + edges[1])
    c, s = math.cos(g.orientations_rad[0]), math.sin(g.orientations_rad[0])
    err_sensor = np.array([c * err_body[0] + s * err_body[1], -s * err_body[0] + c * err_body[1]])
    bad = counts_for(params, (200.0, 50.0, 0.5))
    bad[0] += err_sensor * g.counts_per_mm[0] * np.array([1.0, g.y_signs[0]])
    decisions = {}
    for limit in (0.5, 2.0):
        given = replace(params, estimator=replace(params.estimator, distance_gate_mm=limit))
        rec = make_estimator(method, given, gate=Gate.DISTANCE).update(frame(bad)).gate
        # THEN the rule reports the parameters' limit as its threshold ...
        assert rec.gate == "distance" and rec.threshold == limit
        assert 0.5 < rec.statistic < 2.0, rec
        decisions[limit] = rec.decision
    # ... and the frame fails it at 0.5 mm (sensor 1 named), passes it at 2 mm
    assert decisions == {0.5: Decision.ISOLATE, 2.0: Decision.ACCEPT}

"""The parity gate: motion independence, constructed faults, the chi-squared law."""

from __future__ import annotations

import numpy as np
import pytest
from estimator_frames import EDGE_QUANTISED_RMS, make_run, mouse_reports, robot, smooth_twists
from trimouse.estimator.ekf import EkfOdometry
from trimouse.estimator.gate import DistanceGate, ParityGate
from trimouse.estimator.kinematics import Geometry, twist_jacobian
from trimouse.estimator.lsq import LeastSquaresOdometry
from trimouse.estimator.method_types import Decision
from trimouse.estimator.params import RobotParams, SensorParams


def random_params(rng: np.random.Generator) -> RobotParams:
    sensors = []
    for i in range(3):
        ang = np.radians(90 + 120 * i) + rng.normal(0, 0.2)
        r = rng.uniform(30, 120)
        sensors.append(
            SensorParams(
                x_mm=r * np.cos(ang),
                y_mm=r * np.sin(ang),
                orientation_rad=rng.uniform(-np.pi, np.pi),
                res_x_mm=rng.uniform(0.02, 0.1),
                res_y_mm=rng.uniform(0.02, 0.1),
                flip_y=bool(rng.integers(2)),
            )
        )
    return RobotParams(sensors=tuple(sensors))


@pytest.mark.parametrize("seed", range(20))
def test_parity_matrix_annihilates_the_twist_jacobian(seed: int) -> None:
    # GIVEN any geometry and calibration, WHEN the parity matrix is built,
    # THEN N^T H_v = 0 and the parity vector is the same for z and z + H_v u.
    rng = np.random.default_rng(seed)
    p = random_params(rng)
    g = Geometry.from_params(p)
    gate = ParityGate(g.positions_mm, p.estimator)
    b = gate.matrix(g.counts_per_mm, g.orientations_rad, g.y_signs)
    hv = twist_jacobian(g)
    assert np.abs(b @ hv).max() < 1e-12 * np.abs(b).max() * np.abs(hv).max()
    assert np.linalg.matrix_rank(b) == 3
    z = rng.normal(0, 5, 6)
    u = rng.normal(0, 100, 3) * np.array([1, 1, 0.02])
    np.testing.assert_allclose(b @ (z + hv @ u), b @ z, atol=1e-9 * np.abs(hv @ u).max())


def _exact_frame_counts(p: RobotParams, rng: np.random.Generator) -> np.ndarray:
    hv = twist_jacobian(Geometry.from_params(p))
    u = np.array([rng.normal(0, 1.5), rng.normal(0, 1.5), rng.normal(0, 0.02)])
    return hv @ u + rng.normal(0, 0.3, 6)


@pytest.mark.parametrize("sensor", [1, 2, 3])
def test_one_faulty_sensor_is_isolated(sensor: int) -> None:
    rng = np.random.default_rng(sensor)
    p = robot()
    g = Geometry.from_params(p)
    cov = np.eye(6) * 0.3**2
    hits = 0
    for _ in range(200):
        gate = ParityGate(g.positions_mm, p.estimator)
        b = gate.matrix(g.counts_per_mm, g.orientations_rad, g.y_signs)
        z = _exact_frame_counts(p, rng)
        z[2 * sensor - 2 : 2 * sensor] += rng.choice([-1, 1], 2) * rng.uniform(8, 30, 2)
        out = gate.test(b, z, cov, np.ones(3, bool))
        assert out.decision is not Decision.ACCEPT
        if out.decision is Decision.ISOLATE:
            assert out.sensor == sensor
            assert not out.use[sensor - 1] and out.use.sum() == 2
            hits += 1
    assert hits >= 160  # fresh memory each frame: ambiguous single frames coast, never wrong


def test_two_faulty_sensors_coast_and_clean_frames_pass() -> None:
    rng = np.random.default_rng(7)
    p = robot()
    g = Geometry.from_params(p)
    gate = ParityGate(g.positions_mm, p.estimator)
    b = gate.matrix(g.counts_per_mm, g.orientations_rad, g.y_signs)
    cov = np.eye(6) * 0.3**2
    z = _exact_frame_counts(p, rng)
    z[0:2] += [20.0, -15.0]
    z[4:6] += [-25.0, 12.0]
    assert gate.test(b, z, cov, np.ones(3, bool)).decision is Decision.COAST
    clean = np.hstack([np.zeros(6)]) + twist_jacobian(g) @ np.array([2.0, -1.0, 0.01])
    assert gate.test(b, clean, cov, np.ones(3, bool)).decision is Decision.ACCEPT


def test_memory_resolves_ambiguous_frames() -> None:
    # GIVEN sensor 2 faulty for several frames, WHEN a frame's fault is ambiguous on its
    # own (two sensors' leave-one-out tests pass), THEN the filtered ratios name sensor 2.
    p = robot()
    g = Geometry.from_params(p)
    gate = ParityGate(g.positions_mm, p.estimator)
    b = gate.matrix(g.counts_per_mm, g.orientations_rad, g.y_signs)
    cov = np.eye(6) * 0.3**2
    # Relations 0 (sensors 2-3) and 2 (sensors 1-2) involve sensor 2.
    m = np.linalg.inv(b[[0, 2]][:, 2:4])
    for _ in range(5):
        z = np.zeros(6)
        z[2:4] = m @ np.array([3.0, 3.0])  # both of sensor 2's relations fail
        assert gate.test(b, z, cov, np.ones(3, bool)).sensor == 2
    z = np.zeros(6)
    z[2:4] = m @ np.array([0.0, 3.0])  # relation 0 passes by chance: ambiguous alone
    out = gate.test(b, z, cov, np.ones(3, bool))
    assert (out.ratios[[0, 1]] <= 1.0).all()
    assert out.decision is Decision.ISOLATE and out.sensor == 2


def test_distance_gate_isolates_by_shared_sensor() -> None:
    p = robot()
    g = Geometry.from_params(p)
    gate = DistanceGate(g.positions_mm, p.estimator)
    b = gate.matrix(g.counts_per_mm, g.orientations_rad, g.y_signs)
    z = twist_jacobian(g) @ np.array([3.0, 1.0, 0.02])
    assert gate.test(b, z, np.eye(6), np.ones(3, bool)).decision is Decision.ACCEPT
    z[4:6] += np.linalg.inv(b[[0, 1]][:, 4:6]) @ np.array([2.0, -2.0])  # 2 mm each
    out = gate.test(b, z, np.eye(6), np.ones(3, bool))
    assert out.decision is Decision.ISOLATE and out.sensor == 3


def _false_alarm_rate(estimator, frames) -> float:
    tested = alarms = 0
    for f in frames:
        rec = estimator.update(f).gate
        if rec.decision is Decision.IDLE:
            continue
        tested += 1
        alarms += rec.decision is not Decision.ACCEPT
    return alarms / tested


def _fault_free_frames(seed: int, n_frames: int) -> tuple[RobotParams, list]:
    """A robot whose noise model matches the constructed counts, and its fault-free frames."""
    p = robot(quantisation_count_rms=EDGE_QUANTISED_RMS)
    dt = p.estimator.frame_period_s
    rng = np.random.default_rng(seed)
    return p, make_run(p, smooth_twists(rng, n_frames, dt), dt, rng=rng).frames


def test_chi2_law_on_constructed_fault_free_frames() -> None:
    p, frames = _fault_free_frames(3, 20000)
    rate = _false_alarm_rate(EkfOdometry(p), frames)
    assert rate < 2.0 * p.estimator.gate_false_alarm_prob


def test_timing_of_mixed_mice_raises_no_false_alarms() -> None:
    # GIVEN 125 Hz, 500 Hz and 1 kHz mice with jitter, framed by the framer at 8 ms,
    # THEN the parity gate's false-alarm rate stays within 2x its probability.
    from trimouse.devices.framer import Framer

    p = robot()
    rng = np.random.default_rng(11)

    def twist(t: float) -> np.ndarray:
        return np.array(
            [150 * np.sin(0.7 * t), 100 * np.cos(0.45 * t), 0.8 * np.sin(0.3 * t + 1.0)]
        )

    reports, _, _ = mouse_reports(p, twist, 40.0, (0.008, 0.002, 0.001), rng=rng)
    framer = Framer(p.estimator.frame_period_s)
    frames = list(framer.frames(reports))
    rate = _false_alarm_rate(EkfOdometry(p), frames)
    assert rate < 2.0 * p.estimator.gate_false_alarm_prob


def test_lsq_with_gate_runs_fault_free() -> None:
    p, frames = _fault_free_frames(5, 5000)
    rate = _false_alarm_rate(LeastSquaresOdometry(p), frames)
    assert rate < 2.0 * p.estimator.gate_false_alarm_prob


@pytest.mark.parametrize("sensor", [1, 2, 3])
def test_prior_names_a_fault_that_one_parity_relation_misses(sensor: int) -> None:
    # GIVEN counts with a motion prior (twist covariance P_v) and a fault of sensor j
    # orthogonal to one of its two parity relations (the other pair passes by chance),
    # WHEN the gate tests them with fresh memory, THEN it isolates j (the parity relations
    # alone would leave two candidates and coast).
    rng = np.random.default_rng(10 + sensor)
    p = robot()
    g = Geometry.from_params(p)
    hv = twist_jacobian(g)
    pv = np.diag([0.05**2, 0.05**2, 0.001**2])
    cov = hv @ pv @ hv.T + np.eye(6) * 0.3**2
    j = sensor - 1
    hits = 0
    for _ in range(100):
        gate = ParityGate(g.positions_mm, p.estimator)
        b = gate.matrix(g.counts_per_mm, g.orientations_rad, g.y_signs)
        z = hv @ rng.multivariate_normal(np.zeros(3), pv) + rng.normal(0, 0.3, 6)
        other = [k for k in range(3) if k != j][0]  # a relation containing sensor j
        row = b[other, 2 * j : 2 * j + 2]
        f = np.array([-row[1], row[0]]) / np.hypot(*row)  # invisible to that relation
        z[2 * j : 2 * j + 2] += f * rng.uniform(10, 30)
        out = gate.test(b, z, cov, np.ones(3, bool))
        assert out.decision is not Decision.ACCEPT
        assert out.decision is Decision.COAST or out.sensor == sensor
        hits += out.decision is Decision.ISOLATE
    assert hits >= 99

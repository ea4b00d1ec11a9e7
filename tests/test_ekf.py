"""The EKF: fast path against filterpy, Jacobians against finite differences, health."""

from __future__ import annotations

import math

import numpy as np
import pytest
from estimator_frames import make_run, robot, smooth_twists
from scipy.stats import chi2

from estimator import se2
from estimator.ekf import HAVE_NUMBA, EkfOdometry, _Model, exp_jacobian
from estimator.kinematics import Geometry, calibration_jacobian, predicted_counts
from estimator.methods import Decision, Gate, GateRecord, Method, make_estimator
from estimator.records import Frame, PoseSample
from estimator.state import S


def _run(seed: int = 1, n: int = 1500):
    p = robot()
    dt = p.estimator.frame_period_s
    rng = np.random.default_rng(seed)
    return p, make_run(p, smooth_twists(rng, n, dt), dt, rng=rng)


@pytest.mark.parametrize("self_cal", [True, False])
def test_fast_path_matches_filterpy(self_cal: bool) -> None:
    p, run = _run()
    fast = EkfOdometry(p, self_calibration=self_cal)
    ref = EkfOdometry(p, self_calibration=self_cal, backend="filterpy")
    frames = list(run.frames)
    z = frames[700].counts.copy()
    z[1] += 40.0  # a fault, so isolation is compared too
    frames[700] = Frame(frames[700].t_start_s, frames[700].t_end_s, z, frames[700].present)
    for f in frames:
        a, b = fast.update(f), ref.update(f)
        assert a.gate.decision is b.gate.decision
    scale = np.abs(ref.P).max()
    np.testing.assert_allclose(fast.x, ref.x, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(fast.P, ref.P, rtol=1e-9, atol=1e-9 * scale)


def test_measurement_jacobian_matches_finite_differences() -> None:
    p = robot()
    model = _Model(p)
    rng = np.random.default_rng(2)
    x = np.zeros(S.dim)
    x[S.twist] = [120.0, -60.0, 0.7]
    x[S.calib] = rng.normal(0, 0.02, S.dim_calib)
    dt = 0.008

    def h(xx: np.ndarray) -> np.ndarray:
        k, psi = model.calibration(xx, True)
        return model.twist_matrix(k, psi) @ xx[S.twist] * dt

    k, psi = model.calibration(x, True)
    zhat = h(x)
    jac = np.zeros((6, S.dim))
    jac[:, S.twist] = model.twist_matrix(k, psi) * dt
    jac[:, S.calib] = model.calib_jacobian(zhat, k)
    num = np.zeros_like(jac)
    for i in range(S.dim):
        e = np.zeros(S.dim)
        e[i] = 1e-6
        num[:, i] = (h(x + e) - h(x - e)) / 2e-6
    np.testing.assert_allclose(jac, num, atol=1e-6)
    # and the model is the shared exact kinematics
    g = Geometry(model.positions, psi, k, model.signs)
    np.testing.assert_allclose(zhat, predicted_counts(g, x[S.twist], dt), rtol=1e-12)


def test_kinematics_calibration_jacobian_matches_finite_differences() -> None:
    p = robot()
    g = Geometry.from_params(p)
    tw = np.array([80.0, 40.0, -0.9])
    dt = 0.01
    jac = calibration_jacobian(g, tw, dt)

    def counts(theta: np.ndarray) -> np.ndarray:
        t = theta.reshape(3, 5)
        gg = Geometry(t[:, 3:5].copy(), t[:, 2].copy(), t[:, 0:2].copy(), g.y_signs)
        return predicted_counts(gg, tw, dt)

    theta = np.hstack(
        [g.counts_per_mm, g.orientations_rad[:, None], g.positions_mm]
    ).reshape(15)
    num = np.zeros((6, 15))
    for i in range(15):
        e = np.zeros(15)
        e[i] = 1e-6 * max(1.0, abs(theta[i]))
        num[:, i] = (counts(theta + e) - counts(theta - e)) / (2 * e[i])
    np.testing.assert_allclose(jac, num, atol=1e-5)


@pytest.mark.parametrize("th", [0.0, 5e-3, 2e-2, 0.3, -1.2])
def test_process_jacobian_matches_finite_differences(th: float) -> None:
    u = np.array([1.3, -0.4, th])
    num = np.zeros((3, 3))
    for i in range(3):
        e = np.zeros(3)
        e[i] = 1e-7
        num[:, i] = (se2.exp(u + e) - se2.exp(u - e)) / 2e-7
    np.testing.assert_allclose(exp_jacobian(u), num, atol=1e-7)


def test_pose_propagation_jacobian_matches_finite_differences() -> None:
    p = robot()
    ekf = EkfOdometry(p, self_calibration=False)
    x0 = np.array([10.0, -5.0, 0.6, 150.0, 30.0, 0.8])
    dt = 0.008
    ekf.x = x0.copy()
    ekf.P = np.eye(6)
    ekf._propagate_pose(dt)
    f_an = ekf.P[:3, :]  # rows of F P F^T with P = I: F F^T; compare F itself below

    def prop(x: np.ndarray) -> np.ndarray:
        return se2.compose(x[:3], se2.exp(x[3:6] * dt))

    num = np.zeros((3, 6))
    for i in range(6):
        e = np.zeros(6)
        e[i] = 1e-6
        num[:, i] = (prop(x0 + e) - prop(x0 - e)) / 2e-6
    full = np.eye(6)
    full[:3] = num
    np.testing.assert_allclose(f_an, (full @ full.T)[:3], atol=1e-6)


def test_health_over_a_long_run() -> None:
    # GIVEN a long fault-free drive with stops, THEN P stays symmetric PD throughout.
    p = robot()
    dt = p.estimator.frame_period_s
    rng = np.random.default_rng(9)
    tw = smooth_twists(rng, 12000, dt)
    tw[3000:4000] = 0.0  # a stop
    run = make_run(p, tw, dt, rng=rng)
    ekf = EkfOdometry(p)
    for k, f in enumerate(run.frames):
        ekf.update(f)
        if k % 97 == 0:
            assert np.array_equal(ekf.P, ekf.P.T)
            pr = ekf._reduce @ ekf.P @ ekf._reduce.T
            assert np.linalg.eigvalsh(pr).min() > 0.0
    assert ekf.health_failures == 0
    assert ekf.updates < len(run.frames)  # the stop took the standstill fast path


def test_standstill_then_moving_again() -> None:
    p = robot()
    dt = p.estimator.frame_period_s
    ekf = make_estimator(Method.EKF, p, gate=Gate.PARITY)
    zero = Frame(0.0, dt, np.zeros((3, 2)), np.ones(3, bool))
    steps = [ekf.update(zero) for _ in range(50)]
    assert steps[-1].gate.decision is Decision.IDLE
    assert ekf.updates <= p.estimator.standstill_frames
    # the standing fast path builds the same records as everywhere else
    last = steps[-1]
    assert last.gate == GateRecord(0.0 + dt, "parity", 0.0, 0.0, Decision.IDLE)
    assert last.gate.to_json_dict()["decision"] == "idle"
    assert type(last.pose) is PoseSample and last.pose.covariance.shape == (3, 3)


def test_first_counts_after_a_rest_are_not_alarms() -> None:
    # GIVEN a drive, then a stop long enough to be standing
    p = robot()
    dt = p.estimator.frame_period_s
    rng = np.random.default_rng(4)
    tw = smooth_twists(rng, 400, dt)
    tw[250:] = 0.0
    run = make_run(p, tw, dt, rng=rng)
    thr = chi2.isf(p.estimator.gate_false_alarm_prob, 3)

    def after_rest(counts: list[float]) -> float:
        ekf = EkfOdometry(p)
        for f in run.frames:
            ekf.update(f)
        assert ekf.update(run.frames[-1]).gate.decision is Decision.IDLE
        # THEN each axis's sub-count remainder counts as unknown again (1/12) ...
        rho = ekf.P[S.residual, S.residual]
        np.testing.assert_allclose(np.diag(rho), 1.0 / 12.0)
        assert np.count_nonzero(rho - np.diag(np.diag(rho))) == 0
        f = Frame(run.frames[-1].t_end_s, run.frames[-1].t_end_s + dt,
                  np.reshape(counts, (3, 2)), np.ones(3, bool))
        return ekf.update(f).gate.statistic

    # ... so the first counts after the rest, which the mice's hidden remainders deliver
    # one axis at a time, pass the gate (they tripped it when the stop had pinned them)
    assert after_rest([1, 0, 0, 0, 0, -1]) < thr
    # AND a frame no rigid motion explains is still caught
    assert after_rest([6, 0, 0, 0, 0, -6]) > thr


def test_extra_measurement_door() -> None:
    # A heading fix through the generic (z, h, H, R) update shrinks the heading variance.
    p, run = _run(n=300)
    ekf = EkfOdometry(p)
    for f in run.frames:
        ekf.update(f)
    before = ekf.P[S.heading, S.heading]
    h = np.zeros((1, S.dim))
    h[0, S.heading] = 1.0
    nis = ekf.update_measurement(
        np.array([run.truth[-1, 2]]), ekf.x[[S.heading]], h, np.array([[1e-6]])
    )
    assert np.isfinite(nis) and ekf.P[S.heading, S.heading] < before


@pytest.mark.skipif(not HAVE_NUMBA, reason="numba not installed")
@pytest.mark.parametrize(
    ("self_cal", "gate"),
    [(True, Gate.PARITY), (False, Gate.PARITY), (True, Gate.NONE), (True, Gate.DISTANCE)],
)
def test_numba_kernel_matches_numpy_path(self_cal: bool, gate: Gate) -> None:
    # The compiled per-frame kernel against the numpy path, with a fault (isolation) and
    # an absent sensor (the kernel's fallback), to 1e-9.
    p, run = _run(seed=3)
    fast = EkfOdometry(p, self_calibration=self_cal, gate=gate, backend="numba")
    ref = EkfOdometry(p, self_calibration=self_cal, gate=gate, backend="numpy")
    frames = list(run.frames)
    z = frames[600].counts.copy()
    z[2] += 40.0
    frames[600] = Frame(frames[600].t_start_s, frames[600].t_end_s, z, frames[600].present)
    for k in range(900, 910):
        f = frames[k]
        counts = f.counts.copy()
        counts[1] = 0.0
        frames[k] = Frame(f.t_start_s, f.t_end_s, counts, np.array([True, False, True]))
    for f in frames:
        a, b = fast.update(f), ref.update(f)
        if b.gate is not None:
            assert a.gate.decision is b.gate.decision
            assert a.gate.sensor == b.gate.sensor
            assert a.gate.statistic == pytest.approx(b.gate.statistic, rel=1e-9, abs=1e-12)
        assert a.pose.x_mm == pytest.approx(b.pose.x_mm, rel=1e-9, abs=1e-9)
    scale = np.abs(ref.P).max()
    np.testing.assert_allclose(fast.x, ref.x, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(fast.P, ref.P, rtol=1e-9, atol=1e-9 * scale)
    assert fast.updates == ref.updates and fast.health_failures == ref.health_failures == 0
    assert fast.last_nis == pytest.approx(ref.last_nis, rel=1e-9)


def test_without_numba_the_numpy_path_runs(monkeypatch: pytest.MonkeyPatch) -> None:
    import estimator.ekf as ekf_mod

    monkeypatch.setattr(ekf_mod, "_kern", None)
    monkeypatch.setattr(ekf_mod, "HAVE_NUMBA", False)
    p, run = _run(n=200)
    ekf = EkfOdometry(p)
    assert not ekf._fast
    for f in run.frames:
        ekf.update(f)
    assert ekf.health_failures == 0
    with pytest.raises(ValueError, match="numba"):
        EkfOdometry(p, backend="numba")


def test_a_coasted_frame_is_measured_with_the_next_one() -> None:
    # GIVEN a steady drive, and the same drive with two mice's counts of one frame landing
    # in the next frame (their reports came late): no single exclusion explains that frame
    p = robot()
    dt = p.estimator.frame_period_s
    tw = np.tile([120.0, 40.0, 0.6], (400, 1))
    run = make_run(p, tw, dt, rng=np.random.default_rng(8))
    late = [Frame(f.t_start_s, f.t_end_s, f.counts.copy(), f.present) for f in run.frames]
    late[300].counts[:2] = 0.0
    late[301].counts[:2] += run.frames[300].counts[:2]

    def drive(frames: list[Frame]) -> tuple[list[Decision], PoseSample]:
        ekf = EkfOdometry(p)
        steps = [ekf.update(f) for f in frames]
        return [s.gate.decision for s in steps], steps[-1].pose

    clean, pose0 = drive(run.frames)
    dec, pose = drive(late)
    # THEN that frame coasts, the next one (measured together with it) is accepted ...
    assert dec[300] is Decision.COAST and dec[301] is Decision.ACCEPT
    # ... and no motion is lost: the end pose is the undisturbed run's
    assert math.hypot(pose.x_mm - pose0.x_mm, pose.y_mm - pose0.y_mm) < 0.05
    assert abs(pose.phi_rad - pose0.phi_rad) < 1e-4
    # AND when the next frame does not make it consistent (garbage), both are dropped
    bad = [Frame(f.t_start_s, f.t_end_s, f.counts.copy(), f.present) for f in run.frames]
    bad[300].counts[:] += [[40.0, -25.0], [-30.0, 35.0], [20.0, 30.0]]
    dec, pose = drive(bad)
    assert dec[300] is Decision.COAST and dec[301] is Decision.COAST
    assert all(d is Decision.ACCEPT for d in dec[302:])
    assert math.hypot(pose.x_mm - pose0.x_mm, pose.y_mm - pose0.y_mm) < 1.0

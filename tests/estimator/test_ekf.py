"""The EKF: fast path against filterpy, Jacobians against finite differences, health."""

from __future__ import annotations

import copy
import math
from dataclasses import replace

import numpy as np
import pytest
from estimator_frames import make_run, robot, smooth_twists
from scipy.stats import chi2
from trimouse.estimator import se2
from trimouse.estimator.ekf import HAVE_NUMBA, EkfOdometry
from trimouse.estimator.ekf.model import MeasurementModel
from trimouse.estimator.factory import make_estimator
from trimouse.estimator.kinematics import Geometry, calibration_jacobian, predicted_counts
from trimouse.estimator.method_types import Decision, Gate, GateRecord, Method
from trimouse.estimator.records import Frame, FrameBatch, PoseSample
from trimouse.estimator.state import S


def _run(seed: int = 1, n: int = 1500):
    p = robot()
    dt = p.estimator.frame_period_s
    rng = np.random.default_rng(seed)
    return p, make_run(p, smooth_twists(rng, n, dt), dt, rng=rng)


def _with_fault_and_absent_sensor(run_frames: list[Frame]) -> list[Frame]:
    """The frames with a fault on sensor 3 at frame 600 (isolation) and sensor 2 absent
    over frames 900-909 (the kernel's fallbacks)."""
    frames = list(run_frames)
    z = frames[600].counts.copy()
    z[2] += 40.0
    frames[600] = Frame(frames[600].t_start_s, frames[600].t_end_s, z, frames[600].present)
    for k in range(900, 910):
        f = frames[k]
        counts = f.counts.copy()
        counts[1] = 0.0
        frames[k] = Frame(f.t_start_s, f.t_end_s, counts, np.array([True, False, True]))
    return frames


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
    model = MeasurementModel(p)
    rng = np.random.default_rng(2)
    x = np.zeros(S.dim)
    x[S.twist] = [120.0, -60.0, 0.7]
    x[S.calib] = rng.normal(0, 0.02, S.dim_calib)
    x[S.ripple] = rng.normal(0, 0.01, 3)
    dt = 0.008

    def h(xx: np.ndarray) -> np.ndarray:
        k, psi = model.calibration(xx, True, True)
        return model.twist_matrix(k, psi) @ xx[S.twist] * dt

    k, psi = model.calibration(x, True, True)
    zhat = h(x)
    jac = np.zeros((6, S.dim))
    jac[:, S.twist] = model.twist_matrix(k, psi) * dt
    jac[:, S.calib] = model.calib_jacobian(zhat, k)
    jac[:, S.ripple] = model.ripple_jacobian(zhat)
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
    np.testing.assert_allclose(se2.exp_jacobian(u), num, atol=1e-7)


def test_pose_propagation_jacobian_matches_finite_differences() -> None:
    # The pose moves by exp(twist T e^{-(scale + mean ripple)}): its Jacobian over pose,
    # twist, calibration, ripple and scale against central differences.
    p = robot()
    ekf = EkfOdometry(p)
    x0 = np.zeros(S.dim)
    x0[S.pose] = [10.0, -5.0, 0.6]
    x0[S.twist] = [150.0, 30.0, 0.8]
    x0[S.calib] = np.random.default_rng(5).normal(0.0, 0.02, S.dim_calib)
    x0[S.ripple] = [0.004, -0.001, 0.002]
    x0[S.scale] = -0.003
    dt = 0.008
    ekf.x = x0.copy()
    ekf.P = np.eye(S.dim)
    ekf._propagate_pose(dt)
    ffT = ekf.P[:3, :]  # rows of F P F^T with P = I: (F F^T)[pose, :]

    def prop(x: np.ndarray) -> np.ndarray:
        scale = np.exp(-x[S.scale] - np.mean(x[S.ripple]))
        return se2.compose(x[S.pose], se2.exp(x[S.twist] * dt * scale))

    num = np.eye(S.dim)
    for i in range(S.dim):
        e = np.zeros(S.dim)
        e[i] = 1e-6
        num[:3, i] = (prop(x0 + e) - prop(x0 - e)) / 2e-6
    np.testing.assert_allclose(ffT, (num @ num.T)[:3], atol=1e-6)
    np.testing.assert_allclose(ekf.x[S.pose], prop(x0), atol=1e-12)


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
    frames = _with_fault_and_absent_sensor(run.frames)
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


@pytest.mark.skipif(not HAVE_NUMBA, reason="numba not installed")
def test_the_batch_path_decides_alarms_compiled_as_the_numpy_path_does(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    # GIVEN a drive with a faulty reading of sensor 3 (isolation), two mice's counts of a
    # frame landing in the next (a coast, then the two frames measured together), a
    # garbage frame (a coast, then a second coast that drops both) and sensor 2 absent
    # for ten frames
    p = robot()
    dt = p.estimator.frame_period_s
    run = make_run(p, np.tile([120.0, 40.0, 0.6], (1000, 1)), dt, rng=np.random.default_rng(8))
    frames = _with_fault_and_absent_sensor(run.frames)
    late = frames[300].counts.copy()
    frames[300] = Frame(frames[300].t_start_s, frames[300].t_end_s, late * [[0, 0], [0, 0], [1, 1]],
                        frames[300].present)  # fmt: skip
    nxt = frames[301]
    frames[301] = Frame(nxt.t_start_s, nxt.t_end_s, nxt.counts + late * [[1, 1], [1, 1], [0, 0]],
                        nxt.present)  # fmt: skip
    bad = frames[450]
    garbage = np.array([[40.0, -25.0], [-30.0, 35.0], [20.0, 30.0]])
    frames[450] = Frame(bad.t_start_s, bad.t_end_s, bad.counts + garbage, bad.present)
    ref = EkfOdometry(p, backend="numpy")
    want = [ref.update(f) for f in frames]
    # WHEN the same frames go through the compiled batch path, the numpy step counted
    numpy_frames = []
    original = EkfOdometry._step

    def counted(self, frame, *args, **kwargs):
        numpy_frames.append(frame.t_end_s)
        return original(self, frame, *args, **kwargs)

    monkeypatch.setattr(EkfOdometry, "_step", counted)
    fast = EkfOdometry(p, backend="numba")
    got = fast.update_batch(FrameBatch.from_frames(frames))
    # THEN every decision is the numpy path's: the isolation naming sensor 3, the coast and
    # the merged frame accepted, the garbage frame's two coasts ...
    decisions = [w.gate.decision for w in want]
    assert decisions[600] is Decision.ISOLATE and want[600].gate.sensor == 3
    assert decisions[300:302] == [Decision.COAST, Decision.ACCEPT]
    assert decisions[450:452] == [Decision.COAST, Decision.COAST]
    for j, w in enumerate(want):
        rec = got.record(j)
        assert (rec.decision, rec.sensor) == (w.gate.decision, w.gate.sensor), j
        assert rec.statistic == pytest.approx(w.gate.statistic, rel=1e-9, abs=1e-12)
        assert set(rec.detail) == set(w.gate.detail)
        nis = w.gate.detail.get("nis")
        if nis is not None and math.isfinite(nis):
            assert rec.detail["nis"] == pytest.approx(nis, rel=1e-9)
    # ... the poses, state and covariance to 1e-9 ...
    poses = np.array([[w.pose.x_mm, w.pose.y_mm, w.pose.phi_rad] for w in want])
    np.testing.assert_allclose(got.pose, poses, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(fast.x, ref.x, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(fast.P, ref.P, rtol=1e-9, atol=1e-9 * np.abs(ref.P).max())
    assert fast.updates == ref.updates and fast.last_nis_dof == ref.last_nis_dof
    # ... and only the frames with a sensor absent took the numpy path
    absent = {f.t_end_s for f in frames if not np.all(f.present)}
    assert numpy_frames and set(numpy_frames) == absent


def test_without_numba_the_numpy_path_runs(monkeypatch: pytest.MonkeyPatch) -> None:
    from trimouse.estimator.ekf import kernel_step

    monkeypatch.setattr(kernel_step, "_kern", None)
    monkeypatch.setattr(kernel_step, "HAVE_NUMBA", False)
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


def test_calibration_learns_from_the_rigs_rigidity_only() -> None:
    # GIVEN the filter mid-drive, with a loose calibration prior, and a frame's counts,
    # WHEN the same frame instead carries the counts of another rigid motion (the counts
    # plus H_v du: what a wrong motion prior would make of it), THEN the calibration and
    # ripple states are updated exactly alike (their gain sees the parity relations only),
    # while the twist and pose are not
    # (linearised at the frame's own prior twist: the smoothed twist also damps the full
    # gain's dependence on the motion, which the comparison at the end shows)
    p = robot(res_prior_std=0.02, misalign_prior_std_rad=0.01, calib_linearisation_s=0.0)
    _, run = _run(seed=6, n=400)
    base = EkfOdometry(p, backend="numpy")
    for f in run.frames[:300]:
        base.update(f)
    f = run.frames[300]
    model = base._model
    k, psi = model.calibration(base.x, True, True)
    du = np.array([0.4, -0.25, 0.004])  # mm, mm, rad over the frame
    moved = f.counts.reshape(6) + model.twist_matrix(k, psi) @ du
    def both(full_gain: bool) -> tuple[np.ndarray, np.ndarray, float]:
        a, b = copy.deepcopy(base), copy.deepcopy(base)
        if full_gain:  # the plain Kalman gain, for comparison
            a._calibration_gain = b._calibration_gain = lambda *args: None
        ra = a.update(f)
        rb = b.update(Frame(f.t_start_s, f.t_end_s, moved.reshape(3, 2), f.present))
        assert ra.gate.decision is rb.gate.decision is Decision.ACCEPT
        return a.x - base.x, b.x - base.x, abs(a.x[S.heading] - b.x[S.heading])

    learnt = np.r_[np.arange(S.calib.start, S.calib.stop), np.arange(S.ripple.start, S.ripple.stop)]
    da, db, heading = both(full_gain=False)
    change = np.abs(da[learnt]).max()
    assert change > 1e-6  # the frame did teach them
    # alike up to the noise model's own dependence on the counts (their quantisation bound)
    assert np.abs(da[learnt] - db[learnt]).max() < 1e-3 * change
    assert heading > 1e-4  # while the motion is the counts'
    fa, fb, _ = both(full_gain=True)
    assert np.abs(fa[learnt] - fb[learnt]).max() > 1e-2 * np.abs(fa[learnt]).max()


def test_the_scale_error_is_seen_by_the_pose_only() -> None:
    # GIVEN parameters known to 3 % each (nominal ones, say), WHEN the robot drives,
    # THEN the common scale error keeps its prior (no count tells it), and the pose's
    # covariance carries it: the position variance along the path grows like
    # (scale std * distance)^2
    p = robot()
    p = replace(p, sensors=tuple(replace(s, res_x_mm_std=0.03 * s.res_x_mm,
                                         res_y_mm_std=0.03 * s.res_y_mm) for s in p.sensors))
    dt = p.estimator.frame_period_s
    tw = np.tile([300.0, 0.0, 0.0], (1000, 1))  # 2.4 m straight along x
    run = make_run(p, tw, dt, rng=np.random.default_rng(3))
    ekf = EkfOdometry(p)
    var0 = ekf.P[S.scale, S.scale]
    assert var0 == pytest.approx(0.03**2 / 6)  # the mean of six independent log ratios
    for f in run.frames:
        ekf.update(f)
    assert ekf.x[S.scale] == 0.0 and ekf.P[S.scale, S.scale] == pytest.approx(var0)
    along = math.sqrt(ekf.P[0, 0])
    assert along >= 0.95 * math.sqrt(var0) * ekf.x[0]  # the scale, and the ratios not learnt
    calibrated = EkfOdometry(robot())
    for f in run.frames:
        calibrated.update(f)
    assert math.sqrt(calibrated.P[0, 0]) < 0.1 * along


def test_the_floor_ripple_is_tracked_and_keeps_its_turns_out_of_the_heading() -> None:
    # GIVEN drives over a floor whose height changes each sensor's resolution by 0.4 %
    # rms over 200 mm (made independently of the filter by estimator_frames.make_run),
    # WHEN the EKF tracks the ripple, THEN its heading error at the end is, over the
    # drives, well below that of the same filter without ripple states and of the thesis
    # method (which read one sensor's longer counts as a turn)
    floor = dict(scale_ripple_rms=0.004, scale_ripple_length_mm=200.0)
    p = robot(**floor)
    flat = robot(scale_ripple_rms=0.0)
    dt = p.estimator.frame_period_s
    errs = {"ripple": [], "none": [], "thesis": []}
    for seed in range(6):
        rng = np.random.default_rng(40 + seed)
        run = make_run(p, smooth_twists(rng, 2500, dt, speed_mm_s=300.0), dt, rng=rng,
                       ripple_rms=0.004, ripple_length_mm=200.0)
        for name, params, method in (("ripple", p, Method.EKF), ("none", flat, Method.EKF),
                                     ("thesis", p, Method.THESIS)):
            est = make_estimator(method, params)
            for f in run.frames:
                res = est.update(f)
            errs[name].append(abs(res.pose.phi_rad - run.truth[-1, 2]))
    rms = {k: math.sqrt(np.mean(np.square(v))) for k, v in errs.items()}
    assert rms["ripple"] < 0.6 * rms["none"], rms
    assert rms["ripple"] < 0.6 * rms["thesis"], rms


@pytest.mark.skipif(not HAVE_NUMBA, reason="numba not installed")
def test_the_calibration_linearisation_point_is_the_same_on_every_path() -> None:
    # GIVEN a loose calibration prior (self-calibration from nominal parameters) and the
    # calibration Jacobian taken at the twist averaged over 0.1 s, WHEN the same drive
    # (with a fault and an absent sensor: the kernel's fallbacks) runs on the numpy path,
    # the compiled kernel frame by frame, the compiled batch and filterpy, THEN all four
    # agree to 1e-9, and differ from the filter linearised at each frame's prior twist
    from trimouse.estimator.records import FrameBatch
    from trimouse.estimator.step_batch import run_batch

    loose = {"res_prior_std": 0.02, "misalign_prior_std_rad": 0.01}
    p = robot(calib_linearisation_s=0.1, **loose)
    _, run = _run(seed=3)
    frames = _with_fault_and_absent_sensor(run.frames)
    ests = {b: EkfOdometry(p, backend=b) for b in ("numpy", "numba", "filterpy")}
    for f in frames:
        for est in ests.values():
            est.update(f)
    batch = EkfOdometry(p, backend="numba")
    run_batch(batch, FrameBatch.from_frames(frames))
    ref = ests["numpy"]
    scale = np.abs(ref.P).max()
    for est in (ests["numba"], ests["filterpy"], batch):
        np.testing.assert_allclose(est.x, ref.x, rtol=1e-9, atol=1e-9)
        np.testing.assert_allclose(est.P, ref.P, rtol=1e-9, atol=1e-9 * scale)
    at_prior = EkfOdometry(robot(calib_linearisation_s=0.0, **loose), backend="numba")
    for f in frames:
        at_prior.update(f)
    assert np.abs(at_prior.x[S.calib] - ref.x[S.calib]).max() > 1e-5

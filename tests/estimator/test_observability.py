"""Observability: what the mice can and cannot tell (see estimator.ekf.observability)."""

from __future__ import annotations

import numpy as np
from estimator_frames import make_run, robot, smooth_twists
from scipy.linalg import subspace_angles
from trimouse.estimator.ekf import (
    EkfOdometry,
    observable_projector,
    unobservable_calibration_directions,
)
from trimouse.estimator.kinematics import Geometry, J, calibration_jacobian, twist_jacobian
from trimouse.estimator.state import S

N_FRAMES = 40


def _frames(rng: np.random.Generator) -> np.ndarray:
    return np.column_stack(
        [rng.normal(0, 2, N_FRAMES), rng.normal(0, 2, N_FRAMES), rng.normal(0, 0.03, N_FRAMES)]
    )


def _fisher(g: Geometry, twists: np.ndarray, positions: str) -> np.ndarray:
    """Information of (calibration, u_1..u_M) from M frames, unit count noise.

    Calibration per sensor: (a_x, a_y, psi) with a = log counts per mm, and with
    ``positions`` "radius" the log radius r (p = p_0 e^r), with "free"
    (p_x, p_y); "held": none.
    """
    jac = _jacobian(g, twists) @ _columns(g, positions, len(twists))
    return jac.T @ jac


def _columns(g: Geometry, positions: str, m: int) -> np.ndarray:
    """T (15 + 3M, n): _jacobian's columns (a_x, a_y, psi, p_x, p_y per sensor; twists)
    to the parameterisation ``positions`` (see _fisher)."""
    per = _PER[positions]
    t = np.zeros((15 + 3 * m, 3 * per + 3 * m))
    for i in range(3):
        for a in range(3):
            t[5 * i + a, per * i + a] = 1.0
        if positions == "radius":  # d/dr = p . d/dp
            t[5 * i + 3 : 5 * i + 5, per * i + 3] = g.positions_mm[i]
        elif positions == "free":
            t[5 * i + 3, per * i + 3] = t[5 * i + 4, per * i + 4] = 1.0
    t[15:, 3 * per :] = np.eye(3 * m)
    return t


_PER = {"held": 3, "radius": 4, "free": 5}


def _predicted_null(g: Geometry, twists: np.ndarray, positions: str) -> np.ndarray:
    per = _PER[positions]
    n_cal = 3 * per
    m = len(twists)
    dirs = []
    # global scale: all log resolutions +1, every twist scaled by -1
    d = np.zeros(n_cal + 3 * m)
    for i in range(3):
        d[per * i : per * i + 2] = 1.0
    d[n_cal:] = -twists.reshape(-1)
    dirs.append(d)
    if positions == "radius":
        # the rig's size against the turn rate: every r + 1, omega scaled by -1
        d = np.zeros(n_cal + 3 * m)
        for i in range(3):
            d[per * i + 3] = 1.0
        d[n_cal + 2 :: 3] = -twists[:, 2]
        dirs.append(d)
    if positions == "free":
        # a rotation of the whole rig: psi_i + 1, p_i + J p_i, v + J v
        d = np.zeros(n_cal + 3 * m)
        for i in range(3):
            d[per * i + 2] = 1.0
            d[per * i + 3 : per * i + 5] = J @ g.positions_mm[i]
        for f, u in enumerate(twists):
            d[n_cal + 3 * f : n_cal + 3 * f + 2] = J @ u[:2]
        dirs.append(d)
        # the reference point: p_i + c, v - omega J c
        for c in np.eye(2):
            d = np.zeros(n_cal + 3 * m)
            for i in range(3):
                d[per * i + 3 : per * i + 5] = c
            for f, u in enumerate(twists):
                d[n_cal + 3 * f : n_cal + 3 * f + 2] = -u[2] * (J @ c)
            dirs.append(d)
    return np.column_stack(dirs)


def _null_space(info: np.ndarray) -> np.ndarray:
    w, v = np.linalg.eigh(info)
    return v[:, w < 1e-9 * w.max()]


def test_fisher_null_space_with_positions_contains_scale_rotation_and_reference_point() -> None:
    # GIVEN many varied frames, WHEN resolutions, orientations AND positions are unknown,
    # THEN docs/model.md's unobservable directions (global scale, rotation of the whole rig,
    # the reference point x 2) and the rig's size against the rotation rate
    # (p_i -> (1 + l) p_i, omega -> (1 - l) omega) are in the information's null space.
    # (Numerically the null space has one more, position-dominated direction for a
    # generic geometry, two for the symmetric nominal one: the positions are a calibration
    # matter for the offline calibrator, and the filter holds them.)
    g = Geometry.from_params(robot())
    tw = _frames(np.random.default_rng(1))
    info = _fisher(g, tw, "free")
    pred = _predicted_null(g, tw, "free")
    size = np.zeros(pred.shape[0])
    for i in range(3):
        size[5 * i + 3 : 5 * i + 5] = g.positions_mm[i]
    size[15 + 2 :: 3] = -tw[:, 2]
    pred = np.column_stack([pred, size])
    null = _null_space(info)
    assert np.linalg.matrix_rank(pred) == 5
    assert np.max(subspace_angles(pred, null)) < 1e-6  # pred inside the null space
    assert 5 <= null.shape[1] <= 7


def test_fisher_null_space_of_the_filter_state_is_the_global_scale() -> None:
    # With the positions held (as the filter does), only the global scale is exactly
    # unobservable; the common misalignment is then observable only through the positions.
    g = Geometry.from_params(robot())
    tw = _frames(np.random.default_rng(2))
    null = _null_space(_fisher(g, tw, "held"))
    assert null.shape[1] == 1
    assert np.max(subspace_angles(null, _predicted_null(g, tw, "held"))) < 1e-6
    # the filter's two held directions are the scale and the common misalignment
    u = unobservable_calibration_directions()
    assert np.allclose(u.T @ u, np.eye(2))
    assert np.allclose(observable_projector() @ u, 0.0)


def test_the_sensors_radii_are_not_told_from_their_calibration() -> None:
    # GIVEN varied frames (sideways motion too), WHEN each sensor's radius is unknown
    # besides its resolutions and orientation, THEN the information's null space holds the
    # global scale and the common radius against the turn rate, and more: on the nominal
    # rig (each sensor's x axis tangential) the radii add nothing the mice can tell apart
    # from a calibration change (3 parameters, 3 more null directions), on a generic rig one
    # combination. So radius states would hold the positions' prior, not learn them: the
    # positions are the offline calibrator's (trimouse calibrate), and an error in them
    # the filter cannot find turns a straight run into a turn.
    tw = _frames(np.random.default_rng(2))
    nominal = Geometry.from_params(robot())
    rng = np.random.default_rng(0)
    generic = Geometry(nominal.positions_mm + rng.normal(0, 5, (3, 2)),
                       nominal.orientations_rad + rng.normal(0, 0.2, 3),
                       nominal.counts_per_mm, nominal.y_signs)
    for g, radius_null in ((nominal, 4), (generic, 3)):
        null = _null_space(_fisher(g, tw, "radius"))
        assert null.shape[1] == radius_null
        pred = _predicted_null(g, tw, "radius")  # the scale and the common radius
        assert np.max(subspace_angles(pred, null)) < 1e-6
        assert _null_space(_fisher(g, tw, "held")).shape[1] == 1


def test_long_drive_keeps_unobservable_at_prior_and_learns_the_observable() -> None:
    # GIVEN a true calibration that differs from the given one in observable ways (ratios,
    # relative misalignments) and in unobservable ways (a common scale and rotation),
    # WHEN the robot drives for a long time, THEN the estimate's unobservable part stays at
    # its prior (zero) and its observable part converges to the truth's. (A loose
    # calibration prior, as for a robot whose calibration is only roughly known.)
    p = robot(res_prior_std=0.01, misalign_prior_std_rad=0.005)
    dt = p.estimator.frame_period_s
    delta = np.zeros(S.dim_calib)  # true offsets (a_x, a_y, b) per sensor
    delta[S.calib_res_offsets()] = [0.03, -0.01, 0.0, 0.02, 0.01, -0.015]
    delta[S.calib_misalign_offsets()] = [0.01, -0.004, 0.0]
    truth = p
    for i, s in enumerate(p.sensors):
        a_x, a_y, b = delta[3 * i : 3 * i + 3]
        truth = truth.with_sensor(
            i + 1, res_x_mm=s.res_x_mm * np.exp(-a_x), res_y_mm=s.res_y_mm * np.exp(-a_y),
            orientation_rad=s.orientation_rad + b,
        )
    rng = np.random.default_rng(4)
    run = make_run(p, smooth_twists(rng, 15000, dt), dt, rng=rng, true_params=truth)
    ekf = EkfOdometry(p)
    for f in run.frames:
        ekf.update(f)
    est = ekf.x[S.calib]
    u = unobservable_calibration_directions()
    proj = observable_projector()
    assert np.abs(u.T @ est).max() < 1e-9  # unobservable: exactly at the prior
    assert np.abs(u.T @ delta).max() > 0.005  # ... although the truth's is not
    err = proj @ est - proj @ delta
    assert np.abs(err).max() < 0.003, err  # observable: converged (prior std 0.01)
    assert ekf.health_failures == 0


def _turn_pattern_residual(g: Geometry, twists: np.ndarray) -> float:
    """How well the counts tell the x-axis scale pattern that reads as a turn from the
    radii: sensor i's x-axis log resolution + e_i with e = (1, -1/2, -1/2), its position
    scaled by 1 - e_i (so that its turning counts stay), the y axes' scales and every
    frame's twist free. The smallest count change this can make, relative to the change
    the scale pattern alone makes (0: the mice cannot tell it)."""
    info_cols = 15 + 3 * len(twists)
    e = np.array([1.0, -0.5, -0.5])
    d = np.zeros(info_cols)
    for i in range(3):
        d[5 * i] = e[i]
        d[5 * i + 3 : 5 * i + 5] = -e[i] * g.positions_mm[i]
    jac = _jacobian(g, twists)
    free = [5 * i + 1 for i in range(3)] + list(range(15, info_cols))
    fixed = jac @ d
    coef, *_ = np.linalg.lstsq(jac[:, free], -fixed, rcond=None)
    scale_only = np.zeros(info_cols)
    scale_only[[0, 5, 10]] = e
    return float(np.linalg.norm(fixed + jac[:, free] @ coef) / np.linalg.norm(jac @ scale_only))


def _jacobian(g: Geometry, twists: np.ndarray) -> np.ndarray:
    """d counts / d (per sensor a_x, a_y, psi, p_x, p_y; every frame's twist), unit noise."""
    m = len(twists)
    jac = np.zeros((6 * m, 15 + 3 * m))
    hv = twist_jacobian(g)
    for f, u in enumerate(twists):
        cj = calibration_jacobian(g, u, 1.0)
        rows = slice(6 * f, 6 * f + 6)
        block = cj.copy()
        for i in range(3):
            block[:, 5 * i] *= g.counts_per_mm[i, 0]  # d/d log k = k d/dk
            block[:, 5 * i + 1] *= g.counts_per_mm[i, 1]
        jac[rows, :15] = block
        jac[rows, 15 + 3 * f : 18 + 3 * f] = hv
    return jac


def test_a_robot_that_never_moves_sideways_cannot_tell_scale_errors_from_radius_errors() -> None:
    # GIVEN a differential-drive robot (straights, arcs and turns, never a sideways
    # motion), WHEN the resolutions and the sensors' radii are both uncertain (nominal
    # parameters), THEN the x-axis scale pattern that makes a straight run read as a turn,
    # together with radii that keep the turning counts, changes no count: in a straight
    # it is a turn, in a turn a radius. So the heading a straight run picks up from it is
    # the same for every estimator of the mice alone, the thesis method's and the EKF's
    # (which takes the radius error into the scales it learns in turns). One sideways
    # motion in the drive tells them apart.
    g = Geometry.from_params(robot())
    rng = np.random.default_rng(4)
    diff_drive = _frames(rng)
    diff_drive[:, 1] = 0.0
    assert _turn_pattern_residual(g, diff_drive) < 1e-9
    holonomic = _frames(rng)
    assert _turn_pattern_residual(g, holonomic) > 0.05

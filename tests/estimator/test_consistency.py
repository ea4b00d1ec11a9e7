"""Statistical consistency: seeded Monte-Carlo NEES and NIS inside 95 % chi-squared bounds.

The truth follows the filter's own process model (the body twist a random walk at the
robot's acceleration limits over each frame, from rest; each sensor's floor ripple a
Gauss-Markov process in its own travel) and its measurement model (exact kinematics,
cumulative quantisation to whole counts, white texture noise proportional to the
distance), so the test checks the filter's algebra and its noise bookkeeping, the ripple's
common scale in the pose included, not the tuning to some other motion.
"""

from __future__ import annotations

import numpy as np
import pytest
from estimator_frames import EDGE_QUANTISED_RMS, make_run, robot
from scipy.stats import chi2
from trimouse.estimator.ekf import EkfOdometry, observable_projector
from trimouse.estimator.params import RobotParams
from trimouse.estimator.state import S

N_RUNS = 30
N_FRAMES = 1000
NIS_EVERY = 25  # decimated, so that the NIS samples are nearly independent


def limit_twists(rng: np.random.Generator, n: int, dt: float, limits: np.ndarray) -> np.ndarray:
    """The filter's twist process: a random walk of (limit * dt) per frame."""
    steps = rng.normal(size=(n, 3)) * (limits * dt)
    return np.cumsum(steps, axis=0)


def draw_truth(p: RobotParams, rng: np.random.Generator) -> RobotParams:
    """True calibration drawn from the filter's prior (its observable part)."""
    cfg = p.estimator
    std = np.zeros(S.dim_calib)
    std[S.calib_res_offsets()] = cfg.res_prior_std
    std[S.calib_misalign_offsets()] = cfg.misalign_prior_std_rad
    delta = observable_projector() @ (rng.normal(size=S.dim_calib) * std)
    out = p
    for i, s in enumerate(p.sensors):
        a_x, a_y, b = delta[3 * i : 3 * i + 3]
        out = out.with_sensor(
            i + 1,
            res_x_mm=s.res_x_mm * np.exp(-a_x),
            res_y_mm=s.res_y_mm * np.exp(-a_y),
            orientation_rad=s.orientation_rad + b,
        )
    return out


@pytest.mark.parametrize("persistence_frames", [1.0, None])
def test_nees_and_nis_inside_95_percent_bounds(persistence_frames: float | None) -> None:
    # limits of a gentle robot, so that 1000 frames of its random walk stay a drive. The
    # NIS is each frame's own: it holds for the white quantisation model (persistence 1);
    # the default's persistence divides the quantisation's variance by the rate its phase
    # turns, for the information of many frames, and so lowers a frame's NIS by design
    # (docs/model.md), while the final pose's NEES must hold with it. make_run's mice
    # round down, so a reversal moves no edge: the filter is told so
    persistence = {} if persistence_frames is None else {
        "quantisation_persistence_frames": persistence_frames}
    persistence["reversal_dead_band_counts"] = 0.0
    p = robot(
        report_jitter_s=0.0, poll_interpolation_gain=0.0, max_accel_mm_s2=300.0,
        max_angular_accel_rad_s2=1.5, quantisation_count_rms=EDGE_QUANTISED_RMS,
        scale_ripple_rms=0.004, scale_ripple_length_mm=200.0, **persistence,
    )
    cfg = p.estimator
    dt = cfg.frame_period_s
    limits = np.array([cfg.max_accel_mm_s2, cfg.max_accel_mm_s2, cfg.max_angular_accel_rad_s2])
    nees, nis, nis_dof = [], [], []
    for seed in range(N_RUNS):
        rng = np.random.default_rng(1000 + seed)
        run = make_run(
            p, limit_twists(rng, N_FRAMES, dt, limits), dt, rng=rng,
            distance_noise_mm2_per_mm=cfg.distance_noise_mm_per_sqrt_m**2 / 1000.0, hold=True,
            ripple_rms=cfg.scale_ripple_rms, ripple_length_mm=cfg.scale_ripple_length_mm,
            true_params=draw_truth(p, rng),
        )
        ekf = EkfOdometry(p)
        for k, f in enumerate(run.frames):
            res = ekf.update(f)
            if k % NIS_EVERY == NIS_EVERY - 1 and ekf.last_nis_dof:
                nis.append(ekf.last_nis)
                nis_dof.append(ekf.last_nis_dof)
        # NEES at the end of each run: one independent sample per run (the errors of one
        # run at several times are strongly correlated, which would make the bounds lie).
        e = np.array([res.pose.x_mm, res.pose.y_mm, res.pose.phi_rad]) - run.truth[-1]
        nees.append(float(e @ np.linalg.solve(res.pose.covariance, e)))
        assert ekf.health_failures == 0
    n = len(nees)
    lo, hi = chi2.ppf([0.025, 0.975], 3 * n) / n
    assert lo <= np.mean(nees) <= hi, (np.mean(nees), lo, hi)
    dof = int(np.sum(nis_dof))
    lo, hi = chi2.ppf([0.025, 0.975], dof) / len(nis)
    if persistence_frames == 1.0:
        assert lo <= np.mean(nis) <= hi, (np.mean(nis), lo, hi)

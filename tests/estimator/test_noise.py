"""The count noise model (estimator/noise.py) against the simulator's truth, and its keys."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
from estimator_frames import make_run, robot
from trimouse.devices.framer import frames_from_items
from trimouse.devices.simulator import SURFACES, SimConfig, simulate
from trimouse.devices.simulator.polling import readout
from trimouse.estimator.config import EstimatorConfig
from trimouse.estimator.ekf import EkfOdometry
from trimouse.estimator.errors import InputError
from trimouse.estimator.factory import make_estimator
from trimouse.estimator.kinematics import Geometry
from trimouse.estimator.method_types import Method
from trimouse.estimator.noise import CountNoise, carried_rounding_mean
from trimouse.estimator.params_toml import parse_params
from trimouse.estimator.state import S

_NO_FLOOR = replace(SURFACES["flat"], height_std_frac=0.0, noise_mm2_per_mm=0.0)


@pytest.fixture(scope="module")
def framed_errors():
    """Per frame of an agile drive on a floor without ripple or texture (so only the
    quantisation and the mice's timing are left): the counts, the frame's true count-space
    motion (the simulator's own sensor readings, interpolated at the frame's edges), and
    the report intervals the framer knew."""
    result = simulate("agile", SimConfig.for_surface("flat", surface=_NO_FLOOR), seed=2)
    frames = list(frames_from_items(result.reports, 0.008, result.source().report_interval_s))
    t0 = np.array([f.t_start_s for f in frames])
    t1 = np.array([f.t_end_s for f in frames])
    z = np.array([f.counts.reshape(6) for f in frames])
    true = np.zeros_like(z)
    for i, st in enumerate(result.sensors):
        for a in range(2):
            q = st.poll_measured_counts[:, a]
            ts = st.poll_sample_times_s
            true[:, 2 * i + a] = np.interp(t1, ts, q) - np.interp(t0, ts, q)
    return result, z, true, frames[0].report_interval_s


@pytest.mark.parametrize(("lo", "hi"), [(0.2, 1.5), (1.5, 5.0), (5.0, 20.0), (20.0, 60.0),
                                        (60.0, 200.0)])
def test_edge_variance_matches_the_simulated_quantisation_and_timing(framed_errors, lo, hi):
    # GIVEN the simulator's own count-space truth (independent of the model), THEN the
    # frames' count errors have the variance the model gives them, within 40 %, from
    # mice that report less than once a poll to 1 m/s (where the timing dominates; the
    # model's 0.1 ms rms is the 125 Hz mice's read lead, 1 kHz mice's is 72 us)
    result, z, true, intervals = framed_errors
    config = replace(result.config.nominal.estimator, distance_noise_mm_per_sqrt_m=0.0)
    noise = CountNoise(config, Geometry.from_params(result.true_params).counts_per_mm)
    a = np.abs(true)
    sel = (a >= lo) & (a < hi)
    assert sel.sum() > 500
    emp = float(np.mean((z - true)[sel] ** 2))
    model = np.array([noise.variance(true[k], z[k], None, 0.008, intervals)
                      for k in range(len(z))])
    mod = float(np.mean(model[sel]))
    # at speed the timing term dominates, and the model's 0.1 ms is the 125 Hz mice's
    # read lead, where these 1 kHz mice's is 72 us: (0.72)^2 of its variance
    lower = 0.45 if lo >= 20.0 else 0.6
    assert lower * mod <= emp <= 1.4 * mod, (emp, mod)


def test_lsq_keeps_the_counts_sum_exact_at_1_ms_frames() -> None:
    # GIVEN a long constant arc at 1 ms frames (counts of 0-3 per frame, each quantised),
    # THEN lsq's end heading is the counts' own to a fraction of a count: its weights
    # move slowly, so consecutive frames' quantisation errors cancel (weights from each
    # frame's own counts let the pose random-walk by a fraction of a count per frame)
    p = robot(frame_period_s=0.001)
    tw = np.tile([150.0, 40.0, 0.5], (20000, 1))
    run = make_run(p, tw, 0.001, rng=np.random.default_rng(1), hold=True)
    est = make_estimator(Method.LSQ, p)
    for f in run.frames:
        res = est.update(f)
    lever_count = 0.0635 / 104.0  # rad: one count across the sensors' 104 mm baseline
    assert abs(res.pose.phi_rad - run.truth[-1, 2]) < 2.0 * lever_count
    assert math.hypot(res.pose.x_mm - run.truth[-1, 0], res.pose.y_mm - run.truth[-1, 1]) < 1.0


def test_a_phase_in_a_random_walk_stays_alike_for_as_many_frames_as_the_model_says() -> None:
    # GIVEN an edge's sub-count phase moved only by a random walk of s count^2 a frame
    # (a steady whole count per frame, so no drift), its errors frac(phase) - 1/2, THEN
    # the number of frames that err alike (the variance of a long mean against one
    # error's over n) is 1 / rate within 30 % (the rate not held here); theory for this
    # walk: 1 / (15 s)
    config = replace(EstimatorConfig(), quantisation_persistence_frames=1000.0)
    noise = CountNoise(config, np.full((3, 2), 15.75))
    rng = np.random.default_rng(4)
    for s in (0.002, 0.005):
        phase = np.cumsum(rng.normal(0.0, math.sqrt(s), size=(200, 20000)), axis=1)
        err = phase - np.floor(phase) - 0.5
        n = 2000
        means = err[:, : (err.shape[1] // n) * n].reshape(200, -1, n).mean(axis=2)
        alike = float(np.var(means) * n / np.var(err))
        model = 1.0 / float(noise.phase_turn_rate(np.array([17.0]), np.array([s]))[0])
        assert 0.7 * model <= alike <= 1.3 * model, (s, alike, model)


def test_the_ekf_divides_only_the_quantisation_by_the_phase_s_turns() -> None:
    # GIVEN one axis moving 17.02 counts a frame (its phase turns once in 50 frames) and
    # one moving 17.5 (it alternates), on a floor without texture, THEN the EKF's edge
    # variance is the white model's with the quantisation share times 1 / rate, at most
    # quantisation_persistence_frames; lsq's (no scatter passed) is the white model's
    config = replace(EstimatorConfig(), distance_noise_mm_per_sqrt_m=0.0, report_jitter_s=0.0)
    noise = CountNoise(config, np.full((3, 2), 15.75))
    z = np.array([17.02, 17.5, 0.0, 3.0, 40.0, 2.25])
    white = noise.quantisation_variance(z, z, 0.008)
    quant = np.minimum(np.abs(z), noise.edge_quantisation(z, 0.008))
    ekf = noise.quantisation_variance(z, z, 0.008, scatter=np.zeros(6))
    factor = (ekf - white) / np.where(quant > 0, quant, 1.0) + 1.0
    assert factor[0] == pytest.approx(20.0)  # 1/0.02 = 50 frames, held at 20
    assert factor[1] == pytest.approx(2.0)
    assert factor[3] == pytest.approx(20.0) and factor[5] == pytest.approx(4.0)
    assert ekf[2] == pytest.approx(white[2])  # standing still: nothing to multiply
    textured = noise.quantisation_variance(z, z, 0.008, scatter=np.full(6, 1.0 / 12.0))
    np.testing.assert_allclose(textured, white, rtol=1e-12)  # a scattered phase: white
    one = CountNoise(replace(config, quantisation_persistence_frames=1.0), np.full((3, 2), 15.75))
    np.testing.assert_allclose(one.quantisation_variance(z, z, 0.008, scatter=np.zeros(6)),
                               white, rtol=1e-12)


@pytest.mark.parametrize(("key", "replacement"), [
    ("accel_psd_mm2_s3", "max_accel_mm_s2"),
    ("scale_noise_rms", "scale_ripple_rms"),
    ("distance_noise_count2_per_count", "distance_noise_mm_per_sqrt_m"),
    ("asynchrony_gain", "poll_interpolation_gain"),
])
def test_a_key_of_an_earlier_version_names_what_replaced_it(key: str, replacement: str) -> None:
    text = "\n".join(
        f'[[sensor]]\nx_mm = {x}\ny_mm = {y}\norientation_deg = {o}\nres_x_mm = 0.0635\n'
        f'res_y_mm = 0.0635\n' for x, y, o in ((0, 60, 0), (-52, -30, 120), (52, -30, 240))
    ) + f"\n[estimator]\n{key} = 1.0\n"
    with pytest.raises(InputError, match=replacement) as err:
        parse_params(text, "old.toml")
    assert err.value.line is not None and key in str(err.value)


@pytest.mark.parametrize("backend", ["numba", "numpy", "filterpy"])
def test_a_reversal_of_an_axis_unpins_its_residual(backend: str) -> None:
    # GIVEN a run along an arc and back along it (every sensor axis moving at some tens
    # of counts a frame, then the other way), through two filters alike but for
    # reversal_count_rms (0.577 and the default, 0)
    p = robot(reversal_count_rms=0.577)
    still = robot()
    dt = p.estimator.frame_period_s
    there, back = np.tile([250.0, -100.0, 0.8], (60, 1)), np.tile([-250.0, 100.0, -0.8], (60, 1))
    tw = np.vstack([there, back])
    run = make_run(p, tw, dt, rng=np.random.default_rng(2))
    ekf, ref = EkfOdometry(p, backend=backend), EkfOdometry(still, backend=backend)
    rho = np.arange(S.residual.start, S.residual.stop)
    flips = []
    for f in run.frames:
        before = None if ekf._prev_zhat_rate is None else ekf._prev_zhat_rate.copy()
        ekf.update(f)
        ref.update(f)
        if before is not None:
            flipped = ekf._prev_zhat_rate * before < 0.0
            if flipped.any():
                # THEN the frame whose posterior count rate changes sign on some axes
                # leaves those axes' residual variance larger by 0.577^2, the others alike
                diff = np.diag(ekf.P)[rho] - np.diag(ref.P)[rho]
                np.testing.assert_allclose(diff[flipped], 0.577**2, rtol=1e-9)
                np.testing.assert_allclose(diff[~flipped], 0.0, atol=1e-12)
                flips.append(f.t_end_s)
                break
        np.testing.assert_array_equal(ekf.P, ref.P)  # no reversal yet: the same filter
    assert flips and flips[0] > 60 * dt  # at the reversal, not before


def test_the_rounding_mean_follows_a_mouse_that_truncates_toward_zero() -> None:
    # GIVEN 4000 copies of the simulator's mouse readout (devices.simulator.polling: the
    # integer part of the unreported travel, toward zero), each from its own sub-count
    # phase, driven 3.4 counts forward, 2.7 back, 0.6 forward, 5 back in steps of 0.05
    rng = np.random.default_rng(5)
    legs = [(3.4, 68), (-2.7, 54), (0.6, 12), (-5.0, 100)]
    steps = np.concatenate([np.full(n, d / n) for d, n in legs])
    travel = np.concatenate([[0.0], np.cumsum(steps)])
    phases = rng.uniform(0.0, 1.0, 4000)
    remainders = np.empty((phases.size, travel.size))
    for j, u in enumerate(phases):
        q = np.column_stack([u + travel, -(u + travel)])
        counts, _ = readout(q, limit=10**6, carry=True)
        remainders[j] = q[:, 0] - np.cumsum(counts[:, 0])  # true minus reported
        assert np.allclose(q[:, 1] - np.cumsum(counts[:, 1]), -remainders[j])
    measured = remainders.mean(axis=0)
    # THEN the filter's mean remainder, carried step by step from the first window's
    # (0, 1), is the copies' mean along the whole path, through every reversal's dead band
    carried = np.empty(travel.size)
    carried[0] = mean = 0.5
    for k, d in enumerate(steps):
        mean = float(carried_rounding_mean(np.array([mean]), np.array([d]), 1.0)[0])
        carried[k + 1] = mean
    np.testing.assert_allclose(carried, measured, atol=0.02)
    assert np.ptp(measured) > 0.95  # the mean went from side to side: the test can tell
    # and a mouse that rounds down keeps its remainder in (0, 1) whichever way it moves:
    # a constant mean, which dead band 0 leaves where it is
    down = np.empty_like(remainders)
    for j, u in enumerate(phases):
        q = np.column_stack([u + travel, u + travel])
        counts, _ = readout(q, limit=10**6, carry=True, rounds_down=True)
        down[j] = q[:, 0] - np.cumsum(counts[:, 0])
    assert down.min() >= 0.0 and down.max() < 1.0
    np.testing.assert_allclose(down.mean(axis=0), 0.5, atol=0.02)
    assert carried_rounding_mean(np.array([0.0]), np.array([-0.7]), 0.0)[0] == 0.0


@pytest.mark.parametrize("backend", ["numba", "numpy", "filterpy"])
def test_the_ekf_told_its_mice_round_toward_zero_keeps_reversals_out_of_the_pose(
    backend: str,
) -> None:
    # GIVEN runs along an arc and back, six times, from mice that round toward zero
    # (every reversal moves each axis's error by a count), through the default EKF (dead
    # band 1) and one told its mice round down (dead band 0)
    there = np.tile([150.0, -60.0, 0.5], (25, 1))
    tw = np.vstack([there, -there] * 6)
    told, untold = [], []
    for seed in range(4):
        for est, out in ((robot(), told), (robot(reversal_dead_band_counts=0.0), untold)):
            run = make_run(est, tw, est.estimator.frame_period_s, toward_zero=True,
                           rng=np.random.default_rng(seed))
            ekf = EkfOdometry(est, backend=backend)
            err = []
            for f, true in zip(run.frames, run.truth, strict=True):
                p = ekf.update(f).pose
                err.append(math.hypot(p.x_mm - true[0], p.y_mm - true[1]))
            out.append(math.sqrt(np.mean(np.square(err))))
    # THEN the told filter's path is nearer the truth (the other takes each reversal's
    # count for motion: about twice the error)
    assert np.mean(told) < 0.75 * np.mean(untold), (told, untold)


def test_a_shift_of_the_rounding_mean_moves_the_residual_and_loosens_it() -> None:
    # GIVEN the numpy filter on a run along an arc and back (mice rounding toward zero),
    # each frame's end watched: the rounding means and the residual before and after
    p = robot()
    there = np.tile([150.0, -60.0, 0.5], (25, 1))
    run = make_run(p, np.vstack([there, -there] * 2), p.estimator.frame_period_s,
                   toward_zero=True, rng=np.random.default_rng(3))
    ekf = EkfOdometry(p, backend="numpy")
    carry = ekf._carry_count_rate
    rho = np.arange(S.residual.start, S.residual.stop)
    seen = []

    def watched(rate: np.ndarray, dt: float, anchored: np.ndarray) -> None:
        mean, x, var = ekf._rounding[:6].copy(), ekf.x[rho].copy(), np.diag(ekf.P)[rho]
        carry(rate, dt, anchored)
        seen.append((ekf._rounding[:6] - mean, ekf.x[rho] - x, np.diag(ekf.P)[rho] - var))

    ekf._carry_count_rate = watched
    for f in run.frames:
        ekf.update(f)
    shifts, moves, loosened = (np.array(a) for a in zip(*seen, strict=True))
    # THEN every shift of a mean moved that axis's residual by minus the shift and added
    # its square to the residual's variance, and nothing else moved them
    np.testing.assert_allclose(moves, -shifts, atol=1e-12)
    np.testing.assert_allclose(loosened, shifts**2, atol=1e-12)
    # the means went from side to side with the reversals, and stayed in the band
    assert np.abs(shifts).sum(axis=0).min() > 1.5
    assert np.abs(ekf._rounding[:6]).max() <= 0.5

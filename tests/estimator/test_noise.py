"""The count noise model (estimator/noise.py) against the simulator's truth, and its keys."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
from estimator_frames import make_run, robot
from trimouse.devices.framer import frames_from_items
from trimouse.devices.simulator import SURFACES, SimConfig, simulate
from trimouse.estimator.config import EstimatorConfig
from trimouse.estimator.ekf import EkfOdometry
from trimouse.estimator.errors import InputError
from trimouse.estimator.factory import make_estimator
from trimouse.estimator.kinematics import Geometry
from trimouse.estimator.method_types import Method
from trimouse.estimator.noise import CountNoise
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
    # reversal_count_rms (the default, 0)
    p = robot()
    still = robot(reversal_count_rms=0.0)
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

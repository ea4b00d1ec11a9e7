"""The benchmarks' own helpers (benchmarks/common.py, families.py, diagnosis.py), checked
independently."""

from __future__ import annotations

import sys

import numpy as np
import pytest
from benchmark_modules import load_benchmark
from estimator_frames import make_run, robot
from trimouse.estimator.ekf import EkfOdometry

lag_autocorrelation = load_benchmark("common.py").lag_autocorrelation


def _pairs_correlation(frames: np.ndarray, values: np.ndarray, lag: int) -> float:
    """The same statistic the slow way: every pair of values exactly ``lag`` frames apart."""
    at = dict(zip(frames.tolist(), values.tolist(), strict=True))
    pairs = [(at[f], at[f + lag]) for f in frames.tolist() if f + lag in at]
    a, b = np.array(pairs).T
    return float(np.corrcoef(a, b)[0, 1])


def test_the_lag_autocorrelation_of_a_gappy_ar1_sequence() -> None:
    # GIVEN an AR(1) sequence (coefficient 0.6) with a third of its frames missing
    rng = np.random.default_rng(5)
    x = np.empty(30_000)
    x[0] = rng.normal()
    for k in range(1, x.size):
        x[k] = 0.6 * x[k - 1] + rng.normal()
    frames = np.flatnonzero(rng.random(x.size) > 1.0 / 3.0)
    values = x[frames]
    # WHEN its autocorrelation is taken at lags 1, 2, 5
    lags = (1, 2, 5)
    got = lag_autocorrelation(frames, values, lags)
    # THEN it is the pairs' correlation exactly, and near 0.6^lag
    for lag, g in zip(lags, got, strict=True):
        assert g == pytest.approx(_pairs_correlation(frames, values, lag), abs=1e-12)
        assert g == pytest.approx(0.6**lag, abs=0.03)
    # and a white sequence's is near 0
    white = lag_autocorrelation(frames, rng.normal(size=frames.size), lags)
    assert np.all(np.abs(white) < 0.03)


def test_a_pair_across_a_gap_does_not_count() -> None:
    # GIVEN values only at even frames, WHEN lag 1 is asked, THEN there is no pair (nan);
    # lag 2 pairs neighbours in the values
    frames = np.arange(0, 40, 2)
    values = np.arange(frames.size, dtype=float) ** 2
    got = lag_autocorrelation(frames, values, (1, 2))
    assert np.isnan(got[0])
    assert got[1] == pytest.approx(np.corrcoef(values[:-1], values[1:])[0, 1], abs=1e-12)


def test_a_setting_over_a_family_s_floor_replaces_it() -> None:
    # GIVEN the tiles family, whose floor tells the filter no texture noise
    families = load_benchmark("families.py")
    tiles = families.FAMILIES["agile-tiles"]
    # WHEN a drive is set up with and without a texture given over it
    _, told, _ = families.simulate_drive(tiles, 0)
    _, over, _ = families.simulate_drive(tiles, 0, {"distance_noise_mm_per_sqrt_m": 0.2})
    # THEN the family's own figure stands alone, and the setting replaces it, the rest kept
    assert told.estimator.distance_noise_mm_per_sqrt_m == 0.0
    assert over.estimator.distance_noise_mm_per_sqrt_m == 0.2
    assert over.estimator.scale_ripple_length_mm == told.estimator.scale_ripple_length_mm == 100.0


def test_the_pose_step_s_turn_is_all_of_a_first_frame_s_heading(monkeypatch) -> None:
    # GIVEN the diagnosis's split of the EKF's heading into its pose step's turn and its
    # update's own correction, on a turning run from rest (the flat floor's ripple on)
    monkeypatch.setitem(sys.modules, "common", load_benchmark("common.py"))
    monkeypatch.setitem(sys.modules, "families", load_benchmark("families.py"))
    diagnosis = load_benchmark("diagnosis.py")
    p = robot()
    dt = p.estimator.frame_period_s
    run = make_run(p, np.tile([200.0, 50.0, 1.5], (200, 1)), dt, rng=np.random.default_rng(3))
    est = EkfOdometry(p)
    assert est.ripple
    heading, by_update = 0.0, []
    for f in run.frames:
        phi = est.update(f).pose.phi_rad
        by_update.append(phi - heading - diagnosis.pose_step_turn(est, f.dt_s))
        heading = phi
    # THEN on the first frame nothing correlates the pose with the counts yet, so the
    # update moves no heading and the frame's turn is the pose step's; later the
    # updates correct the heading through the pose's covariance with the residual
    assert abs(by_update[0]) < 1e-12
    assert np.max(np.abs(by_update[1:])) > 1e-9

"""Self-calibration: a +8 % resolution step of one sensor mid-run (issue 3), seeded."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from benchmark_modules import load_benchmark
from trimouse.devices.simulator import FaultConfig, ResolutionStep, SimConfig
from trimouse.estimator.method_types import Method
from trimouse.estimator.state import S

_common = load_benchmark("common.py")
ate_mm, estimate, run_sim = _common.ate_mm, _common.estimate, _common.run_sim

STEP_T = 20.0


@pytest.fixture(scope="module")
def stepped():
    cfg = replace(SimConfig.for_surface("flat"), faults=FaultConfig(
        resolution_steps=(ResolutionStep(2, STEP_T, 0.08),)))
    return run_sim("random", cfg, 100)


def test_step_is_declared_once_and_learnt_within_10_s(stepped) -> None:
    # GIVEN sensor 2's resolutions 8 % longer from 20 s on, WHEN the EKF self-calibrates,
    # THEN it declares one step, on sensor 2, and its resolutions stay within 1 % of the
    # truth from at most 10 s after the step; the ATE well below that without.
    sim = stepped
    traj, steps, est = estimate(Method.EKF, sim, keep=True)
    assert est.calibration_steps == 1
    true_res = np.array([sim.params.sensors[1].res_x_mm, sim.params.sensors[1].res_y_mm])
    bad_after = None
    for fr, r in zip(sim.frames, steps, strict=True):
        if fr.t_end_s < STEP_T or r.calibration is None:
            continue
        res = true_res / np.exp(r.calibration[3:5])  # sensor 2: its log ratios
        if np.any(np.abs(res / (1.08 * true_res) - 1.0) >= 0.01):
            bad_after = fr.t_end_s - STEP_T
    assert bad_after is not None and bad_after <= 10.0
    # the other sensors were not moved by it
    for i in (1, 3):
        assert np.abs(est.x[S.res(i)]).max() < 0.01
    traj_n, _, _ = estimate(Method.EKF, sim, self_calibration=False)
    assert ate_mm(traj, sim) <= 0.6 * ate_mm(traj_n, sim)


def test_no_step_on_a_fault_free_flat_run() -> None:
    sim = run_sim("random", SimConfig.for_surface("flat"), 100)
    _, _, est = estimate(Method.EKF, sim)
    assert est.calibration_steps == 0

"""The batch path's twist rows (StepBatch.twist, twist_cov) are the filter's own twist
state and its covariance after each frame, as the per-frame path leaves them, on the
compiled rows and on those the Python path finishes (an isolated sensor, coasting)."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
from trimouse.devices.simulator import FaultConfig, Interval, SimConfig, simulate
from trimouse.estimator.factory import make_estimator
from trimouse.estimator.method_types import Decision, Gate, Method
from trimouse.estimator.state import S
from trimouse.estimator.step_batch import DECISION_CODE

from trimouse.pipeline import make_framer, replay_batches


def test_batch_twist_is_the_per_frame_filters_state() -> None:
    faults = FaultConfig(bursts=(Interval(2, 1.0, 1.3),))
    result = simulate("arc", replace(SimConfig(), faults=faults), seed=3)
    params = result.true_params

    batches = list(replay_batches(result.source(), params, Method.EKF, Gate.PARITY))
    twist = np.concatenate([s.twist for _, s in batches])
    twist_cov = np.concatenate([s.twist_cov for _, s in batches])
    decision = np.concatenate([s.decision for _, s in batches])
    assert np.any(decision == DECISION_CODE[Decision.ISOLATE])  # Python-path rows are in

    source = result.source()
    framer, ekf, per_frame, per_frame_cov = make_framer(params, source), None, [], []
    with source:
        for frame in framer.frames(source):
            if ekf is None:
                ekf = make_estimator(Method.EKF, params, gate=Gate.PARITY,
                                     start_time_s=frame.t_start_s)  # fmt: skip
            ekf.update(frame)
            per_frame.append(ekf.x[S.twist].copy())
            per_frame_cov.append(ekf.P[S.twist, S.twist].copy())
    np.testing.assert_array_equal(twist, np.array(per_frame))
    np.testing.assert_array_equal(twist_cov, np.array(per_frame_cov))
    assert np.max(np.abs(twist[:, 0])) > 100.0  # mm/s: the robot drove


def test_methods_without_a_twist_say_so() -> None:
    result = simulate("straight", SimConfig(), seed=0)
    for method in (Method.THESIS, Method.LSQ):
        _, steps = next(replay_batches(result.source(), result.true_params, method,
                                       Gate.NONE))  # fmt: skip
        assert steps.twist is None and steps.twist_cov is None

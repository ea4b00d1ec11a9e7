"""Building the estimator a user chose: :func:`make_estimator` and each method's default gate."""

from __future__ import annotations

from trimouse.estimator.ekf import EkfOdometry
from trimouse.estimator.lsq import LeastSquaresOdometry
from trimouse.estimator.method_types import FrameEstimator, Gate, Method
from trimouse.estimator.params import RobotParams
from trimouse.estimator.thesis import ThesisOdometry


def default_gate(method: Method) -> Gate:
    """The thesis's own distance rule for its method; the parity gate for the others."""
    return Gate.DISTANCE if method is Method.THESIS else Gate.PARITY


def make_estimator(
    method: Method,
    params: RobotParams,
    *,
    gate: Gate | None = None,
    self_calibration: bool = True,
    start_time_s: float = 0.0,
) -> FrameEstimator:
    """Build the chosen estimator; the pose starts at the origin at ``start_time_s``.

    ``gate`` None takes the method's own default (:func:`default_gate`).
    """
    if gate is None:
        gate = default_gate(method)
    if method is Method.THESIS:
        return ThesisOdometry(params, gate=gate, start_time_s=start_time_s)
    if method is Method.LSQ:
        return LeastSquaresOdometry(params, gate=gate, start_time_s=start_time_s)
    return EkfOdometry(
        params, gate=gate, self_calibration=self_calibration, start_time_s=start_time_s
    )

"""The estimation methods and gates a user can choose, behind one interface.

``replay``, ``live``, the benchmarks and the notebooks build an estimator with
:func:`make_estimator` and feed it frames; each :meth:`FrameEstimator.update` returns the
pose after that frame and the frame's record (gate decision, innovation), so a frame
is one call and one record.
"""

from __future__ import annotations

import enum
from collections.abc import Mapping
from types import MappingProxyType
from typing import NamedTuple, Protocol

import numpy as np
from trimouse.estimator.params import RobotParams
from trimouse.estimator.records import Frame, PoseSample


class Method(enum.Enum):
    EKF = "ekf"  # the extended Kalman filter with self-calibration (estimator.ekf)
    LSQ = "lsq"  # exact per-frame least squares, no motion prior (estimator.lsq)
    THESIS = "thesis"  # the thesis's algorithm, eqs. 11-26 (estimator.thesis)


class Gate(enum.Enum):
    PARITY = "parity"  # chi-squared test on the parity vector, with isolation
    DISTANCE = "distance"  # the thesis's +-0.5 mm inter-sensor distance rule
    NONE = "none"


class Decision(enum.Enum):
    ACCEPT = "accept"  # all sensors used
    ISOLATE = "isolate"  # one sensor left out, update with the other two
    COAST = "coast"  # no consistent subset: no measurement update
    IDLE = "idle"  # nothing moved: no test needed


_NO_DETAIL: Mapping[str, object] = MappingProxyType({})


# The per-frame values are NamedTuples, not frozen dataclasses: as immutable, and a quarter
# of the cost to build (0.26 us against 1.0 us), which is most of a standing frame's cost.
class GateRecord(NamedTuple):
    """One frame's gate decision (the gate log's JSON Lines row).

    ``statistic`` and ``threshold`` are in the gate's own unit (chi-squared for parity,
    mm of distance change for the distance rule); ``sensor`` is the sensor left out
    (1-3) or None.
    """

    t_s: float
    gate: str
    statistic: float
    threshold: float
    decision: Decision
    sensor: int | None = None
    detail: Mapping[str, object] = _NO_DETAIL

    def to_json_dict(self) -> dict:
        out = {
            "t": self.t_s,
            "gate": self.gate,
            "statistic": self.statistic,
            "threshold": self.threshold,
            "decision": self.decision.value,
            "sensor": self.sensor,
        }
        out.update(self.detail)
        return out


class StepResult(NamedTuple):
    """What one frame gave: the pose after it, and the gate's record (None without gate)."""

    pose: PoseSample
    gate: GateRecord | None = None
    calibration: np.ndarray | None = None  # the current calibration estimate, when estimated


class FrameEstimator(Protocol):
    """Anything that turns frames into poses, one frame per call."""

    def update(self, frame: Frame) -> StepResult: ...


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
        from trimouse.estimator.thesis import ThesisOdometry

        return ThesisOdometry(params, gate=gate, start_time_s=start_time_s)
    if method is Method.LSQ:
        from trimouse.estimator.lsq import LeastSquaresOdometry

        return LeastSquaresOdometry(params, gate=gate, start_time_s=start_time_s)
    from trimouse.estimator.ekf import EkfOdometry

    return EkfOdometry(
        params, gate=gate, self_calibration=self_calibration, start_time_s=start_time_s
    )

"""The interface of the estimation methods: their names, gates, decisions and records.

``replay``, ``live``, the benchmarks and the notebooks build an estimator with
:func:`estimator.factory.make_estimator` and feed it frames; each
:meth:`FrameEstimator.update` returns the pose after that frame and the frame's record
(gate decision, innovation), so a frame is one call and one record. This module imports
no estimator: the implementations import it.
"""

from __future__ import annotations

import enum
import math
from collections.abc import Mapping
from types import MappingProxyType
from typing import TYPE_CHECKING, NamedTuple, Protocol

import numpy as np
from trimouse.estimator.records import Frame, PoseSample

if TYPE_CHECKING:
    from trimouse.estimator.plausibility import PlausibilityScreen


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
    IMPLAUSIBLE = "implausible"  # a sensor's counts beyond the robot's limits (plausibility)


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
        return {key: _json_number(value) for key, value in out.items()}


def _json_number(value: object) -> object:
    """NaN and infinities as JSON's null (json.dumps would write NaN, which is no JSON),
    inside lists too; anything else as it is."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, list | tuple):
        return [_json_number(v) for v in value]
    return value


class StepResult(NamedTuple):
    """What one frame gave: the pose after it, and the gate's record (None without gate)."""

    pose: PoseSample
    gate: GateRecord | None = None
    calibration: np.ndarray | None = None  # the current calibration estimate, when estimated


class FrameEstimator(Protocol):
    """Anything that turns frames into poses, one frame per call; ``screen`` counts the
    sensors its plausibility screen left out."""

    screen: PlausibilityScreen

    def update(self, frame: Frame) -> StepResult: ...

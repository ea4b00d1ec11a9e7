"""The thesis's own algorithm (sections 6-7, Appendix I), reproduced faithfully: the
position algorithm (:mod:`estimator.thesis.odometry`) and its distance gate
(:mod:`estimator.thesis.distance_gate`)."""

from trimouse.estimator.thesis.distance_gate import (
    DISTANCE_PAIRS,
    DISTANCE_TOLERANCE_MM,
    GATE_NAME,
    UnresolvedFaults,
    sensor_distances_mm,
)
from trimouse.estimator.thesis.odometry import ResolutionAxes, ThesisIncrement, ThesisOdometry

__all__ = [
    "DISTANCE_PAIRS",
    "DISTANCE_TOLERANCE_MM",
    "GATE_NAME",
    "ResolutionAxes",
    "ThesisIncrement",
    "ThesisOdometry",
    "UnresolvedFaults",
    "sensor_distances_mm",
]

"""What the calibrators refuse and what they flag, the same for both methods.

- A run is used or refused with its reason, never dropped: a run in which no frame shows
  motion (a file of zero counts, a header alone) is refused by name, and the calibration
  goes on with the others (when none is left, the whole manifest is refused).
- A run whose truth the starting parameters contradict is flagged, naming the run and
  the key: a translation's ``distance_mm`` or a rotation's ``angle_deg`` more than
  :data:`RESULT_FACTOR` times (or less than 1/:data:`RESULT_FACTOR` of) what its counts
  measure with the starting parameters (a 1000 mm run declared as 10 mm).
- A result far from the starting parameters is flagged, naming the parameter: a
  resolution or a sensor's distance from the reference point more than
  :data:`RESULT_FACTOR` times (or less than 1/:data:`RESULT_FACTOR` of) its starting
  value, an orientation more than :data:`ORIENTATION_CHANGE_DEG` from it. Such a result
  usually says the manifest's truth is wrong (a 1000 mm run declared as 10 mm), not that
  the robot is that different from its drawing.
"""

from __future__ import annotations

import math

import numpy as np
from trimouse.calibration.manifest import Run
from trimouse.estimator import kinematics
from trimouse.estimator.params import RobotParams

RESULT_FACTOR = 2.0
ORIENTATION_CHANGE_DEG = 10.0


def run_label(run: Run) -> str:
    """How a message names a run: its place in the manifest, its name and its file."""
    return f"run[{run.index}] {run.name} ({run.file.name})"


def refused(run: Run, reason: str) -> str:
    return f"WARNING: {run_label(run)} refused: {reason}"


def contradicted_truth(run: Run, sums: np.ndarray, start: RobotParams) -> str | None:
    """A warning if ``run``'s truth is beyond the stated factor of what its counts measure
    with ``start``: ``sums`` (6,) the run's raw counts summed per axis. The whole run's
    sums give its net motion for a straight run and for a turn on the spot alike (the
    count model is linear in the twist, and each sensor's axes turn with the body)."""
    if run.kind == "pose":
        return None
    h = kinematics.twist_jacobian(kinematics.Geometry.from_params(start))
    net = np.linalg.lstsq(h, np.asarray(sums, dtype=float).reshape(6), rcond=None)[0]
    if run.kind == "translation":
        key, truth, measured, unit = "distance_mm", run.distance_mm, math.hypot(*net[:2]), "mm"
    else:
        key, truth, measured, unit = "angle_deg", run.angle_deg, math.degrees(net[2]), "deg"
    truth = abs(float(truth or 0.0))
    measured = abs(measured)
    if truth > 0.0 and measured > 0.0 and 1.0 / RESULT_FACTOR <= truth / measured <= RESULT_FACTOR:
        return None
    return (
        f"WARNING: {run_label(run)}: {key} = {truth:g} but its counts measure {measured:.4g} "
        f"{unit} with the starting parameters (more than a factor {RESULT_FACTOR:g} apart): "
        "check the manifest's truth and the starting parameters"
    )


def far_from_start(result: RobotParams, start: RobotParams) -> list[str]:
    """One warning per parameter of ``result`` beyond the stated factor of ``start``'s."""
    out = []
    for i, (new, old) in enumerate(zip(result.sensors, start.sensors, strict=True), 1):
        pairs = (
            ("res_x_mm", new.res_x_mm, old.res_x_mm),
            ("res_y_mm", new.res_y_mm, old.res_y_mm),
            ("radius_mm", math.hypot(new.x_mm, new.y_mm), math.hypot(old.x_mm, old.y_mm)),
        )
        for key, value, was in pairs:
            if was > 0.0 and not (1.0 / RESULT_FACTOR <= value / was <= RESULT_FACTOR):
                out.append(
                    f"WARNING: sensor[{i}].{key} = {value:.6g} is {value / was:.3g} times its "
                    f"starting value {was:.6g} (more than a factor {RESULT_FACTOR:g}): check "
                    "the manifest's truth (distances, angles) and the starting parameters"
                )
        turn = math.degrees(new.orientation_rad - old.orientation_rad)
        turn = (turn + 180.0) % 360.0 - 180.0
        if not abs(turn) <= ORIENTATION_CHANGE_DEG:
            out.append(
                f"WARNING: sensor[{i}].orientation_deg moved {turn:+.3g} deg from its starting "
                f"value (more than {ORIENTATION_CHANGE_DEG:g}): check the manifest's "
                "directions and the starting parameters"
            )
    return out

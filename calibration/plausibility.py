"""What the calibrators refuse and what they flag, the same for both methods.

- A run is used or refused with its reason, never dropped: a run in which no frame shows
  motion (a file of zero counts, a header alone) is refused by name, and the calibration
  goes on with the others (when none is left, the whole manifest is refused).
- A result far from the starting parameters is flagged, naming the parameter: a
  resolution or a sensor's distance from the reference point more than
  :data:`RESULT_FACTOR` times (or less than 1/:data:`RESULT_FACTOR` of) its starting
  value, an orientation more than :data:`ORIENTATION_CHANGE_DEG` from it. Such a result
  usually says the manifest's truth is wrong (a 1000 mm run declared as 10 mm), not that
  the robot is that different from its drawing.
"""

from __future__ import annotations

import math

from calibration.manifest import Run
from estimator.params import RobotParams

RESULT_FACTOR = 2.0
ORIENTATION_CHANGE_DEG = 10.0


def run_label(run: Run) -> str:
    """How a message names a run: its place in the manifest, its name and its file."""
    return f"run[{run.index}] {run.name} ({run.file.name})"


def refused(run: Run, reason: str) -> str:
    return f"WARNING: {run_label(run)} refused: {reason}"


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

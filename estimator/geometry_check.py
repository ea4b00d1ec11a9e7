"""Whether three sensors' geometry lets the estimators work at all: checked once, where
parameters are loaded, the same for every method.

Three conditions, two on condition numbers of matrices the estimators invert, computed in
millimetres with omega scaled by the rig's size (so a rig's size does not matter, only
its shape), with unit resolutions (the resolutions have their own range):

- every pair of sensors determines the body twist: the twist matrix of the pair, what the
  gate keeps when it leaves the third sensor out, is well conditioned. Two sensors at one
  point (coincident) see the same motion and fail it;
- the three parity relations (the change of each pair's distance) are independent: the
  sensors are not (nearly) collinear, where the change of the longest distance is the sum
  of the other two and the parity test's covariance is singular;
- no sensor is at the reference point (within :data:`MIN_RADIUS_FRACTION` of the rig's
  size): the thesis's view of a sensor, a radius and an angle about that point, and its
  method with it, are undefined there (one check for every method all the same).

:data:`MAX_CONDITION` is 100: sensors 2.5 mm apart on the thesis's 60 mm rig, or a triangle
whose height is 0.6 % of its base.
"""

from __future__ import annotations

import numpy as np
from trimouse.estimator.kinematics import J, rotation
from trimouse.estimator.params import RobotParams

MAX_CONDITION = 100.0
MIN_RADIUS_FRACTION = 0.01
# Relation j is the pair of sensors other than j (0-based), as in estimator.gate.
_PAIRS = ((1, 2), (0, 2), (0, 1))


def _scaled_rows(position: np.ndarray, orientation: float, size: float) -> np.ndarray:
    a = np.hstack([np.eye(2), (J @ position)[:, None] / size])
    return rotation(-orientation) @ a


def geometry_problem(params: RobotParams) -> tuple[int | None, str] | None:
    """None if the geometry is sound, else (the sensor to blame, 1-3 or None, the reason)."""
    pos = params.positions_mm()
    psi = params.orientations_rad()
    gaps = [float(np.hypot(*(pos[i] - pos[l]))) for i, l in _PAIRS]
    size = max(gaps)
    if not size > 0.0:
        return 2, "all three sensors are at one point"
    for (i, l), gap in zip(_PAIRS, gaps, strict=True):
        h = np.vstack([_scaled_rows(pos[k], psi[k], size) for k in (i, l)])
        cond = float(np.linalg.cond(h))
        if not cond <= MAX_CONDITION:
            return l + 1, (
                f"sensors {i + 1} and {l + 1} are {gap:.3g} mm apart (coincident): their "
                f"twist matrix has condition number {cond:.3g}, more than {MAX_CONDITION:g} "
                f"(without sensor {3 - i - l + 1} the motion is not determined)"
            )
    directions = [(pos[i] - pos[l]) / gap for (i, l), gap in zip(_PAIRS, gaps, strict=True)]
    parity = np.zeros((3, 6))
    for j, (i, l) in enumerate(_PAIRS):
        parity[j, 2 * i : 2 * i + 2] = directions[j] @ rotation(psi[i])
        parity[j, 2 * l : 2 * l + 2] = -directions[j] @ rotation(psi[l])
    cond = float(np.linalg.cond(parity))
    if not cond <= MAX_CONDITION:
        return None, (
            f"the three sensors are (nearly) collinear: the parity relations' matrix has "
            f"condition number {cond:.3g}, more than {MAX_CONDITION:g}"
        )
    for k in range(len(pos)):
        radius = float(np.hypot(*pos[k]))
        if not radius >= MIN_RADIUS_FRACTION * size:
            return k + 1, (
                f"sensor {k + 1} is at the reference point ({radius:.3g} mm from it, less "
                f"than {MIN_RADIUS_FRACTION:.0%} of the rig's {size:.3g} mm): the thesis's "
                "radius and angle of a sensor are undefined there"
            )
    return None

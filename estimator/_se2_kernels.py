"""numba kernel of the SE(2) step the compiled filters share: a pose moved by a body
increment u, with the step's Jacobians (the arithmetic of :mod:`estimator.se2`)."""

from __future__ import annotations

import math

import numpy as np
from trimouse.estimator._jit import CACHE, njit
from trimouse.estimator.se2 import exp_jacobian_into

_SMALL_ANGLE = 1e-6  # as estimator.se2

_exp_jacobian = njit(cache=CACHE)(exp_jacobian_into)  # the one definition, compiled


@njit(cache=CACHE)
def se2_step(ux, uy, th, phi, fp, fu):
    """The pose's step by u = (ux, uy, th) from heading ``phi``: returns (dx, dy) of
    estimator.se2.exp's body-frame increment and (cos, sin) of ``phi``; fills ``fp``
    (3, 3) = d pose' / d pose and ``fu`` (3, 3) = d pose' / d u."""
    if abs(th) < _SMALL_ANGLE:  # estimator.se2._sinc_terms
        t2 = th * th
        sa, sb = 1.0 - t2 / 6.0, th / 2.0 - th * t2 / 24.0
    else:
        half = 0.5 * th
        sa, sb = math.sin(th) / th, 2.0 * math.sin(half) ** 2 / th
    dx, dy = sa * ux - sb * uy, sb * ux + sa * uy
    c, s = math.cos(phi), math.sin(phi)
    for i in range(3):
        for j in range(3):
            fp[i, j] = 1.0 if i == j else 0.0
    fp[0, 2] = -s * dx - c * dy
    fp[1, 2] = c * dx - s * dy
    ej = np.empty((3, 3))
    _exp_jacobian(ux, uy, th, ej)
    for j in range(3):
        fu[0, j] = c * ej[0, j] - s * ej[1, j]
        fu[1, j] = s * ej[0, j] + c * ej[1, j]
        fu[2, j] = ej[2, j]
    return dx, dy, c, s

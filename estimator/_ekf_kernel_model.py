"""numba kernels of the EKF's measurement model at the state: the calibrated counts per
mm and orientations (``EkfOdometry._model.calibration``), the twist matrix H_v (the one
of :func:`estimator.kinematics.twist_matrix_into`, compiled) and the counts it predicts."""

from __future__ import annotations

import math

from trimouse.estimator._jit import CACHE, njit
from trimouse.estimator._kernel_layout import (
    N_AXES,
    N_RIPPLE,
    OMEGA,
    RIPPLE,
    VX,
    VY,
    misalign_index,
    res_index,
)
from trimouse.estimator.kinematics import twist_matrix_into as _twist_matrix_into
from trimouse.estimator.records import N_SENSORS

twist_matrix_into = njit(cache=CACHE)(_twist_matrix_into)  # the one definition, compiled


@njit(cache=CACHE)
def ripple_mean(x):
    """The floor ripple's mean over the sensors, h_mean (a common scale: the speed's)."""
    total = x[RIPPLE]
    for i in range(1, N_RIPPLE):
        total += x[RIPPLE + i]
    return total / N_RIPPLE


@njit(cache=CACHE)
def calibration_into(x, k0, psi0, self_cal, rip_on, k, psi):
    """EkfOdometry._model.calibration: counts per mm ``k`` (3, 2) and orientations ``psi``
    (3,) at the state, the floor ripple about its mean included when ``rip_on``."""
    h_mean = ripple_mean(x) if rip_on else 0.0
    for i in range(N_SENSORS):
        la = x[res_index(i, 0)] if self_cal else 0.0
        lb = x[res_index(i, 1)] if self_cal else 0.0
        h = x[RIPPLE + i] - h_mean if rip_on else 0.0
        k[i, 0] = k0[i, 0] * math.exp(la + h) if (self_cal or rip_on) else k0[i, 0]
        k[i, 1] = k0[i, 1] * math.exp(lb + h) if (self_cal or rip_on) else k0[i, 1]
        psi[i] = psi0[i] + x[misalign_index(i)] if self_cal else psi0[i]


@njit(cache=CACHE, inline="always")
def count_rate_of(hv, x, i):
    """Axis ``i``'s count rate (H_v twist)_i at the state's twist, counts per second."""
    return hv[i, 0] * x[VX] + hv[i, 1] * x[VY] + hv[i, 2] * x[OMEGA]


@njit(cache=CACHE)
def count_rate_into(hv, x, rate):
    """The count rate H_v twist (6,) at the state's twist, counts per second."""
    for i in range(N_AXES):
        rate[i] = count_rate_of(hv, x, i)

"""The state layout (:data:`estimator.state.S`) as plain integers, for the compiled kernels.

numba freezes a module's integer globals into the code it compiles, but not the slices
of a layout object; so the kernels index the state with these names, each derived from
``S`` here, never written as a number. Sensors are counted from 0 in the kernels' loops
(sensor 1 of :mod:`estimator.state` is 0 here).
"""

from __future__ import annotations

from trimouse.estimator._jit import CACHE, njit
from trimouse.estimator.records import N_SENSORS
from trimouse.estimator.state import S

N_AXES = 2 * N_SENSORS  # count axes, ordered (s1 x, s1 y, s2 x, s2 y, s3 x, s3 y)

POSE, N_POSE = S.pose.start, S.pose.stop - S.pose.start  # x_mm, y_mm, phi_rad
X, Y = S.position.start, S.position.start + 1
HEADING = S.heading
TWIST, N_TWIST = S.twist.start, S.twist.stop - S.twist.start  # v_x, v_y, omega
VX, VY = S.velocity.start, S.velocity.start + 1
OMEGA = S.omega
CALIB, N_CALIB = S.calib.start, S.dim_calib  # (a_x, a_y, b) per sensor
CALIB_STRIDE = S.sensor_calib(2).start - S.sensor_calib(1).start
_RES = S.res(1).start - S.sensor_calib(1).start  # a_x, a_y inside a sensor's block
_MISALIGN = S.misalign(1).start - S.sensor_calib(1).start  # b inside a sensor's block
RIPPLE, N_RIPPLE = S.ripple.start, S.ripple.stop - S.ripple.start  # h per sensor
SCALE = S.scale
RESIDUAL, N_RESIDUAL = S.residual.start, S.residual.stop - S.residual.start  # rho per axis
MOTION, N_MOTION = S.motion.start, S.motion.stop - S.motion.start  # twist, calib, ripple


@njit(cache=CACHE, inline="always")
def res_index(sensor, axis):
    """Index of sensor ``sensor``'s (0-2) log resolution ratio a_x (``axis`` 0) or a_y (1)."""
    return CALIB + CALIB_STRIDE * sensor + _RES + axis


@njit(cache=CACHE, inline="always")
def misalign_index(sensor):
    """Index of sensor ``sensor``'s (0-2) misalignment b."""
    return CALIB + CALIB_STRIDE * sensor + _MISALIGN


@njit(cache=CACHE, inline="always")
def is_calib(i):
    """State ``i`` is a calibration state."""
    return CALIB <= i < CALIB + N_CALIB


@njit(cache=CACHE, inline="always")
def is_ripple(i):
    """State ``i`` is a ripple state."""
    return RIPPLE <= i < RIPPLE + N_RIPPLE


@njit(cache=CACHE, inline="always")
def is_residual(i):
    """State ``i`` is a count residual state."""
    return RESIDUAL <= i < RESIDUAL + N_RESIDUAL

r"""The EKF's state, declared once: named slices, never bare indices.

State vector (length :data:`S.dim` = 25):

=============  ====  ================================================================
slice          size  meaning
=============  ====  ================================================================
``S.pose``     3     x_mm, y_mm, phi_rad of the body frame C in the field frame F
``S.twist``    3     v_x (mm/s), v_y (mm/s), omega (rad/s): body twist over the frame
``S.res(i)``   2     sensor i's log resolution ratio (a_x, a_y):
                     :math:`k = k_0 \exp(a)`, counts per mm against the given value
``S.misalign`` 1     sensor i's misalignment b (rad): :math:`\psi = \psi_0 + b`
``S.ripple``   3     per sensor the floor-height ripple h (log scale of both axes):
                     :math:`k = k_0 \exp(a + h)`; a Gauss-Markov process in the
                     sensor's own travel, not a calibration
``S.scale``    1     g, the error of the given resolutions' common log scale (their
                     mean, which the mice cannot observe): no count depends on it, only
                     the pose, :math:`\exp(-(g + \bar h))` of the counted motion
``S.residual`` 6     count residual :math:`\rho`: the predicted minus the measured
                     cumulative counts of each sensor axis (its quantisation state)
=============  ====  ================================================================

Sensors are numbered 1, 2, 3 as on the robot (``S.res(1)`` is sensor 1). The calibration
states are offsets from the given parameters, so they start at zero; log counts per mm
keeps the count model bilinear in (scale, twist) and a resolution positive.
"""

from __future__ import annotations

from dataclasses import dataclass

from trimouse.estimator.records import N_SENSORS

_POSE = slice(0, 3)
_TWIST = slice(3, 6)
_CALIB_START = 6
_CALIB_PER_SENSOR = 3  # (a_x, a_y, b)


@dataclass(frozen=True)
class StateLayout:
    """Names of the state's parts (see the module docstring)."""

    n_sensors: int = N_SENSORS

    @property
    def pose(self) -> slice:
        return _POSE

    @property
    def position(self) -> slice:
        """x_mm, y_mm only."""
        return slice(_POSE.start, _POSE.start + 2)

    @property
    def heading(self) -> int:
        return _POSE.start + 2

    @property
    def twist(self) -> slice:
        return _TWIST

    @property
    def velocity(self) -> slice:
        """v_x, v_y only."""
        return slice(_TWIST.start, _TWIST.start + 2)

    @property
    def omega(self) -> int:
        return _TWIST.start + 2

    @property
    def calib(self) -> slice:
        """All calibration states, sensor by sensor: (a_x, a_y, b) for sensors 1, 2, 3."""
        return slice(_CALIB_START, _CALIB_START + _CALIB_PER_SENSOR * self.n_sensors)

    @property
    def ripple(self) -> slice:
        """Floor-height ripple h (3,), one per sensor, sensors in order."""
        return slice(self.calib.stop, self.calib.stop + self.n_sensors)

    def ripple_of(self, sensor: int) -> int:
        """Index of sensor ``sensor``'s (1-3) ripple state."""
        return self.ripple.start + self._index(sensor)

    @property
    def motion(self) -> slice:
        """Twist, calibration and ripple: the states a frame's counts depend on."""
        return slice(_TWIST.start, self.ripple.stop)

    @property
    def scale(self) -> int:
        """Index of g, the common log scale error of the given resolutions."""
        return self.ripple.stop

    @property
    def residual(self) -> slice:
        """Count residual rho (6,): predicted minus measured cumulative counts, per axis."""
        return slice(self.scale + 1, self.scale + 1 + 2 * self.n_sensors)

    @property
    def dim(self) -> int:
        return self.residual.stop

    @property
    def dim_calib(self) -> int:
        return _CALIB_PER_SENSOR * self.n_sensors

    def sensor_calib(self, sensor: int) -> slice:
        """(a_x, a_y, b) of sensor ``sensor`` (1-3)."""
        start = _CALIB_START + _CALIB_PER_SENSOR * self._index(sensor)
        return slice(start, start + _CALIB_PER_SENSOR)

    def res(self, sensor: int) -> slice:
        """(a_x, a_y) of sensor ``sensor`` (1-3): log counts-per-mm ratios."""
        start = self.sensor_calib(sensor).start
        return slice(start, start + 2)

    def misalign(self, sensor: int) -> slice:
        """b of sensor ``sensor`` (1-3), rad, as a length-1 slice."""
        start = self.sensor_calib(sensor).start + 2
        return slice(start, start + 1)

    def _index(self, sensor: int) -> int:
        if not 1 <= sensor <= self.n_sensors:
            raise ValueError(f"sensor must be 1..{self.n_sensors}, got {sensor}")
        return sensor - 1

    # Offsets inside the calibration block (relative to ``calib.start``), for code that
    # works on the calibration sub-vector alone.
    def calib_res_offsets(self) -> list[int]:
        """Offsets of every a_x, a_y inside ``x[S.calib]``, sensors in order."""
        base = _CALIB_START
        return [i - base for s in range(1, self.n_sensors + 1) for i in _range(self.res(s))]

    def calib_misalign_offsets(self) -> list[int]:
        """Offsets of every b inside ``x[S.calib]``, sensors in order."""
        base = _CALIB_START
        return [self.misalign(s).start - base for s in range(1, self.n_sensors + 1)]


def _range(sl: slice) -> range:
    return range(sl.start, sl.stop)


S = StateLayout()

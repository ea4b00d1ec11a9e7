r"""Robot parameters: the three sensors' geometry and resolutions, in two views.

General view (what the filter uses), per sensor i, in the body frame C (origin at the
robot's reference point, y axis towards sensor 1):

- position :math:`p_i = (x_i, y_i)` in mm,
- orientation :math:`\psi_i`, the angle of the sensor's x axis in C, CCW positive,
- resolutions :math:`r_{x,i}, r_{y,i}` in mm per count along the sensor's own axes,
- ``flip_y``: the raw y count grows opposite to the sensor's right-handed y axis
  (true for evdev mice, whose REL_Y grows towards the user).

Thesis view (section 5 of the thesis), per sensor: radius :math:`Ra_i`, disorientation
:math:`\delta_i`, resolutions :math:`r_{x,i}, r_{y,i}`. Nominally sensor i sits at angle
:math:`\theta_i = 90° + (i-1)\,120°` with its x axis tangential and its y axis radial
outward. The thesis's eqs. 19, 21 and 23 place sensor 1 at
:math:`(Ra_1 \sin\delta_1, Ra_1 \cos\delta_1)`, sensor 2 at angle
:math:`210° - \delta_2` and sensor 3 at :math:`330° - \delta_3`: its :math:`\delta` is
clockwise positive (as is its rotation angle, eq. 18) and moves the sensor along its
circle with its axes staying tangential/radial. Hence, exactly,

.. math::  p_i = Ra_i\,(\cos(\theta_i - \delta_i), \sin(\theta_i - \delta_i)),\qquad
           \psi_i = \theta_i - 90° - \delta_i .

The general view converts back exactly when the sensor's axes are radial/tangential; any
other orientation is returned as the nearest thesis view plus the remainder
``psi_i - (atan2(y_i, x_i) - 90°)`` (see :func:`to_thesis_view`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np
from trimouse.estimator.config import EstimatorConfig
from trimouse.estimator.records import N_SENSORS

NOMINAL_ANGLE_RAD: tuple[float, float, float] = tuple(
    math.radians(90.0 + k * 120.0) for k in range(N_SENSORS)
)  # type: ignore[assignment]
MM_PER_INCH = 25.4


@dataclass(frozen=True)
class SensorParams:
    """One sensor in the general view (see module docstring). Angles in radians."""

    x_mm: float
    y_mm: float
    orientation_rad: float
    res_x_mm: float
    res_y_mm: float
    flip_y: bool = True
    device: str | None = None  # stable identity of the live mouse (uniq, phys or by-path)
    # One standard deviation of each value where a calibration gave one, else None.
    x_mm_std: float | None = None
    y_mm_std: float | None = None
    orientation_rad_std: float | None = None
    res_x_mm_std: float | None = None
    res_y_mm_std: float | None = None

    @property
    def position_mm(self) -> np.ndarray:
        return np.array([self.x_mm, self.y_mm])

    @property
    def y_sign(self) -> float:
        """Sign that turns a raw y count into the sensor's right-handed y axis."""
        return -1.0 if self.flip_y else 1.0


@dataclass(frozen=True)
class RobotParams:
    """The robot: three sensors (index 0 is sensor 1) and the estimator settings."""

    sensors: tuple[SensorParams, SensorParams, SensorParams]
    estimator: EstimatorConfig = field(default_factory=EstimatorConfig)
    name: str = ""

    def __post_init__(self) -> None:
        if len(self.sensors) != N_SENSORS:
            raise ValueError(f"expected {N_SENSORS} sensors, got {len(self.sensors)}")

    def with_sensor(self, sensor: int, **changes: object) -> RobotParams:
        """A copy with sensor ``sensor`` (1-3) changed."""
        sensors = list(self.sensors)
        sensors[sensor - 1] = replace(sensors[sensor - 1], **changes)
        return replace(self, sensors=tuple(sensors))  # type: ignore[arg-type]

    def positions_mm(self) -> np.ndarray:
        """Shape (3, 2)."""
        return np.array([[s.x_mm, s.y_mm] for s in self.sensors])

    def orientations_rad(self) -> np.ndarray:
        """Shape (3,)."""
        return np.array([s.orientation_rad for s in self.sensors])

    def resolutions_mm(self) -> np.ndarray:
        """Shape (3, 2): (res_x_mm, res_y_mm) per sensor."""
        return np.array([[s.res_x_mm, s.res_y_mm] for s in self.sensors])

    def y_signs(self) -> np.ndarray:
        """Shape (3,): -1 where flip_y."""
        return np.array([s.y_sign for s in self.sensors])


@dataclass(frozen=True)
class ThesisSensor:
    """One sensor in the thesis's view: Ra (mm), delta (rad, clockwise positive), rx, ry."""

    radius_mm: float
    delta_rad: float
    res_x_mm: float
    res_y_mm: float


@dataclass(frozen=True)
class ThesisView:
    """The thesis's twelve parameters, plus what the general view had beyond them."""

    sensors: tuple[ThesisSensor, ThesisSensor, ThesisSensor]
    # psi_i - (atan2(y_i, x_i) - 90 deg), wrapped: zero when the sensor fits the thesis model.
    axis_remainder_rad: tuple[float, float, float] = (0.0, 0.0, 0.0)

    @property
    def exact(self) -> bool:
        return all(abs(r) < 1e-12 for r in self.axis_remainder_rad)


def _wrap(angle_rad: float) -> float:
    return (angle_rad + math.pi) % (2.0 * math.pi) - math.pi


def _snap(value: float, scale: float) -> float:
    """Exact zero for a coordinate that is zero but for rounding (cos(90 deg) = 6e-17)."""
    return 0.0 if abs(value) < 1e-14 * abs(scale) else value


def from_thesis_view(
    view: ThesisView | tuple[ThesisSensor, ThesisSensor, ThesisSensor],
    *,
    flip_y: bool = True,
    estimator: EstimatorConfig | None = None,
    name: str = "",
) -> RobotParams:
    """Thesis view -> general view, exactly (see the module docstring's equations)."""
    thesis_sensors = view.sensors if isinstance(view, ThesisView) else view
    remainders = view.axis_remainder_rad if isinstance(view, ThesisView) else (0.0,) * 3
    sensors = []
    for i, (ts, rem) in enumerate(zip(thesis_sensors, remainders, strict=True)):
        angle = NOMINAL_ANGLE_RAD[i] - ts.delta_rad
        sensors.append(
            SensorParams(
                x_mm=_snap(ts.radius_mm * math.cos(angle), ts.radius_mm),
                y_mm=_snap(ts.radius_mm * math.sin(angle), ts.radius_mm),
                orientation_rad=_wrap(angle - math.pi / 2.0 + rem),
                res_x_mm=ts.res_x_mm,
                res_y_mm=ts.res_y_mm,
                flip_y=flip_y,
            )
        )
    return RobotParams(
        sensors=tuple(sensors),  # type: ignore[arg-type]
        estimator=estimator or EstimatorConfig(),
        name=name,
    )


def to_thesis_view(params: RobotParams) -> ThesisView:
    """General view -> thesis view; exact where each sensor's axes are radial/tangential.

    Otherwise the position is kept exactly (Ra, delta) and the axis rotation that the
    thesis's model cannot express is returned in ``axis_remainder_rad``.
    """
    sensors = []
    remainders = []
    for i, s in enumerate(params.sensors):
        angle = math.atan2(s.y_mm, s.x_mm)
        sensors.append(
            ThesisSensor(
                radius_mm=math.hypot(s.x_mm, s.y_mm),
                delta_rad=_wrap(NOMINAL_ANGLE_RAD[i] - angle),
                res_x_mm=s.res_x_mm,
                res_y_mm=s.res_y_mm,
            )
        )
        remainders.append(_wrap(s.orientation_rad - (angle - math.pi / 2.0)))
    return ThesisView(sensors=tuple(sensors), axis_remainder_rad=tuple(remainders))  # type: ignore[arg-type]


NOMINAL_RES_STD_FRAC = 0.05  # a datasheet resolution: the part's spread and the lens height
NOMINAL_ORIENTATION_STD_RAD = math.radians(0.5)  # a sensor glued by hand


def nominal(
    radius_mm: float,
    cpi: float,
    *,
    flip_y: bool = True,
    name: str = "nominal",
    estimator: EstimatorConfig | None = None,
    with_std: bool = False,
) -> RobotParams:
    """The thesis's nominal geometry: radius ``radius_mm``, 120 deg apart, ``cpi`` counts/inch.

    ``with_std``: say how well a nominal value is known, as ``*_std`` beside it
    (:data:`NOMINAL_RES_STD_FRAC` of each resolution, :data:`NOMINAL_ORIENTATION_STD_RAD`),
    so that an estimator given these parameters does not take them for a calibration.
    """
    if not (radius_mm > 0.0 and math.isfinite(radius_mm)):
        raise ValueError(f"radius must be positive, got {radius_mm}")
    if not (cpi > 0.0 and math.isfinite(cpi)):
        raise ValueError(f"cpi must be positive, got {cpi}")
    res = MM_PER_INCH / cpi
    ts = ThesisSensor(radius_mm=radius_mm, delta_rad=0.0, res_x_mm=res, res_y_mm=res)
    out = from_thesis_view((ts, ts, ts), flip_y=flip_y, estimator=estimator, name=name)
    if with_std:
        std = res * NOMINAL_RES_STD_FRAC
        out = replace(out, sensors=tuple(
            replace(s, res_x_mm_std=std, res_y_mm_std=std,
                    orientation_rad_std=NOMINAL_ORIENTATION_STD_RAD)
            for s in out.sensors))
    return out

"""The floors the simulated robot drives on, and how its sensors are mounted.

Surface figures (:data:`SURFACES`) and where they come from:

``flat``
    per-axis resolution spread 1.5 % (1 sigma) off nominal; floor-height modulation 0.2 %
    with 500 mm correlation (a rigid mount over a flat floor: about 0.07 mm of height
    change at the thesis's ~3 %/mm of Fig. 5 / section 9); distance noise 0.5 mm per
    sqrt(m) per axis; random readings above 1016 mm/s (ADNS-3080 datasheet maximum speed,
    thesis section 4). The height modulation dominates the thesis method's UMBmark error:
    with the true parameters its return-position error is 50-230 mm per run (the thesis's
    flat E_max is 121.79 mm).
``carpet``
    per-axis resolution spread 3.3 % (1 sigma: the standard deviation of the six mean
    resolutions of the thesis's Table II, 0.0280 to 0.0308 mm/count), clipped at 12 % (the
    largest spread the thesis reports, section 8); floor-height modulation 3 % (thesis
    section 9: a 1 mm spread of height on carpet gives about 3 % of resolution) with 300 mm
    correlation (so that the mean resolution of a 1000 mm calibration run varies run to run
    by about 2 %, the size of most of Table II's spreads); distance noise 5 mm per sqrt(m)
    per axis (hairy surface, wrong images "every time", section 9); random readings above
    1016 mm/s (the thesis saw random readings at 2 m/s on carpet). With the true
    parameters the thesis method's UMBmark return error is 0.5-2.9 m per run (the thesis's
    carpet E_max was 2889 mm).
``tiles``
    a hard smooth floor: the resolution spread of ``flat``, a floor-height ripple of 0.1 %
    over only 100 mm, and no texture noise (the short ripple a second, independent
    simulator of this system used; the estimator's defaults are not chosen on it).
``smooth``
    a hard smooth floor with neither height ripple nor texture noise: the resolution
    spread of ``flat``, so that what is left is the mice's own errors (quantisation, the
    poll clock, the report-time jitter), where an estimator of the exact counts has
    nothing else to meet.
``perfect``
    nothing: true parameters equal to nominal, no modulation, no noise, no speed limit.

Mounting errors (:data:`MOUNT_TYPICAL`, surface-independent): radius 0.5 mm, position
angle delta 0.001 rad (Table II's deltas are 0.0004 to 0.0015 rad), axis orientation
0.005 rad (a sensor glued by hand), all 1 sigma.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class MountErrors:
    """Spread (1 sigma) of the true geometry about the nominal: radius (mm), position angle
    delta (rad, the thesis's), and the axis orientation beyond the thesis model (rad)."""

    radius_std_mm: float = 0.0
    delta_std_rad: float = 0.0
    axis_std_rad: float = 0.0


MOUNT_TYPICAL = MountErrors(radius_std_mm=0.5, delta_std_rad=0.001, axis_std_rad=0.005)


@dataclass(frozen=True)
class Surface:
    """Figures of one floor (see the module docstring for their sources).

    res_std_frac: per-axis spread of the true resolution about nominal (1 sigma), clipped at
    ``res_clip_frac``. height_std_frac / height_corr_mm: stationary standard deviation and
    correlation length (in the sensor's own travelled distance) of the multiplicative
    floor-height modulation of both axes' resolution. noise_mm2_per_mm: variance growth of
    the per-axis random walk in sensor-frame mm per mm travelled. max_speed_mm_s: above
    this speed the sensor gives random readings (None: never).
    """

    name: str
    res_std_frac: float = 0.0
    res_clip_frac: float = 0.12
    height_std_frac: float = 0.0
    height_corr_mm: float = 300.0
    noise_mm2_per_mm: float = 0.0
    max_speed_mm_s: float | None = None


SURFACES: dict[str, Surface] = {
    "perfect": Surface("perfect"),
    "flat": Surface("flat", res_std_frac=0.015, height_std_frac=0.002, height_corr_mm=500.0,
                    noise_mm2_per_mm=0.5**2 / 1000.0, max_speed_mm_s=1016.0),
    "tiles": Surface("tiles", res_std_frac=0.015, height_std_frac=0.001, height_corr_mm=100.0,
                     max_speed_mm_s=1016.0),
    "smooth": Surface("smooth", res_std_frac=0.015, max_speed_mm_s=1016.0),
    "carpet": Surface("carpet", res_std_frac=0.033, height_std_frac=0.03, height_corr_mm=300.0,
                      noise_mm2_per_mm=5.0**2 / 1000.0, max_speed_mm_s=1016.0),
}

"""The simulated robot's true parameters: the nominal robot with mounting and resolution
errors drawn off it (:class:`~devices.simulator.floor.MountErrors`, the floor's spread)."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
from trimouse.devices.simulator.floor import MountErrors, Surface
from trimouse.estimator.params import (
    RobotParams,
    ThesisSensor,
    ThesisView,
    from_thesis_view,
    to_thesis_view,
)


def draw_true_params(nom: RobotParams, mount: MountErrors, surface: Surface,
                     rng: np.random.Generator) -> RobotParams:
    """The true robot: the nominal one with mounting and resolution errors drawn from rng."""
    view = to_thesis_view(nom)
    sensors, remainders = [], []
    for ts, rem in zip(view.sensors, view.axis_remainder_rad, strict=True):
        dr, dd, da = rng.normal(size=3)
        res = rng.normal(size=2) * surface.res_std_frac
        res = np.clip(res, -surface.res_clip_frac, surface.res_clip_frac)
        sensors.append(ThesisSensor(
            radius_mm=float(ts.radius_mm + mount.radius_std_mm * dr),
            delta_rad=float(ts.delta_rad + mount.delta_std_rad * dd),
            res_x_mm=float(ts.res_x_mm * (1.0 + res[0])),
            res_y_mm=float(ts.res_y_mm * (1.0 + res[1])),
        ))
        remainders.append(float(rem + mount.axis_std_rad * da))
    true = from_thesis_view(ThesisView(tuple(sensors), tuple(remainders)),  # type: ignore[arg-type]
                            flip_y=True, estimator=nom.estimator, name="simulated-true")
    # keep each sensor's own flip_y
    return replace(true, sensors=tuple(replace(s, flip_y=n.flip_y)
                                       for s, n in zip(true.sensors, nom.sensors, strict=True)))

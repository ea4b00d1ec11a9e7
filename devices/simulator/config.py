"""Everything a simulated run is made of but its seed: the robot, floor, mice, motion limits,
faults and the fine time grid."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field, replace

import numpy as np
from trimouse.devices.simulator.faults import FaultConfig
from trimouse.devices.simulator.floor import MOUNT_TYPICAL, SURFACES, MountErrors, Surface
from trimouse.devices.simulator.mice import MouseConfig
from trimouse.devices.simulator.motion import MotionConfig
from trimouse.estimator.params import RobotParams, nominal
from trimouse.estimator.records import N_SENSORS


def _default_nominal() -> RobotParams:
    # Thesis section 8 / Table II: radius about 60 mm, ADNS-3080 set to 400 CPI.
    return nominal(60.0, 400.0, name="thesis-nominal")


@dataclass(frozen=True)
class SimConfig:
    """Everything but the seed. Defaults: the ``flat`` surface, typical mounting errors,
    three 1 kHz mice with 50 us jitter, no faults."""

    nominal: RobotParams = field(default_factory=_default_nominal)
    surface: Surface = SURFACES["flat"]
    mount: MountErrors = MOUNT_TYPICAL
    mice: tuple[MouseConfig, MouseConfig, MouseConfig] = (MouseConfig(),) * 3
    motion: MotionConfig = MotionConfig()
    faults: FaultConfig = FaultConfig()
    fine_step_s: float = 1e-4
    truth_rate_hz: float = 100.0
    robot_seed: int | None = None  # None: the true robot is drawn from the run's seed

    @classmethod
    def perfect(cls, **changes: object) -> SimConfig:
        """Ideal sensors and mounting (true = nominal); USB timing still realistic."""
        return replace(cls(surface=SURFACES["perfect"], mount=MountErrors()), **changes)

    @classmethod
    def for_surface(cls, name: str, **changes: object) -> SimConfig:
        """The named surface (see :data:`SURFACES`) with typical mounting."""
        if name not in SURFACES:
            raise ValueError(f"unknown surface {name!r}; known: {', '.join(SURFACES)}")
        if name == "perfect":
            return cls.perfect(**changes)
        return replace(cls(surface=SURFACES[name]), **changes)

    def with_rates(self, rates_hz: Sequence[float] | float) -> SimConfig:
        """A copy with the mice polled at ``rates_hz`` (one rate or one per sensor)."""
        rates = [float(rates_hz)] * 3 if np.isscalar(rates_hz) else [float(r) for r in rates_hz]
        if len(rates) != N_SENSORS or min(rates) <= 0.0:
            raise ValueError(f"need three positive rates, got {rates_hz}")
        mice = tuple(replace(m, rate_hz=r) for m, r in zip(self.mice, rates, strict=True))
        return replace(self, mice=mice)

    def with_mice(self, **changes: object) -> SimConfig:
        """A copy with the same change to all three mice (e.g. ``jitter_s=0``)."""
        return replace(self, mice=tuple(replace(m, **changes) for m in self.mice))

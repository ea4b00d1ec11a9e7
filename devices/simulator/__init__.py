"""The simulated world: a three-mouse robot driven along a known path, seeded and deterministic.

:func:`simulate` (:mod:`.engine`) runs a :class:`Scenario` (:mod:`.motion`, :mod:`.drives`,
the registered ones in :mod:`.scenarios`) under a :class:`SimConfig` (:mod:`.config`: the
floor and mounting of :mod:`.floor`, the mice of :mod:`.mice`, the faults of
:mod:`.faults`) and returns a :class:`SimulationResult` (:mod:`.result`).
"""

from trimouse.devices.simulator.config import SimConfig
from trimouse.devices.simulator.drives import DRIVES
from trimouse.devices.simulator.engine import simulate
from trimouse.devices.simulator.faults import (
    FaultConfig,
    FaultInterval,
    FaultKind,
    Interval,
    ResolutionStep,
)
from trimouse.devices.simulator.floor import MOUNT_TYPICAL, SURFACES, MountErrors, Surface
from trimouse.devices.simulator.mice import MouseConfig
from trimouse.devices.simulator.motion import (
    MotionConfig,
    MotionPlan,
    Scenario,
    TwistPlan,
    TwistSegment,
    arc,
    plan_motion,
    spin,
    translate,
)
from trimouse.devices.simulator.result import SensorTruth, SimulationResult, SimulatorSource
from trimouse.devices.simulator.scenarios import (
    SCENARIOS,
    UMBMARK_SIDE_MM,
    ScenarioBuilder,
    build_scenario,
    scenario_names,
)
from trimouse.devices.simulator.true_robot import draw_true_params

__all__ = [
    "DRIVES",
    "MOUNT_TYPICAL",
    "SCENARIOS",
    "SURFACES",
    "UMBMARK_SIDE_MM",
    "FaultConfig",
    "FaultInterval",
    "FaultKind",
    "Interval",
    "MotionConfig",
    "MotionPlan",
    "MountErrors",
    "MouseConfig",
    "ResolutionStep",
    "Scenario",
    "ScenarioBuilder",
    "SensorTruth",
    "SimConfig",
    "SimulationResult",
    "SimulatorSource",
    "Surface",
    "TwistPlan",
    "TwistSegment",
    "arc",
    "build_scenario",
    "draw_true_params",
    "plan_motion",
    "scenario_names",
    "simulate",
    "spin",
    "translate",
]

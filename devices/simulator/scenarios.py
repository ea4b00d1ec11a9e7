"""The registered scenarios of the simulator: UMBmark squares, the thesis's calibration runs,
simple moves, a random sequence of moves, and the drive families of
:mod:`devices.simulator.drives`."""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
from trimouse.devices.simulator.drives import DRIVES
from trimouse.devices.simulator.motion import Scenario, arc, spin, translate
from trimouse.devices.simulator.random_streams import streams
from trimouse.estimator.params import RobotParams

ScenarioBuilder = Callable[[RobotParams, np.random.Generator], Scenario]
UMBMARK_SIDE_MM = 4000.0


def _umbmark(direction: int) -> ScenarioBuilder:
    def build(nominal_params: RobotParams, rng: np.random.Generator) -> Scenario:
        turn = direction * math.pi / 2.0
        moves = []
        for _ in range(4):
            moves += [translate(UMBMARK_SIDE_MM), spin(turn)]
        name = "umbmark-ccw" if direction > 0 else "umbmark-cw"
        return Scenario(name, tuple(moves), description=(
            "UMBmark (Borenstein): 4 m x 4 m square along body +x, 90 deg turns on the spot "
            + ("counter-clockwise" if direction > 0 else "clockwise") + ", back to the start"))
    return build


def _calib_trans(sensor: int) -> ScenarioBuilder:
    def build(nominal_params: RobotParams, rng: np.random.Generator) -> Scenario:
        psi = nominal_params.sensors[sensor - 1].orientation_rad
        return Scenario(f"calib-trans-{sensor}", (translate(1000.0, psi),), description=(
            f"thesis calibration: 1000 mm along sensor {sensor}'s nominal x axis "
            f"({math.degrees(psi):.1f} deg in the body frame), its y axis perpendicular"))
    return build


def _calib_rotation(nominal_params: RobotParams, rng: np.random.Generator) -> Scenario:
    return Scenario("calib-rotation", (spin(5 * 2 * math.pi),),
                    description="thesis calibration: 5 x 360 deg CCW about the reference point")


def _straight(nominal_params: RobotParams, rng: np.random.Generator) -> Scenario:
    return Scenario("straight", (translate(2000.0),), description="2000 mm along body +x")


def _spin(nominal_params: RobotParams, rng: np.random.Generator) -> Scenario:
    return Scenario("spin", (spin(4 * math.pi),), description="two CCW turns on the spot")


def _arc(nominal_params: RobotParams, rng: np.random.Generator) -> Scenario:
    return Scenario("arc", (arc(1000.0, math.pi),),
                    description="half circle of radius 1000 mm, CCW, along body +x")


def _stand(nominal_params: RobotParams, rng: np.random.Generator) -> Scenario:
    return Scenario("stand", (), lead_in_s=1.0, lead_out_s=1.0,
                    description="the robot stands still for 2 s")


def _random(nominal_params: RobotParams, rng: np.random.Generator) -> Scenario:
    moves = []
    for _ in range(12):
        kind = rng.choice(["translate", "spin", "arc"], p=[0.45, 0.2, 0.35])
        pause = float(rng.uniform(0.0, 0.4))
        direction = float(rng.uniform(-math.pi, math.pi))
        if kind == "translate":
            moves.append(translate(float(rng.uniform(200.0, 1500.0)), direction,
                                   pause_after_s=pause))
        elif kind == "spin":
            moves.append(spin(float(rng.choice([-1, 1]) * rng.uniform(0.3, 3.0)),
                              pause_after_s=pause))
        else:
            moves.append(arc(float(rng.uniform(250.0, 2000.0)),
                             float(rng.choice([-1, 1]) * rng.uniform(0.3, 2.5)), direction,
                             pause_after_s=pause))
    return Scenario("random", tuple(moves), description="12 random translations, spins, arcs")


SCENARIOS: dict[str, ScenarioBuilder] = {
    "umbmark-cw": _umbmark(-1),
    "umbmark-ccw": _umbmark(+1),
    "straight": _straight,
    "spin": _spin,
    "arc": _arc,
    "random": _random,
    "stand": _stand,
    "calib-trans-1": _calib_trans(1),
    "calib-trans-2": _calib_trans(2),
    "calib-trans-3": _calib_trans(3),
    "calib-rotation": _calib_rotation,
    **DRIVES,
}


def scenario_names() -> list[str]:
    return list(SCENARIOS)


def build_scenario(name: str, nominal_params: RobotParams, seed: int = 0) -> Scenario:
    """The registered scenario ``name`` (``random`` draws its moves from ``seed``)."""
    if name not in SCENARIOS:
        raise KeyError(f"unknown scenario {name!r}; known: {', '.join(SCENARIOS)}")
    return SCENARIOS[name](nominal_params, streams(seed)["scenario"])

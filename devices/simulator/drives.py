"""Families of seeded drives for the simulator: how real robots move, not only UMBmark squares.

Each builder takes the nominal parameters and a generator and returns a :class:`Scenario`
of twist segments (:mod:`devices.simulator.motion`), so one drive blends an arc into a turn or stops
dead, as a real robot does. The figures are those of agile small robots (the thesis's
RoboCup robots accelerate at several m/s²):

``agile``
    120 s of arcs of 0.25-1.5 m radius at 0.4-1 m/s, turns in place at 1-3 rad/s, tight
    arcs spinning while translating (0.08-0.25 m radius at 1.5-3 rad/s), straights in any
    body direction, and stops; 0.6-1.5 m/s² and 2-6 rad/s².
``long``
    600 s of the same, with more and longer stops (up to 5 s).
``stop-and-go``
    60 s of short moves (50-400 mm) at 1.5-3 m/s² and quick turns in place at 5-15 rad/s²,
    each ended by a full stop.
``holonomic``
    60 s of squares driven by translation alone (the heading never turns), 0.3-1 m/s at
    0.8-2 m/s², stopping at some corners and cutting the others.

No sensor ever moves faster than :data:`SENSOR_SPEED_LIMIT_MM_S`, below the ADNS-3080's
tracking limit (1016 mm/s): a fault-free drive makes no sensor give random readings.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
from trimouse.devices.simulator.motion import Scenario, TwistSegment
from trimouse.estimator.params import RobotParams

SENSOR_SPEED_LIMIT_MM_S = 950.0

DriveBuilder = Callable[[RobotParams, np.random.Generator], Scenario]


def capped(twist: np.ndarray, positions_mm: np.ndarray,
           limit_mm_s: float = SENSOR_SPEED_LIMIT_MM_S) -> np.ndarray:
    """``twist`` scaled down, if need be, so that no sensor point moves faster than the limit.

    A sensor at p moves at v + omega J p; the ramps between two capped twists stay capped
    (the norm of an affine function is convex).
    """
    tw = np.asarray(twist, dtype=float)
    jp = np.stack([-positions_mm[:, 1], positions_mm[:, 0]], axis=1)
    speed = float(np.max(np.hypot(tw[0] + tw[2] * jp[:, 0], tw[1] + tw[2] * jp[:, 1])))
    return tw * (limit_mm_s / speed) if speed > limit_mm_s else tw


def _direction(rng: np.random.Generator) -> float:
    """Forward half the time, any body direction otherwise (a holonomic robot crabs)."""
    return 0.0 if rng.random() < 0.5 else float(rng.uniform(-math.pi, math.pi))


def _agile_segment(rng: np.random.Generator, stop_prob: float,
                   max_stop_s: float) -> tuple[np.ndarray, float, str]:
    """(twist, hold_s, label) of one agile segment."""
    u = rng.random()
    sign = float(rng.choice([-1.0, 1.0]))
    if u < stop_prob:
        return np.zeros(3), float(rng.uniform(0.2, max_stop_s)), "stop"
    u = (u - stop_prob) / (1.0 - stop_prob)
    if u < 0.35:  # arc
        r, v, d = rng.uniform(250.0, 1500.0), rng.uniform(400.0, 1000.0), _direction(rng)
        tw = np.array([v * math.cos(d), v * math.sin(d), sign * v / r])
        return tw, float(rng.uniform(0.3, 2.0)), "arc"
    if u < 0.55:  # turn in place
        tw = np.array([0.0, 0.0, sign * rng.uniform(1.0, 3.0)])
        return tw, float(rng.uniform(0.2, 1.5)), "turn"
    if u < 0.75:  # tight arc: spinning while translating
        r, w = rng.uniform(80.0, 250.0), rng.uniform(1.5, 3.0)
        d = float(rng.uniform(-math.pi, math.pi))
        tw = np.array([w * r * math.cos(d), w * r * math.sin(d), sign * w])
        return tw, float(rng.uniform(0.5, 2.0)), "spin-translate"
    v, d = rng.uniform(400.0, 1000.0), float(rng.uniform(-math.pi, math.pi))
    tw = np.array([v * math.cos(d), v * math.sin(d), 0.0])
    return tw, float(rng.uniform(0.3, 2.0)), "straight"


def agile_drive(nominal: RobotParams, rng: np.random.Generator, *, duration_s: float = 120.0,
                stop_prob: float = 0.15, max_stop_s: float = 1.5,
                name: str = "agile") -> Scenario:
    """An agile random drive of about ``duration_s`` (module docstring), ending at rest."""
    pos = nominal.positions_mm()
    segments: list[TwistSegment] = []
    t, cur = 0.0, np.zeros(3)
    while t < duration_s:
        tw, hold, label = _agile_segment(rng, stop_prob, max_stop_s)
        tw = capped(tw, pos)
        a, alpha = float(rng.uniform(600.0, 1500.0)), float(rng.uniform(2.0, 6.0))
        segments.append(TwistSegment(tuple(tw), hold, a, alpha, label))
        t += max(math.hypot(*(tw[:2] - cur[:2])) / a, abs(tw[2] - cur[2]) / alpha) + hold
        cur = tw
    segments.append(TwistSegment((0.0, 0.0, 0.0), 0.0, 1000.0, 4.0, "stop"))
    return Scenario(name, (), segments=tuple(segments), description=(
        f"agile random drive of about {duration_s:.0f} s: arcs, turns in place, tight "
        "arcs spinning while translating, straights and stops at 0.6-1.5 m/s^2, 2-6 rad/s^2"))


def long_drive(nominal: RobotParams, rng: np.random.Generator) -> Scenario:
    """The agile kind for 600 s, with more and longer stops."""
    return agile_drive(nominal, rng, duration_s=600.0, stop_prob=0.25, max_stop_s=5.0,
                       name="long")


def _profile(length: float, accel: float, peak_cap: float) -> tuple[float, float]:
    """(peak rate, cruise time) of a trapezoid covering ``length`` from rest to rest."""
    peak = min(math.sqrt(length * accel), peak_cap)
    return peak, (length - peak * peak / accel) / peak


def stop_and_go_drive(nominal: RobotParams, rng: np.random.Generator, *,
                      duration_s: float = 60.0) -> Scenario:
    """Short hard moves and quick turns, each ended by a full stop (module docstring)."""
    pos = nominal.positions_mm()
    segments: list[TwistSegment] = []
    t = 0.0
    while t < duration_s:
        pause = float(rng.uniform(0.1, 1.0))
        if rng.random() < 0.6:
            length, accel = rng.uniform(50.0, 400.0), rng.uniform(1500.0, 3000.0)
            d = float(rng.uniform(-math.pi, math.pi))
            unit = np.array([math.cos(d), math.sin(d), 0.0])
            cap = float(capped(unit * 1e6, pos)[:2] @ unit[:2])
            peak, cruise = _profile(length, accel, cap)
            segments += [TwistSegment(tuple(unit * peak), cruise, accel, 10.0, "move"),
                         TwistSegment((0.0, 0.0, 0.0), pause, accel, 10.0, "stop")]
            t += 2.0 * peak / accel + cruise + pause
        else:
            angle, alpha = rng.uniform(0.3, 2.0), rng.uniform(5.0, 15.0)
            sign = float(rng.choice([-1.0, 1.0]))
            peak, cruise = _profile(angle, alpha, float(rng.uniform(3.0, 8.0)))
            segments += [TwistSegment((0.0, 0.0, sign * peak), cruise, 1000.0, alpha, "turn"),
                         TwistSegment((0.0, 0.0, 0.0), pause, 1000.0, alpha, "stop")]
            t += 2.0 * peak / alpha + cruise + pause
    return Scenario("stop-and-go", (), segments=tuple(segments), description=(
        "stop-and-go: moves of 50-400 mm at 1.5-3 m/s^2 and quick turns at 5-15 rad/s^2, "
        "each ended by a full stop"))


def holonomic_drive(nominal: RobotParams, rng: np.random.Generator, *,
                    duration_s: float = 60.0) -> Scenario:
    """Squares driven by translation alone: the heading never turns (module docstring)."""
    segments: list[TwistSegment] = []
    t = 0.0
    while t < duration_s:
        side, speed = rng.uniform(500.0, 2000.0), rng.uniform(300.0, 1000.0)
        accel = float(rng.uniform(800.0, 2000.0))
        start, turn = rng.uniform(-math.pi, math.pi), float(rng.choice([-1.0, 1.0]))
        for leg in range(4):
            d = start + turn * leg * math.pi / 2.0
            tw = (speed * math.cos(d), speed * math.sin(d), 0.0)
            cruise = max(side / speed - speed / accel, 0.0)
            segments.append(TwistSegment(tw, cruise, accel, 1.0, "leg"))
            t += cruise + speed / accel
            if rng.random() < 0.5:  # stop at this corner; else cut it
                pause = float(rng.uniform(0.0, 0.5))
                segments.append(TwistSegment((0.0, 0.0, 0.0), pause, accel, 1.0, "stop"))
                t += speed / accel + pause
    segments.append(TwistSegment((0.0, 0.0, 0.0), 0.0, 1000.0, 1.0, "stop"))
    return Scenario("holonomic", (), segments=tuple(segments), description=(
        "holonomic squares: translation only, 0.3-1 m/s at 0.8-2 m/s^2, some corners cut"))


DRIVES: dict[str, DriveBuilder] = {
    "agile": agile_drive,
    "long": long_drive,
    "stop-and-go": stop_and_go_drive,
    "holonomic": holonomic_drive,
}

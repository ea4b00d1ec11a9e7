r"""The robot's motion in the simulated world: what it is told to do, timed.

Two ways to say it, both giving the body twist :math:`(v_x, v_y, \omega)` (mm/s, rad/s) as
a function of time, from rest:

- **moves** (:class:`Move`: translate, spin, arc), each with a trapezoidal profile of its
  progress under speed and acceleration limits (:class:`MotionConfig`, or the move's own)
  and a standstill after it: the UMBmark squares and the thesis's calibration runs;
- **twist segments** (:class:`TwistSegment`): the twist ramps linearly to a target within
  linear and angular acceleration limits, then holds it; the next segment starts from
  there, so an agile drive blends an arc into a turn without stopping.

:func:`plan_motion` times either kind; the plan gives the exact integral of the twist over
any step (:meth:`MotionPlan.increments`), which the simulator turns into the rigid motion.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import Enum

import numpy as np


class MoveKind(Enum):
    TRANSLATE = "translate"
    SPIN = "spin"
    ARC = "arc"


@dataclass(frozen=True)
class Move:
    """One motion: ``length`` of progress (mm of the reference point's path, or rad for a
    spin), made along ``unit_twist`` (body twist per unit progress rate), then a standstill.
    """

    kind: MoveKind
    length: float
    unit_twist: tuple[float, float, float]
    pause_after_s: float = 0.5
    label: str = ""


def translate(distance_mm: float, direction_rad: float = 0.0, *,
              pause_after_s: float = 0.5) -> Move:
    """Straight run of ``distance_mm`` (> 0) along ``direction_rad`` in the body frame."""
    if distance_mm <= 0.0:
        raise ValueError(f"distance must be positive, got {distance_mm}")
    unit = (math.cos(direction_rad), math.sin(direction_rad), 0.0)
    return Move(MoveKind.TRANSLATE, float(distance_mm), unit, pause_after_s, "translate")


def spin(angle_rad: float, *, pause_after_s: float = 0.5) -> Move:
    """Rotation on the spot about the reference point, signed (CCW > 0)."""
    if angle_rad == 0.0:
        raise ValueError("spin angle must be non-zero")
    return Move(MoveKind.SPIN, abs(angle_rad), (0.0, 0.0, math.copysign(1.0, angle_rad)),
                pause_after_s, "spin")


def arc(radius_mm: float, angle_rad: float, direction_rad: float = 0.0, *,
        pause_after_s: float = 0.5) -> Move:
    """Arc of the reference point: ``radius_mm`` > 0, turning by ``angle_rad`` (CCW > 0)
    while moving along ``direction_rad`` in the body frame (the heading turns with it)."""
    if radius_mm <= 0.0 or angle_rad == 0.0:
        raise ValueError("arc needs a positive radius and a non-zero angle")
    kappa = math.copysign(1.0 / radius_mm, angle_rad)
    unit = (math.cos(direction_rad), math.sin(direction_rad), kappa)
    return Move(MoveKind.ARC, radius_mm * abs(angle_rad), unit, pause_after_s, "arc")


@dataclass(frozen=True)
class Scenario:
    """A named sequence of moves, or of twist segments (one kind per scenario), with
    standstills before the first and after the last."""

    name: str
    moves: tuple[Move, ...]
    lead_in_s: float = 0.3
    lead_out_s: float = 0.3
    description: str = ""
    segments: tuple[TwistSegment, ...] = ()

    def __post_init__(self) -> None:
        if self.moves and self.segments:
            raise ValueError("a scenario is made of moves or of twist segments, not both")


@dataclass(frozen=True)
class MotionConfig:
    """Speed and acceleration limits of the profiles (trapezoidal velocity)."""

    speed_mm_s: float = 400.0
    accel_mm_s2: float = 500.0
    turn_rate_deg_s: float = 90.0
    turn_accel_deg_s2: float = 180.0


@dataclass(frozen=True)
class MotionPlan:
    """The timed profile of every move: arrays of shape (M,) and (M, 3).

    Move m accelerates on ``[t_start, t_accel_end]``, cruises at ``v_peak`` (progress per
    second) on ``[t_accel_end, t_decel_start]``, decelerates to rest at ``t_stop``.
    """

    t_start_s: np.ndarray
    t_accel_end_s: np.ndarray
    t_decel_start_s: np.ndarray
    t_stop_s: np.ndarray
    v_peak: np.ndarray
    accel: np.ndarray
    length: np.ndarray
    unit_twist: np.ndarray
    duration_s: float

    def progress(self, m: int, t_s: np.ndarray) -> np.ndarray:
        """Progress of move m at times ``t_s`` (0 before it, ``length`` after it)."""
        t = np.clip(np.asarray(t_s, dtype=float) - self.t_start_s[m], 0.0,
                    self.t_stop_s[m] - self.t_start_s[m])
        a, vp = self.accel[m], self.v_peak[m]
        ta = self.t_accel_end_s[m] - self.t_start_s[m]
        td = self.t_decel_start_s[m] - self.t_start_s[m]
        tend = self.t_stop_s[m] - self.t_start_s[m]
        s_acc = 0.5 * a * np.minimum(t, ta) ** 2
        s_cru = vp * np.clip(t - ta, 0.0, td - ta)
        tdec = np.clip(t - td, 0.0, tend - td)
        s_dec = vp * tdec - 0.5 * a * tdec**2
        return s_acc + s_cru + s_dec

    def twist_at(self, t_s: np.ndarray) -> np.ndarray:
        """Body twist (v_x, v_y, omega) at times ``t_s``, shape (n, 3)."""
        t = np.atleast_1d(np.asarray(t_s, dtype=float))
        out = np.zeros((t.size, 3))
        for m in range(self.length.size):
            rel = t - self.t_start_s[m]
            tend = self.t_stop_s[m] - self.t_start_s[m]
            inside = (rel >= 0.0) & (rel <= tend)
            rate = np.where(inside, np.minimum.reduce([
                self.accel[m] * rel, np.full_like(t, self.v_peak[m]),
                self.accel[m] * (tend - rel)]), 0.0)
            out += rate[:, None] * self.unit_twist[m][None, :]
        return out

    def increments(self, t_grid: np.ndarray) -> np.ndarray:
        """The twist integrated over each step of ``t_grid`` (n+1,): (n, 3), exact."""
        dt = float(t_grid[1] - t_grid[0]) if t_grid.size > 1 else 1.0
        n_steps = t_grid.size - 1
        xi = np.zeros((n_steps, 3))
        for m in range(self.length.size):
            k0 = max(int(self.t_start_s[m] / dt) - 1, 0)
            k1 = min(int(self.t_stop_s[m] / dt) + 2, n_steps)
            s = self.progress(m, t_grid[k0 : k1 + 1])
            xi[k0:k1] += np.diff(s)[:, None] * self.unit_twist[m][None, :]
        return xi

    def cruise_windows(self) -> list[tuple[float, float, np.ndarray]]:
        """(t_from, t_to, twist) of every constant-twist cruise phase of non-zero length."""
        out = []
        for m in range(self.length.size):
            if self.t_decel_start_s[m] > self.t_accel_end_s[m]:
                out.append((float(self.t_accel_end_s[m]), float(self.t_decel_start_s[m]),
                            self.v_peak[m] * self.unit_twist[m]))
        return out


def plan_motion(scenario: Scenario, motion: MotionConfig) -> MotionPlan | TwistPlan:
    """Time ``scenario``: its moves with trapezoidal profiles under ``motion``'s limits, or
    its twist segments (:func:`plan_twist_segments`)."""
    if scenario.segments:
        return plan_twist_segments(scenario.segments, scenario.lead_in_s, scenario.lead_out_s)
    omega_max = math.radians(motion.turn_rate_deg_s)
    alpha_max = math.radians(motion.turn_accel_deg_s2)
    cols: dict[str, list[float]] = {k: [] for k in ("t0", "ta", "td", "t1", "vp", "a", "len")}
    units = []
    t = scenario.lead_in_s
    for move in scenario.moves:
        if move.kind is MoveKind.SPIN:
            vmax, amax = omega_max, alpha_max
        else:
            kappa = abs(move.unit_twist[2])
            vmax, amax = motion.speed_mm_s, motion.accel_mm_s2
            if kappa > 0.0:
                vmax, amax = min(vmax, omega_max / kappa), min(amax, alpha_max / kappa)
        length = move.length
        if vmax * vmax / amax >= length:  # triangular profile
            vp = math.sqrt(length * amax)
            t_acc, t_cru = vp / amax, 0.0
        else:
            vp = vmax
            t_acc = vp / amax
            t_cru = (length - vp * t_acc) / vp
        for key, val in (("t0", t), ("ta", t + t_acc), ("td", t + t_acc + t_cru),
                         ("t1", t + 2 * t_acc + t_cru), ("vp", vp), ("a", amax), ("len", length)):
            cols[key].append(val)
        units.append(move.unit_twist)
        t += 2 * t_acc + t_cru + move.pause_after_s
    return MotionPlan(
        t_start_s=np.array(cols["t0"]), t_accel_end_s=np.array(cols["ta"]),
        t_decel_start_s=np.array(cols["td"]), t_stop_s=np.array(cols["t1"]),
        v_peak=np.array(cols["vp"]), accel=np.array(cols["a"]), length=np.array(cols["len"]),
        unit_twist=np.array(units, dtype=float).reshape(-1, 3),
        duration_s=t + scenario.lead_out_s,
    )


@dataclass(frozen=True)
class TwistSegment:
    """Ramp the body twist linearly from the previous segment's to ``twist`` (v_x mm/s,
    v_y mm/s, omega rad/s), all components together, in the time the larger of the two
    limits needs (``accel_mm_s2`` on the change of (v_x, v_y), ``angular_accel_rad_s2``
    on omega's), then hold it for ``hold_s``."""

    twist: tuple[float, float, float]
    hold_s: float
    accel_mm_s2: float
    angular_accel_rad_s2: float
    label: str = ""


@dataclass(frozen=True)
class TwistPlan:
    """A twist schedule, piecewise linear between knots ``t_s`` (K,) with ``twist`` (K, 3);
    at rest before the first knot and after the last."""

    t_s: np.ndarray
    twist: np.ndarray
    duration_s: float

    def twist_at(self, t_s: np.ndarray) -> np.ndarray:
        """Body twist at times ``t_s``, shape (n, 3)."""
        t = np.atleast_1d(np.asarray(t_s, dtype=float))
        return np.stack([np.interp(t, self.t_s, self.twist[:, a], left=0.0, right=0.0)
                         for a in range(3)], axis=1)

    def increments(self, t_grid: np.ndarray) -> np.ndarray:
        """The twist integrated over each step of ``t_grid`` (n+1,): (n, 3), exact."""
        return np.diff(self._integral(t_grid), axis=0)

    def _integral(self, t: np.ndarray) -> np.ndarray:
        """int_0^t twist, (n, 3): piecewise quadratic between the knots."""
        tk, wk = self.t_s, self.twist
        seg = np.diff(tk)
        cum = np.vstack([np.zeros((1, 3)), np.cumsum(0.5 * (wk[1:] + wk[:-1]) * seg[:, None], 0)])
        k = np.clip(np.searchsorted(tk, t, side="right") - 1, 0, tk.size - 1)
        inside = (t > tk[0]) & (t < tk[-1])
        k = np.where(inside, np.minimum(k, tk.size - 2), k)
        tau = np.where(inside, t - tk[k], 0.0)
        span = np.where(inside, seg[np.minimum(k, seg.size - 1)], 1.0)
        w0 = wk[k]
        w1 = wk[np.minimum(k + 1, tk.size - 1)]
        part = w0 * tau[:, None] + 0.5 * (w1 - w0) * (tau * tau / span)[:, None]
        out = cum[k] + np.where(inside[:, None], part, 0.0)
        return np.where((t >= tk[-1])[:, None], cum[-1], np.where((t <= tk[0])[:, None], 0.0, out))


def plan_twist_segments(segments: tuple[TwistSegment, ...], lead_in_s: float,
                        lead_out_s: float) -> TwistPlan:
    """Time a twist schedule: knots at each ramp's start and end, from rest at ``lead_in_s``."""
    t = lead_in_s
    cur = np.zeros(3)
    times, twists = [t], [cur]
    for seg in segments:
        goal = np.asarray(seg.twist, dtype=float)
        ramp = max(math.hypot(*(goal[:2] - cur[:2])) / seg.accel_mm_s2,
                   abs(goal[2] - cur[2]) / seg.angular_accel_rad_s2)
        if ramp > 0.0:
            t += ramp
            times.append(t)
            twists.append(goal)
        if seg.hold_s > 0.0:
            t += seg.hold_s
            times.append(t)
            twists.append(goal)
        cur = goal
    if np.any(cur != 0.0):
        raise ValueError("a twist schedule must end at rest (its last segment's twist zero)")
    return TwistPlan(np.array(times), np.array(twists), t + lead_out_s)

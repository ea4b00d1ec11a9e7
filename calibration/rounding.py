r"""Which way the mice round: the dead band a reversal shows, measured from any drive.

A mouse reports whole counts and keeps the rest of its travel. One that reports the
integer part toward zero keeps the rest on the side it moves, so an axis that reverses
comes back through a dead band of one count before its first count the other way; one
that rounds down has none. With :math:`X` an axis's true travel in counts and :math:`s`
1 while the mouse's unreported rest is negative (it last moved negative), 0 otherwise,

.. math::  C = \lfloor X + c \rfloor + w\,s,

:math:`w` = 1 toward zero, 0 rounding down (the estimator's
``reversal_dead_band_counts``). Rigid motion keeps the distances between the sensors, so
the three parity rows :math:`N` (:math:`N H_v = 0`) of the six cumulative counts hold only
the counts' own errors; over a window from before an axis's reversal to after it,

.. math::  N\,\Delta C = w\,N\,\Delta s + N\,\Delta\lfloor\cdot\rfloor_{\text{errors}},

and :math:`w` is the least-squares slope over all such windows, each weighted by its noise
(the two ends' uniform phases and the floor's walk between them) and by Huber's weight on
its residual, so that a window whose states were misread does not carry the fit. A window
is taken only
where every axis's state is known at both ends from its own reports: an axis's last
report gives :math:`s` except while it is inside its dead band, so each reversal is found
on the axis's travel as the *other two* sensors' rigid motion predicts it (its swing
:data:`SWING_COUNTS` counts each way, one more on the way back for the band), which does
not select on the axis's own noise; an axis whose state changes inside a window must be
seen reversing the same way. A window over which the floor's texture (the parameters'
``distance_noise_mm_per_sqrt_m``) walks by more than the swing is left out: there the
noise, not the motion, would pick the reversals. Windows do not overlap, and none spans
a frame with a sensor absent.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from enum import Enum

import numpy as np
from trimouse.estimator.kinematics import Geometry, twist_jacobian
from trimouse.estimator.params import RobotParams
from trimouse.estimator.records import FrameBatch

SWING_COUNTS = 3.0  # the reversal's swing each way, predicted by the other sensors
DECISION_ODDS = 1000.0  # a rounding is named when the windows favour it this many to one
CONSISTENT_SIGMAS = 3.0  # and it lies within this many standard errors of the measurement
MIN_REVERSALS = 30  # and the windows are enough for their scatter to give the error
QUANTISATION_COUNTS2 = 1.0 / 6.0  # a parity row's variance from two uniform phases
HUBER_RADIUS = 2.8  # standardised residual beyond which a window is down-weighted
HUBER_ITERATIONS = 10



class Rounding(Enum):
    """What the reversals say of the mice."""

    TOWARD_ZERO = "toward zero"
    DOWN = "down"
    UNDECIDED = "undecided"


TOWARD_ZERO, DOWN, UNDECIDED = Rounding.TOWARD_ZERO, Rounding.DOWN, Rounding.UNDECIDED


@dataclass(frozen=True)
class RoundingMeasurement:
    """The dead band the reversals show, and what it says.

    ``dead_band_counts``: the slope :math:`\\hat w` (1 toward zero, 0 down; NaN with no
    reversal used), ``std_counts`` its standard error (from the windows' scatter);
    ``reversals_used`` of ``reversals_seen`` (after the floor's and the states' tests);
    ``rounding``: :data:`TOWARD_ZERO` or :data:`DOWN` when at least
    :data:`MIN_REVERSALS` windows favour it :data:`DECISION_ODDS` to one over the other
    and it lies within :data:`CONSISTENT_SIGMAS` standard errors of the measurement
    (a band of 0.5 is neither), else :data:`UNDECIDED`.
    """

    dead_band_counts: float
    std_counts: float
    reversals_used: int
    reversals_seen: int
    rounding: Rounding

    @property
    def setting(self) -> float | None:
        """``reversal_dead_band_counts`` for the mice measured, None when undecided."""
        return {TOWARD_ZERO: 1.0, DOWN: 0.0}.get(self.rounding)

    def summary(self) -> str:
        """One line: the measurement and its verdict."""
        if self.reversals_used == 0:
            return (f"rounding: undecided (no reversal usable of {self.reversals_seen} seen: "
                    "drive turns and reversals on a floor whose texture walks by less than "
                    f"{SWING_COUNTS:g} counts over one)")
        band = (f"dead band {self.dead_band_counts:.2f} +- {self.std_counts:.2f} counts "
                f"over {self.reversals_used} of {self.reversals_seen} reversals")
        if self.rounding is UNDECIDED:
            return f"rounding: undecided ({band}; toward zero is 1, down 0)"
        return (f"rounding: {self.rounding.value} ({band}): "
                f"reversal_dead_band_counts = {self.setting:g}")


def measure_rounding(drives: Sequence[FrameBatch], params: RobotParams) -> RoundingMeasurement:
    """The mice's dead band from the reversals of one or more drives (the module
    docstring), pooled.

    ``drives``: each drive's frames (a log's, whole); ``params``: the robot's geometry and
    resolutions (the parity rows) and its floor (``distance_noise_mm_per_sqrt_m``).
    """
    geometry = Geometry.from_params(params)
    hv = twist_jacobian(geometry)
    parity = np.linalg.svd(hv)[0][:, 3:].T  # (3, 6), orthonormal rows, parity @ hv = 0
    noise = params.estimator.distance_noise_mm_per_sqrt_m
    slopes, sums, variances, seen = [], [], [], 0
    for batch in drives:
        windows = _drive_windows(batch, geometry, hv, noise)
        seen += windows.seen
        slopes += [parity @ change for change in windows.state_changes]
        sums += [parity @ change for change in windows.count_changes]
        variances += [QUANTISATION_COUNTS2 + walk for walk in windows.walks]
    return _fit(np.array(slopes).reshape(-1, 3), np.array(sums).reshape(-1, 3),
                np.array(variances), seen)


@dataclass
class _Windows:
    """One drive's windows: each one's Δs and ΔC (6,), and the reversals seen."""

    state_changes: list[np.ndarray] = field(default_factory=list)
    count_changes: list[np.ndarray] = field(default_factory=list)
    walks: list[float] = field(default_factory=list)  # the texture's variance, counts²
    seen: int = 0


def _drive_windows(batch: FrameBatch, geometry: Geometry, hv: np.ndarray,
                   noise_mm_per_sqrt_m: float) -> _Windows:
    counts = np.where(np.repeat(batch.present, 2, axis=1), batch.counts, 0.0)
    cumulative = np.cumsum(counts, axis=0)
    predicted = _predicted_by_others(hv, counts)
    state = _reported_state(counts)
    walk = _texture_walk_counts(counts, geometry, noise_mm_per_sqrt_m)
    absent = np.concatenate([[0], np.cumsum(~batch.present.all(axis=1))])
    out = _Windows()
    last_end = -1
    for turn, axis, direction in _reversals(predicted):
        window = _window(predicted[:, axis], turn, direction)
        if window is None or window[0] <= last_end:
            continue
        start, end = window
        out.seen += 1
        walk_counts2 = walk[end + 1] - walk[start]
        if absent[end + 1] - absent[start] or walk_counts2 > SWING_COUNTS**2:
            continue
        change = _state_change(state, predicted, start, end, axis, direction)
        if change is None:
            continue
        last_end = end
        out.state_changes.append(change)
        out.count_changes.append(cumulative[end] - cumulative[start])
        out.walks.append(walk_counts2)
    return out


def _predicted_by_others(hv: np.ndarray, counts: np.ndarray) -> np.ndarray:
    """(N, 6) each axis's cumulative travel, in counts, as the rigid motion of the other
    two sensors' counts predicts it (so that it carries none of the axis's own noise)."""
    predicted = np.empty_like(counts)
    for sensor in range(3):
        own = slice(2 * sensor, 2 * sensor + 2)
        others = [row for row in range(6) if row // 2 != sensor]
        to_twist = np.linalg.pinv(hv[others])
        predicted[:, own] = np.cumsum(counts[:, others] @ to_twist.T @ hv[own].T, axis=0)
    return predicted


def _reported_state(counts: np.ndarray) -> np.ndarray:
    """(N, 6) s after each frame: 1 if the axis's last report was negative, 0 if
    positive, NaN before its first."""
    n = counts.shape[0]
    state = np.full(counts.shape, np.nan)
    for axis in range(6):
        reported = np.nonzero(counts[:, axis])[0]
        last = np.searchsorted(reported, np.arange(n), side="right") - 1
        known = last >= 0
        state[known, axis] = counts[reported[last[known]], axis] < 0
    return state


def _texture_walk_counts(counts: np.ndarray, geometry: Geometry, noise_mm_per_sqrt_m: float
                         ) -> np.ndarray:
    """(N + 1,) cumulative variance, in counts², of the floor texture's walk on the
    sensor that travels most: the walk over frames [a, b] is entry b+1 less entry a."""
    kx, ky = geometry.counts_per_mm[:, 0], geometry.counts_per_mm[:, 1]
    travel_mm = np.hypot(counts[:, 0::2] / kx, counts[:, 1::2] / ky)  # (N, 3)
    per_frame = (noise_mm_per_sqrt_m**2 / 1000.0) * travel_mm * np.maximum(kx, ky) ** 2
    return np.concatenate([[0.0], np.cumsum(per_frame.max(axis=1))])


def _reversals(predicted: np.ndarray) -> list[tuple[int, int, float]]:
    """(frame, axis, direction of the travel before) of every turn of each axis's predicted
    travel whose swing reaches the window's, in time order."""
    found = []
    swing = SWING_COUNTS + 1.0
    for axis in range(predicted.shape[1]):
        x = predicted[:, axis]
        direction, high, low = 0, 0, 0
        for k in range(1, x.shape[0]):
            if x[k] > x[high]:
                high = k
            if x[k] < x[low]:
                low = k
            if direction >= 0 and x[high] - x[k] >= swing:
                if direction == 1:
                    found.append((high, axis, 1.0))
                direction, low = -1, k
            elif direction <= 0 and x[k] - x[low] >= swing:
                if direction == -1:
                    found.append((low, axis, -1.0))
                direction, high = 1, k
    found.sort()
    return found


def _window(x: np.ndarray, turn: int, direction: float) -> tuple[int, int] | None:
    """The frames before and after ``turn`` at which the travel ``x`` is the swing short of
    its extreme there (one count more after it, for the dead band), or None at an end."""
    extreme = x[turn] * direction
    start = turn - 1
    while start >= 0 and extreme - x[start] * direction < SWING_COUNTS:
        start -= 1
    end = turn + 1
    while end < x.shape[0] and extreme - x[end] * direction < SWING_COUNTS + 1.0:
        end += 1
    if start < 0 or end >= x.shape[0]:
        return None
    return start, end


def _state_change(state: np.ndarray, predicted: np.ndarray, start: int, end: int,
                  axis: int, direction: float) -> np.ndarray | None:
    """Δs (6,) over the window, or None where a state is unknown at an end, the turning
    axis's reports did not reverse with it, or another axis's state changed without the
    other sensors seeing it reverse."""
    before, after = state[start], state[end]
    if np.isnan(before).any() or np.isnan(after).any():
        return None
    old = 0.0 if direction > 0 else 1.0
    if before[axis] != old or after[axis] != 1.0 - old:
        return None
    change = after - before
    for other in np.nonzero(change)[0]:
        if other == axis:
            continue
        travel = predicted[start:end + 1, other] * (1.0 if before[other] == 0.0 else -1.0)
        if travel.max() - travel[0] < SWING_COUNTS or travel.max() - travel[-1] < SWING_COUNTS + 1:
            return None
    return change


def _fit(slopes: np.ndarray, sums: np.ndarray, variances: np.ndarray, seen: int
         ) -> RoundingMeasurement:
    """The slope of the windows' parity on their state changes' parity: weighted by each
    window's noise, robust (Huber's weights on the window's standardised residual, so
    that a window whose states were misread does not carry the fit)."""
    used = slopes.shape[0]
    information = float(np.sum(slopes * slopes))
    if used == 0 or information == 0.0:
        return RoundingMeasurement(math.nan, math.nan, used, seen, UNDECIDED)
    huber = np.ones(used)
    for _ in range(HUBER_ITERATIONS):
        weights = huber / variances
        information = float(np.sum(weights * np.sum(slopes * slopes, axis=1)))
        w = float(np.sum(weights * np.sum(slopes * sums, axis=1)) / information)
        residual = np.linalg.norm(sums - w * slopes, axis=1) / np.sqrt(variances)
        huber = np.minimum(1.0, HUBER_RADIUS / np.maximum(residual, 1e-12))
    scale2 = float(np.sum(huber * residual**2)) / max(3.0 * float(np.sum(huber)) - 1.0, 1.0)
    std = math.sqrt(scale2 / information)
    # log of the odds of a band of 1 against one of 0, the measurement Gaussian about w
    log_odds = (2.0 * w - 1.0) / (2.0 * std * std) if std > 0 else math.copysign(math.inf, w - 0.5)
    rounding = UNDECIDED
    if used >= MIN_REVERSALS and abs(log_odds) >= math.log(DECISION_ODDS):
        named = 1.0 if log_odds > 0 else 0.0
        if abs(w - named) <= CONSISTENT_SIGMAS * std:
            rounding = TOWARD_ZERO if named else DOWN
    return RoundingMeasurement(w, std, used, seen, rounding)

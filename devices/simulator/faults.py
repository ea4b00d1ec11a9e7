"""Sensor faults of the simulated world: what is configured, where it falls, what it does.

Random readings (bursts, and any motion above the floor's maximum speed) replace a
sensor's motion by a sensor-frame velocity drawn gaussian per axis and held per block;
lift-off and unplug give zero motion. Each fault is returned as a :class:`FaultInterval`
so that tests and benchmarks can score against it.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from enum import Enum

import numpy as np


@dataclass(frozen=True)
class Interval:
    """An explicitly placed event on sensor ``sensor`` (1-3) over ``[t_start_s, t_end_s)``."""

    sensor: int
    t_start_s: float
    t_end_s: float


@dataclass(frozen=True)
class ResolutionStep:
    """From ``t_s`` on, sensor ``sensor``'s resolutions (mm/count) are multiplied by
    ``1 + fraction`` (e.g. 0.08: the floor changed, each count is now 8 % longer)."""

    sensor: int
    t_s: float
    fraction: float


@dataclass(frozen=True)
class FaultConfig:
    """Faults: random ones by rate (Poisson per sensor, exponential durations) and placed ones.

    burst_*: random readings (a sensor-frame velocity drawn gaussian with std
    ``random_speed_mm_s`` per axis, held for ``random_block_s``). liftoff_*: zero counts.
    """

    burst_rate_hz: float = 0.0
    burst_mean_s: float = 0.05
    liftoff_rate_hz: float = 0.0
    liftoff_mean_s: float = 0.1
    random_speed_mm_s: float = 500.0
    random_block_s: float = 0.002
    bursts: tuple[Interval, ...] = ()
    liftoffs: tuple[Interval, ...] = ()
    unplugs: tuple[Interval, ...] = ()
    resolution_steps: tuple[ResolutionStep, ...] = ()
    sensors: tuple[int, ...] = (1, 2, 3)  # sensors the random (rate-driven) faults hit


class FaultKind(Enum):
    BURST = "burst"          # random readings
    OVERSPEED = "overspeed"  # random readings above the maximum speed
    LIFTOFF = "liftoff"      # zero counts
    UNPLUG = "unplug"        # no reports, SensorStatus connected=False
    RESOLUTION_STEP = "resolution_step"  # t_end_s is the end of the run


@dataclass(frozen=True)
class FaultInterval:
    sensor: int
    t_start_s: float
    t_end_s: float
    kind: FaultKind


def poisson_intervals(rate_hz: float, mean_s: float, duration_s: float, sensor: int,
                      rng: np.random.Generator) -> list[Interval]:
    """Intervals at Poisson times of ``rate_hz`` with exponential lengths, cut at the end."""
    if rate_hz <= 0.0:
        return []
    n = rng.poisson(rate_hz * duration_s)
    starts = np.sort(rng.uniform(0.0, duration_s, size=n))
    lengths = rng.exponential(mean_s, size=n)
    return [Interval(sensor, float(a), float(min(a + d, duration_s)))
            for a, d in zip(starts, lengths, strict=True)]


def interval_mask(t: np.ndarray, intervals: Sequence[Interval], sensor: int) -> np.ndarray:
    """True at the times ``t`` inside any of ``sensor``'s intervals."""
    m = np.zeros(t.size, dtype=bool)
    for iv in intervals:
        if iv.sensor == sensor:
            m |= (t >= iv.t_start_s) & (t < iv.t_end_s)
    return m


def mask_runs(t_mid: np.ndarray, mask: np.ndarray, dt: float) -> list[tuple[float, float]]:
    """Contiguous True runs of mask as (t_start, t_end)."""
    if not mask.any():
        return []
    d = np.diff(np.concatenate([[0], mask.astype(np.int8), [0]]))
    starts, ends = np.flatnonzero(d == 1), np.flatnonzero(d == -1)
    return [(float(t_mid[a] - dt / 2), float(t_mid[b - 1] + dt / 2))
            for a, b in zip(starts, ends, strict=True)]


def _intervals_of(intervals: Sequence[Interval], sensor: int,
                  kind: FaultKind) -> list[FaultInterval]:
    return [FaultInterval(sensor, iv.t_start_s, iv.t_end_s, kind)
            for iv in intervals if iv.sensor == sensor]


def apply_faults(meas: np.ndarray, step_len: np.ndarray, t_mid: np.ndarray, dt: float,
                 duration_s: float, sensor: int, max_speed_mm_s: float | None,
                 faults: FaultConfig,
                 rngs: dict[str, np.random.Generator]) -> list[FaultInterval]:
    """Overwrite ``meas`` (n, 2), the sensor's per-step motion on the fine grid, where its
    faults fall: random readings in bursts and above ``max_speed_mm_s``, zero while lifted
    or unplugged. Returns the bursts, over-speed runs, lift-offs and unplugs, in that order.
    """
    # random readings: a sensor-frame velocity held per block, gaussian per axis
    n_blocks = int(duration_s / faults.random_block_s) + 2
    block_dir = rngs["random"].normal(size=(n_blocks, 2))
    block = (t_mid / faults.random_block_s).astype(np.int64)
    fault_rng = rngs["faults"]
    random_hit = sensor in faults.sensors
    bursts = list(faults.bursts) + (poisson_intervals(
        faults.burst_rate_hz, faults.burst_mean_s, duration_s, sensor, fault_rng)
        if random_hit else [])
    liftoffs = list(faults.liftoffs) + (poisson_intervals(
        faults.liftoff_rate_hz, faults.liftoff_mean_s, duration_s, sensor, fault_rng)
        if random_hit else [])
    burst_mask = interval_mask(t_mid, bursts, sensor)
    speed = step_len / dt
    over_mask = (np.zeros_like(burst_mask) if max_speed_mm_s is None
                 else speed > max_speed_mm_s)
    meas[over_mask] = block_dir[block[over_mask]] * (speed[over_mask] * dt)[:, None]
    meas[burst_mask] = block_dir[block[burst_mask]] * (faults.random_speed_mm_s * dt)
    lift_mask = interval_mask(t_mid, liftoffs, sensor)
    unplug_mask = interval_mask(t_mid, faults.unplugs, sensor)
    meas[lift_mask | unplug_mask] = 0.0
    return [
        *_intervals_of(bursts, sensor, FaultKind.BURST),
        *(FaultInterval(sensor, a, b, FaultKind.OVERSPEED)
          for a, b in mask_runs(t_mid, over_mask, dt)),
        *_intervals_of(liftoffs, sensor, FaultKind.LIFTOFF),
        *_intervals_of(faults.unplugs, sensor, FaultKind.UNPLUG),
    ]

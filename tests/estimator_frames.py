"""Constructed frames for the estimator's tests: exact kinematics plus quantisation.

Not the simulator (devices/simulator/ is the world): a small, independent generator so
the estimator's tests do not depend on it. Each frame is integrated in ``substeps``
pieces of constant twist (the twist varies inside a frame), each sensor's cumulative
motion is quantised to whole counts (a mouse reports the integer part of what it has
accumulated), and a frame's counts are the difference of the cumulative integers.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from trimouse.estimator import se2
from trimouse.estimator.kinematics import Geometry, twist_jacobian
from trimouse.estimator.params import RobotParams, nominal
from trimouse.estimator.records import Frame

# make_run quantises at the frame edge itself (no framer interpolating between reports), so
# each edge is off by U(0, 1): a frame's count is sqrt(2/12) rms, not the framer's 0.33.
EDGE_QUANTISED_RMS = float(np.sqrt(2.0 / 12.0))


def robot(radius_mm: float = 60.0, cpi: float = 400.0, **est: object) -> RobotParams:
    from dataclasses import replace

    p = nominal(radius_mm, cpi)
    if est:
        p = replace(p, estimator=replace(p.estimator, **est))
    return p


@dataclass
class Run:
    frames: list[Frame]
    truth: np.ndarray  # (n, 3) pose at each frame's end
    twists: np.ndarray  # (n, 3) mean twist over each frame
    clean_counts: np.ndarray  # (n, 6) unquantised counts


def smooth_twists(
    rng: np.random.Generator, n: int, dt: float, speed_mm_s: float = 150.0,
    omega_rad_s: float = 1.0, tau_s: float = 0.5,
) -> np.ndarray:
    """Twists (n, 3) of a smoothly varying random drive (first-order filtered noise)."""
    a = np.exp(-dt / tau_s)
    out = np.zeros((n, 3))
    target = np.zeros(3)
    cur = np.zeros(3)
    scale = np.array([speed_mm_s, speed_mm_s, omega_rad_s])
    for k in range(n):
        if k % int(max(1, 1.0 / dt)) == 0:
            target = rng.normal(size=3) * scale
        cur = a * cur + (1 - a) * target
        out[k] = cur
    return out


def make_run(
    params: RobotParams,
    twists: np.ndarray,
    dt: float,
    *,
    rng: np.random.Generator | None = None,
    substeps: int = 8,
    true_params: RobotParams | None = None,
    quantise: bool = True,
    distance_noise_mm2_per_mm: float = 0.0,
    ripple_rms: float = 0.0,
    ripple_length_mm: float = 500.0,
    hold: bool = False,
    toward_zero: bool = False,
) -> Run:
    """Frames for the twist sequence ``twists`` (n, 3), one twist per frame (linearly
    interpolated from the previous one inside the frame, or held constant with ``hold``).

    ``distance_noise_mm2_per_mm``: white noise of each sensor axis, variance per mm the
    sensor travels; ``ripple_rms``, ``ripple_length_mm``: each sensor's counts scaled by
    exp(h), h a stationary Gauss-Markov process in that sensor's travel. The mice report
    the integer part of their travel rounded down, or with ``toward_zero`` the integer
    part of what they have not yet reported, toward zero (the simulator's mice).
    """
    rng = rng or np.random.default_rng(0)
    g = Geometry.from_params(true_params or params)
    hv = twist_jacobian(g)
    k_axes = np.repeat(g.counts_per_mm, 1, axis=0).reshape(6)
    ripple = rng.normal(size=3) * ripple_rms
    n = len(twists)
    cum = rng.uniform(0.0, 1.0, 6)  # sub-count phase of each axis at the start
    reported = np.floor(cum)
    pose = np.zeros(3)
    frames, truth, clean = [], np.zeros((n, 3)), np.zeros((n, 6))
    mean_tw = np.zeros((n, 3))
    prev = np.zeros(3)
    for k in range(n):
        step = np.zeros(6)
        for j in range(substeps):
            w = (j + 0.5) / substeps
            tw = twists[k] if hold else (1 - w) * prev + w * twists[k]
            step += hv @ tw * (dt / substeps)
            pose = se2.compose(pose, se2.exp(tw * dt / substeps))
            mean_tw[k] += tw / substeps
        prev = twists[k]
        travel_mm = np.hypot(step[0::2] / k_axes[0::2], step[1::2] / k_axes[1::2])
        if ripple_rms:  # the floor's height: each sensor's scale, along its own travel
            decay = np.exp(-travel_mm / ripple_length_mm)
            ripple = ripple * decay + rng.normal(size=3) * ripple_rms * np.sqrt(1 - decay**2)
            step = step * np.repeat(np.exp(ripple), 2)
        if distance_noise_mm2_per_mm:  # the floor's texture, on both axes of each sensor
            std = np.sqrt(distance_noise_mm2_per_mm * np.repeat(travel_mm, 2)) * k_axes
            step = step + rng.normal(size=6) * std
        cum = cum + step
        if quantise:
            counts = np.trunc(cum - reported) if toward_zero else np.floor(cum) - reported
            reported = reported + counts
        else:
            counts = step
        clean[k] = step
        truth[k] = pose
        frames.append(
            Frame(k * dt, (k + 1) * dt, counts.reshape(3, 2).astype(float), np.ones(3, bool))
        )
    return Run(frames, truth, mean_tw, clean)


def mouse_reports(
    params: RobotParams,
    twist_fn,
    duration_s: float,
    intervals_s: tuple[float, float, float],
    *,
    rng: np.random.Generator,
    jitter_s: float = 5e-5,
    fine_dt_s: float = 1e-4,
):
    """Reports (time-ordered) of three mice polled at their own rates, phases and jitter.

    The robot follows ``twist_fn(t) -> (3,)`` integrated at ``fine_dt_s``; each mouse's
    cumulative motion is quantised to whole counts and reported at each poll where it
    changed. Returns (reports, fine_t, cumulative_counts).
    """
    from trimouse.estimator.records import Report

    g = Geometry.from_params(params)
    hv = twist_jacobian(g)
    n = int(round(duration_s / fine_dt_s))
    t = np.arange(n + 1) * fine_dt_s
    tw = np.asarray(twist_fn(t[:-1] + 0.5 * fine_dt_s)).T  # (n, 3); twist_fn vectorised
    cum = np.vstack([np.zeros(6), np.cumsum(tw @ hv.T * fine_dt_s, axis=0)])
    reports = []
    offset = rng.uniform(0, 1, 6)
    for i, ti in enumerate(intervals_s):
        phase = rng.uniform(0, ti)
        polls = np.arange(phase, duration_s, ti)
        polls = polls + rng.normal(0, jitter_s, polls.size) if jitter_s else polls
        polls = np.clip(np.sort(polls), 0, duration_s)
        c = np.column_stack(
            [np.interp(polls, t, cum[:, 2 * i]), np.interp(polls, t, cum[:, 2 * i + 1])]
        )
        now = np.floor(c + offset[2 * i : 2 * i + 2])
        d = np.diff(np.vstack([np.floor(offset[2 * i : 2 * i + 2]), now]), axis=0)
        for tp, (dx, dy) in zip(polls, d, strict=True):
            if dx or dy:
                reports.append(Report(float(tp), i + 1, int(dx), int(dy)))
    reports.sort(key=lambda r: r.t_s)
    return reports, t, cum

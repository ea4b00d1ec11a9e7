"""Polling the simulated mice: each on its own clock, reporting whole counts.

Each mouse is polled on its own clock (:class:`~devices.simulator.mice.MouseConfig`: rate,
phase, clipped gaussian jitter, USB latency, and the firmware's sensor read some way before
the poll the report is stamped with). At each poll the sensor's accumulated count-space
motion since its last report is split into the integer part (sent, saturated to
``count_limit``) and the fraction (kept), as a real sensor does; a poll with nothing to
send produces no report. An unplugged mouse is not polled, and starts afresh when plugged
back.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from trimouse.devices.simulator.faults import Interval, interval_mask
from trimouse.devices.simulator.mice import MouseConfig
from trimouse.estimator.records import SensorStatus


@dataclass(frozen=True)
class Polls:
    """Every poll of one mouse while plugged in, shape (M,) and (M, 2).

    times_s: the polls on the report clock minus the USB latency; sample_times_s: when the
    firmware read the sensor for each; measured_counts: the cumulative count-space travel
    at those reads; true_travel_mm: the cumulative true travel at the polls; counts: what
    each poll sent (zero: no report); lost: counts lost to saturation (2,).
    """

    times_s: np.ndarray
    sample_times_s: np.ndarray
    measured_counts: np.ndarray
    true_travel_mm: np.ndarray
    counts: np.ndarray
    lost: np.ndarray


def poll_times(mouse: MouseConfig, duration_s: float, rng_phase: np.random.Generator,
               rng_jitter: np.random.Generator) -> np.ndarray:
    """The times the host polls ``mouse`` over ``[0, duration_s]``, jitter included."""
    period = mouse.period_s
    phase = rng_phase.uniform(0.0, period) if mouse.phase_s is None else mouse.phase_s
    n = int(math.floor((duration_s - phase) / period)) + 1
    t = phase + np.arange(max(n, 0)) * period
    clip = mouse.jitter_clip_s
    if clip is None:
        clip = min(3.0 * mouse.jitter_s, 0.25 * period)
    if mouse.jitter_s > 0.0:
        t = t + np.clip(rng_jitter.normal(size=t.size) * mouse.jitter_s, -clip, clip)
    return t[(t >= 0.0) & (t <= duration_s)]


def readout(q_at_polls: np.ndarray, limit: int, carry: bool,
            rounds_down: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """Integer reports from cumulative count-space travel at each poll; fraction kept.
    The integer part of the unreported travel is taken toward zero, or with
    ``rounds_down`` rounded down.

    Returns (counts (M, 2) int, lost (2,) int).
    """
    q = q_at_polls.tolist()
    out = np.zeros((len(q), 2), dtype=np.int64)
    sent = [0.0, 0.0]  # position of the readout (integer-valued)
    lost = [0, 0]
    for k, row in enumerate(q):
        for ax in (0, 1):
            left = row[ax] - sent[ax]
            whole = math.floor(left) if rounds_down else int(left)  # the fraction stays
            n = max(-limit, min(limit, whole))
            out[k, ax] = n
            if carry:
                sent[ax] += n
            else:
                sent[ax] += whole
                lost[ax] += whole - n
    return out, np.array(lost, dtype=np.int64)


def plugged_readout(q_polls: np.ndarray, sampled: np.ndarray, unplugs: list[Interval],
                    t_grid: np.ndarray, q_cum: np.ndarray,
                    mouse: MouseConfig) -> tuple[np.ndarray, np.ndarray]:
    """:func:`readout` per stretch between unplugs: a mouse plugged back starts afresh,
    so the motion it had not reported when pulled, and its sub-count remainder, are gone."""
    returns = sorted(iv.t_end_s for iv in unplugs)
    edges = [0, *np.searchsorted(sampled, returns), len(sampled)]
    parts, lost = [], np.zeros(2, dtype=np.int64)
    for j in range(len(edges) - 1):
        a, b = edges[j], edges[j + 1]
        q = q_polls[a:b]
        if j > 0:  # the cumulative travel as the fresh mouse counts it, from its return
            q = q - np.array([np.interp(returns[j - 1], t_grid, q_cum[:, ax]) for ax in (0, 1)])
        c, n_lost = readout(q, mouse.count_limit, mouse.saturation_carry, mouse.rounds_down)
        parts.append(c)
        lost += n_lost
    return np.concatenate(parts) if parts else np.zeros((0, 2), dtype=np.int64), lost


def poll_mouse(mouse: MouseConfig, sensor: int, unplugs: Sequence[Interval], duration_s: float,
               t_grid: np.ndarray, q_cum: np.ndarray, true_cum: np.ndarray,
               rngs: dict[str, np.random.Generator]) -> Polls:
    """Poll ``mouse`` (sensor ``sensor``) over the run, from the cumulative count-space
    travel ``q_cum`` and true travel ``true_cum`` (both (n+1, 2) on ``t_grid``)."""
    polls = poll_times(mouse, duration_s, rngs["phase"], rngs["jitter"])
    # at most a quarter period, so that the sensor reads stay in poll order; drawn for
    # every poll before the unplugged ones go, so an unplug changes nothing else
    lead_max = min(mouse.sample_lead_max_s, 0.25 * mouse.period_s)
    lead = rngs["lead"].uniform(0.0, lead_max, polls.size)
    plugged = ~interval_mask(polls, unplugs, sensor)
    polls, lead = polls[plugged], lead[plugged]
    sampled = np.maximum(polls - lead, 0.0)
    q_polls = np.stack([np.interp(sampled, t_grid, q_cum[:, a]) for a in (0, 1)], axis=1)
    tr_polls = np.stack([np.interp(polls, t_grid, true_cum[:, a]) for a in (0, 1)], axis=1)
    counts, lost = plugged_readout(
        q_polls, sampled, [iv for iv in unplugs if iv.sensor == sensor], t_grid, q_cum, mouse,
    )
    return Polls(polls, sampled, q_polls, tr_polls, counts, lost)


def unplug_statuses(unplugs: Sequence[Interval], sensor: int,
                    mouse: MouseConfig) -> list[SensorStatus]:
    """The status changes the host sees of ``sensor``'s unplugs: the loss once the USB
    core notices, the return when the mouse is back (both on the report clock)."""
    statuses: list[SensorStatus] = []
    for iv in unplugs:
        if iv.sensor == sensor:
            lost_at = iv.t_start_s + mouse.usb_latency_s + mouse.unplug_notice_s
            statuses.append(SensorStatus(lost_at, sensor, False,
                                         reason="unplugged (simulated)"))
            statuses.append(SensorStatus(iv.t_end_s + mouse.usb_latency_s, sensor, True,
                                         reason="plugged back (simulated)"))
    return statuses

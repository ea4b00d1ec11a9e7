"""The HIL rig's unplugged run, emulated on the host with the rig's timing: every report
reaches the guest at its next 8 ms xHCI poll (after an injection lateness of up to 4 ms),
against a 32 ms report interval. With one mouse gone, the heading rests on the two left
(104 mm apart), whose reports are then mis-timed against each other by up to a poll: 1.3 mm
of travel at the slowed 160 mm/s, 20 counts. That, not a few counts, sets the floor of the
rig's unplug check (tests/hil/motion_tolerances.py, UNPLUG_PHI_FLOOR_DEG); this test measures it
on every run, also where QEMU is missing."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
from hil.motion_plan import (
    METHOD,
    REPLUG_AT_S,
    UNPLUG_AT_S,
    motion,
    slowed_params,
    slowed_reports,
)
from hil.motion_tolerances import UNPLUG_PHI_FLOOR_DEG, UNPLUG_POS_FLOOR_MM
from hil.pose_errors import pose_errors
from trimouse.devices.source import ListSource
from trimouse.estimator.factory import default_gate
from trimouse.estimator.records import Report, SensorStatus

from trimouse.pipeline import replay_steps

POLL_S = 0.008
FOCUS_S = 0.45  # the rig's replug until QEMU's input focus moved (measured 0.43-0.45 s)
# play seconds, as on the rig: from the unplug to the replug and its focus move
GONE, GONE_FROM_S, GONE_TO_S = 3, UNPLUG_AT_S, REPLUG_AT_S + FOCUS_S


def _rig_timed(reports: list[Report], rng: np.random.Generator) -> list[Report]:
    phase = rng.uniform(0.0, POLL_S)
    late = rng.uniform(0.0, 0.004, len(reports))
    out = [
        replace(r, t_s=math.ceil((r.t_s + d - phase) / POLL_S) * POLL_S + phase)
        for r, d in zip(reports, late, strict=True)
    ]
    return sorted(out, key=lambda r: r.t_s)


def _unplugged(reports: list[Report], first_s: float) -> list:
    items: list = []
    lost = back = False
    for r in reports:
        play = r.t_s - first_s
        if r.sensor == GONE and GONE_FROM_S <= play < GONE_TO_S:
            if not lost:
                items.append(SensorStatus(r.t_s, GONE, False, reason="unplugged"))
                lost = True
            continue
        if r.sensor == GONE and play >= GONE_TO_S and not back:
            items.append(SensorStatus(r.t_s - 1e-4, GONE, True))
            back = True
        items.append(r)
    return items


def test_two_mice_under_the_rigs_timing_stay_within_the_unplug_floor() -> None:
    # GIVEN the rig's motion, under eight draws of the rig's poll timing, replayed whole and
    # with one mouse gone from the middle of the straight to the rest after it
    result = motion()
    params = slowed_params(result)
    reports = slowed_reports(result)
    first = reports[0].t_s
    rng = np.random.default_rng(5)

    def errors(items: list) -> np.ndarray:
        steps = replay_steps(ListSource(items), params, METHOD, default_gate(METHOD))
        est = np.array([(s.pose.t_s, s.pose.x_mm, s.pose.y_mm, s.pose.phi_rad) for s in steps])
        return pose_errors(est, result, 0.0)

    worst = np.zeros(2)
    for _ in range(8):
        timed = _rig_timed(reports, rng)
        clean, gone = errors(timed), errors(_unplugged(timed, first))
        # THEN at every rest and at the end, within the rig check's bound
        assert np.all(gone[:, 0] <= 2.0 * clean[:, 0] + UNPLUG_POS_FLOOR_MM), (gone, clean)
        assert np.all(gone[:, 1] <= 2.0 * clean[:, 1] + UNPLUG_PHI_FLOOR_DEG), (gone, clean)
        worst = np.maximum(worst, (gone - 2.0 * clean).max(axis=0))
    # and the floor is not loose by an order of magnitude: two mice do pay for the timing
    assert worst[1] > 0.1 * UNPLUG_PHI_FLOOR_DEG, worst
    print(f"worst unplugged excess over 2x clean: {worst[0]:.3f} mm, {worst[1]:.3f} deg")

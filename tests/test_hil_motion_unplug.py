"""Hardware in the loop, in motion, with one mouse unplugged: the motion run's ``unplug``
run (``motion_run``, tests/hil/motion_scenario.py), the same simulated motion with one
mouse unplugged (``device_del``) in the middle of the straight and plugged back
(``device_add``) in the rest after it (tests/hil/motion_plan.py). The estimate goes on
with two mice, the mouse is taken back, no count is lost, and the pose error stays within
the uninterrupted run's (tests/hil/motion_tolerances.py).

Skipped with the reason when QEMU or the kernel cache is missing (tests/hil/setup.sh).
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hil.disturbance import expected_to_fail_if_disturbed
from hil.motion_analysis import sent, totals
from hil.motion_plan import GONE_MOUSE, GONE_SENSOR, REPLUG_AT_S, SLOW, UNPLUG_AT_S
from hil.motion_tolerances import UNPLUG_FACTOR, UNPLUG_PHI_FLOOR_DEG, UNPLUG_POS_FLOOR_MM
from trimouse.estimator.records import Report

pytestmark = pytest.mark.hil

# the reader looks for a lost mouse every 0.2 s; the rest is its open, grab and clock set
# in a guest whose CPU the live run keeps busy. Measured: 1.45 s on a fresh-clone CI run
# of this project's machine, whose reader loop took 0.82 s over the round that re-attached
# (its watermark against the attach time, both in the recording); under 1 s in others
REATTACH_S = 3.0
# the agent looks every 50 ms, so the reader may see the node first; by up to this much
AGENT_LOOK_S = 0.5


def test_unplug_the_estimate_goes_on_with_two_mice_and_takes_the_mouse_back(motion_run):
    # GIVEN the same motion with one mouse unplugged in the middle of the straight and
    # plugged back in the rest after it
    r = motion_run
    run = r["unplug"]
    assert run["rc"] == 0, run["err"]
    log = run["log"]
    assert log.t_del and log.t_add and log.t_back, log
    # THEN the recording marks one gap on that sensor, closed when the mouse came back
    assert len(run["gaps"]) == 1, run["gaps"]
    sensor, gap_from, gap_to = run["gaps"][0]
    assert sensor == GONE_SENSOR and gap_to is not None
    # at least half the planned absence; closed by trimouse within REATTACH_S of the
    # mouse's node appearing in the guest (the agent's own look at sysfs, every 50 ms): the
    # replug and the guest's enumeration before it take seconds under software emulation,
    # the reader then looks every 0.2 s
    gap_s = gap_to - gap_from
    assert 0.5 * (REPLUG_AT_S - UNPLUG_AT_S) < gap_s, (gap_s, log)
    appeared = run["appeared"]["t_mono"]
    assert appeared is not None and gap_from < appeared, (run["appeared"], gap_from)
    assert -AGENT_LOOK_S < gap_to - appeared < REATTACH_S, (gap_to - appeared, run["appeared"])
    # the live status says lost (going on with two) and back
    assert f"sensor {GONE_SENSOR} lost" in run["err"] and "estimating on 2 mice" in run["err"]
    assert f"sensor {GONE_SENSOR} back" in run["err"]
    # poses kept coming while it was gone: every frame of the gap, without a stall
    poses = run["poses"]
    during = poses[(poses[:, 1] > gap_from) & (poses[:, 1] < gap_to)]
    frame = SLOW / 125.0
    assert len(during) >= 0.9 * (gap_to - gap_from) / frame, (len(during), gap_to - gap_from)
    assert np.max(np.diff(during[:, 0])) < 0.5
    # it moved while the mouse was gone (the other two carried it)
    assert math.hypot(*(during[-1, 2:4] - during[0, 2:4])) > 50.0
    # the mouse was taken back: its reports after the gap, every count it was sent recorded
    items = run["items"]
    assert any(isinstance(i, Report) and i.sensor == GONE_SENSOR and i.t_s > gap_to for i in items)
    assert log.skipped.get(GONE_MOUSE, 0) > 0  # the motion it missed was not injected
    recorded, injected = totals(items), sent(r, "unplug")
    assert recorded[GONE_SENSOR] == injected[GONE_SENSOR]


def test_unplug_run_recording_holds_every_count_sent(motion_run):
    # every count sent to every mouse recorded on its sensor, also those of the mice that
    # stayed plugged while the other was plugged back: the rig waits for QEMU's input focus
    # to move to the new mouse before it injects again (Mice.await_focus; without that, a
    # report meant for another mouse could land in the new one and be lost)
    log = motion_run["unplug"]["log"]
    assert log.focus_s > 0.0 and log.t_back is not None, log
    # the replug fell in the rest: no report was due before the focus had moved
    assert log.replug_pause_s == 0.0, log
    # nothing dropped by the guest's kernel (the reader kept up) or discarded by the reader
    stats = motion_run["unplug"]["stats"]
    assert all(
        st.syn_dropped == 0 and st.discarded_dx == st.discarded_dy == 0 for st in stats.values()
    ), stats
    assert totals(motion_run["unplug"]["items"]) == sent(motion_run, "unplug")


def test_unplug_pose_error_stays_within_twice_the_uninterrupted_run(motion_run):
    # GIVEN the unplugged run's errors (its recording replayed, and its live trajectory),
    # and two uninterrupted runs to hold them against: the clean rig run (the same motion
    # with its own injector stalls) and the host replay of the unplugged run's motion as
    # injected (its stalls, every mouse present). The host's stalls are whole pauses of up
    # to 0.14 s (this VM pauses every 0.5 s): each is a stop-and-go the estimator follows
    # less well, and the two rig runs' differ. The uninterrupted run of the same motion is
    # taken as the worse of the two, at each rest and at the end.
    r = motion_run
    reference = np.maximum(r["clean"]["errors"], r["unplug"]["baseline"])
    with expected_to_fail_if_disturbed(r, "clean", "unplug"):
        for key in ("errors", "live_errors"):
            got = r["unplug"][key]
            # THEN within 2x of it, plus the floors
            bound_mm = UNPLUG_FACTOR * reference[:, 0] + UNPLUG_POS_FLOOR_MM
            bound_deg = UNPLUG_FACTOR * reference[:, 1] + UNPLUG_PHI_FLOOR_DEG
            assert np.all(got[:, 0] <= bound_mm), (key, got, reference)
            assert np.all(got[:, 1] <= bound_deg), (key, got, reference)

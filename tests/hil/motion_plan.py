"""The motion the rig plays into the guest's mice: a simulated rigid motion (a 1 m
straight, a 90 deg turn on the spot, a 90 deg arc of 400 mm radius; perfect floor, 125 Hz
mice, the rig's xHCI rate), in slow motion, and when its one mouse is unplugged.

Slow motion: QMP injection (``mouse_set`` + ``input-send-event`` per report, pipelined)
does not reach the 375 reports/s of three 125 Hz mice, so the run is played ``SLOW`` times
slower: every report time is multiplied by ``SLOW`` (so each mouse reports every
8 ms x SLOW, which the guest's 8 ms xHCI polls deliver one by one), and the parameters' frame
period and report interval are multiplied alike. The estimator then runs the same frames as
on the host replay of the same time-scaled reports, up to the rig's timing: each report
reaches the guest at the next 8 ms poll after its injection (jitter up to 8 ms against a
40 ms report interval) instead of at its exact time.

The unplug: one mouse ``device_del``-ed in the middle of the straight and plugged back
(``device_add``) in the rest after it; what it would have seen meanwhile is not injected
(it is not there to see it), and its first counts back are those of the spin. Nothing can
be injected from ``device_add`` until QEMU has moved its input focus to the new mouse (about
0.5 s; Mice.await_focus): a replug while moving would pause the whole motion abruptly, each
mouse at its own last report, a stop-and-go no robot makes (measured on the host replay of
such a pause at 5.5 s: 0.56 mm / 0.13 deg at the end against 0.15 mm / 0.03 deg without
it). Hence the replug in the rest; re-attaching a mouse in motion is tested on the host
(tests/trimouse/test_live.py).
"""

from __future__ import annotations

import math
from dataclasses import replace

from trimouse.devices.simulator import (
    MotionConfig,
    Scenario,
    SimConfig,
    SimulationResult,
    arc,
    simulate,
)
from trimouse.devices.simulator import spin as sim_spin
from trimouse.devices.simulator import translate as sim_translate
from trimouse.estimator.method_types import Method
from trimouse.estimator.params import RobotParams
from trimouse.estimator.records import Report

from .guest_files import MOUSE_OF_SENSOR
from .timeline import PlayReport

# slow motion: report times x SLOW. At 5 the guest's live run (about 29 ms of CPU a frame
# under software emulation) keeps up with its 40 ms frames with room to spare; at 4 its
# 32 ms frames kept it at 90-107 % CPU, the host's two cores oversubscribed by QEMU's
# threads and the injector, and the rig's timing noisier than its tolerances assume
SLOW = 5.0
METHOD = Method.EKF
GONE_SENSOR = 3
GONE_MOUSE = MOUSE_OF_SENSOR[GONE_SENSOR]
# play seconds: the unplug halfway through the 1 m straight (its reports span 0-1.745 s of
# the simulated time), the replug 0.08 s (simulated) into the rest after it (1.745-2.255 s),
# which leaves 0.43 s simulated, 2.1 s of play, for QEMU's focus move and the guest's
# re-attach before the spin
UNPLUG_AT_S, REPLUG_AT_S = 1.0 * SLOW, 1.825 * SLOW
# the rig's report timestamps are quantised to the guest's 8 ms xHCI polls: an rms
# jitter of 8 ms / sqrt(12), stated in the parameters as any mouse's jitter would be
RIG_JITTER_S = 0.008 / math.sqrt(12.0)


def motion() -> SimulationResult:
    """The simulated run: 1 m straight, 90 deg spin, 90 deg arc (r 400 mm), then rest."""
    scenario = Scenario(
        "hil-motion",
        (sim_translate(1000.0), sim_spin(math.pi / 2), arc(400.0, math.pi / 2)),
        description="1 m straight, 90 deg on the spot, 90 deg arc of 400 mm radius",
    )
    config = SimConfig.perfect(
        motion=MotionConfig(
            speed_mm_s=800.0, accel_mm_s2=1600.0, turn_rate_deg_s=360.0, turn_accel_deg_s2=720.0
        )
    ).with_rates(125)
    return simulate(scenario, config, seed=3)


def slowed_params(result: SimulationResult) -> RobotParams:
    """The run's true parameters in slow motion, with the rig's poll jitter."""
    p = result.true_params
    period = SLOW / 125.0
    est = replace(
        p.estimator,
        frame_period_s=period,
        report_interval_s=period,
        report_jitter_s=RIG_JITTER_S,
    )
    return replace(p, estimator=est)


def slowed_reports(result: SimulationResult) -> list[Report]:
    return [replace(r, t_s=r.t_s * SLOW) for r in result.reports if isinstance(r, Report)]


def play_reports(reports: list[Report]) -> list[PlayReport]:
    """The slowed ``reports`` as the rig plays them: play time from the first, mouse, counts."""
    t_first = reports[0].t_s
    return [(x.t_s - t_first, MOUSE_OF_SENSOR[x.sensor], x.dx, x.dy) for x in reports]

"""The live pipeline gives what a replay of the same reports gives, even when it lags."""

from __future__ import annotations

import io
import json
import math
import signal
import subprocess
import sys
import time
from dataclasses import replace

import numpy as np
import pytest
from scipy.stats import chi2
from trimouse.devices.simulator import (
    FaultConfig,
    Interval,
    Scenario,
    SimConfig,
    arc,
    simulate,
    translate,
)
from trimouse.devices.simulator import spin as sim_spin
from trimouse.devices.source import ListSource
from trimouse.devices.tum import read_tum
from trimouse.estimator.factory import default_gate
from trimouse.estimator.method_types import Decision, Method
from trimouse.estimator.records import Report, Watermark

from trimouse.live import LivePipeline
from trimouse.live_simulated import PacedSource
from trimouse.pipeline import replay_steps


def test_live_equals_replay_when_the_estimator_falls_behind(tmp_path):
    # GIVEN a short simulated drive with 125 Hz mice and 4 ms frames (the pipeline often
    # waits for the next report), played in real time, each report reaching the pipeline
    # 30 ms after its timestamp (USB, the reader's reordering), with watermarks
    sim = simulate("arc", SimConfig.for_surface("flat").with_rates(125), seed=2)
    items = [i for i in sim.reports if i.t_s < sim.reports[0].t_s + 2.0]
    config = replace(sim.true_params.estimator, frame_period_s=0.004)
    params = replace(sim.true_params, estimator=config)
    fast = PacedSource(items, speed=1e9)
    replayed = [s.pose for s in replay_steps(fast, params, Method.THESIS, None)]
    stall = {"n": 0}

    def slow(step):  # the estimator side stalls now and then, as on a busy computer
        stall["n"] += 1
        if stall["n"] % 50 == 0:
            time.sleep(0.08)

    source = PacedSource(items, speed=1.0, latency_s=0.03)
    pipeline = LivePipeline(
        source, params, method=Method.THESIS, pose_out=io.StringIO(), pose_rate_hz=0, on_step=slow
    )
    # WHEN it runs live
    pipeline.run(out_tum=tmp_path / "live.tum")
    live = read_tum(tmp_path / "live.tum")
    # THEN every frame is the replay's frame: no report was too late for its frame
    expected = np.array([[p.t_s, p.x_mm, p.y_mm, p.phi_rad] for p in replayed])
    assert live.shape == expected.shape
    assert np.allclose(live[:, 1:3], expected[:, 1:3], atol=2e-6)  # TUM's 9 decimals of metres
    assert stall["n"] == len(expected)


def test_a_stopped_pipeline_estimates_what_it_has_read_before_it_ends(tmp_path):
    # GIVEN a drive whose reports the reader has all queued (the recording holds them)
    # while the estimator is still at its first frames
    sim = simulate("arc", SimConfig.for_surface("flat").with_rates(125), seed=3)
    items = [i for i in sim.reports if i.t_s < sim.reports[0].t_s + 1.5]
    params = sim.true_params
    replayed = [s.pose for s in replay_steps(PacedSource(items, speed=1e9), params, Method.EKF,
                                             default_gate(Method.EKF))]
    steps = {"n": 0}

    def stop_early(step):  # a SIGTERM's handler, 20 frames in
        steps["n"] += 1
        if steps["n"] == 20:
            pipeline.stop()

    source = PacedSource(items, speed=1e9)
    pipeline = LivePipeline(source, params, method=Method.EKF, gate=default_gate(Method.EKF),
                            pose_out=io.StringIO(), pose_rate_hz=0, on_step=stop_early)
    pipeline.warm_up()  # the reader queues every report while nothing is estimated yet
    # WHEN it is stopped
    pipeline.run(out_tum=tmp_path / "live.tum")
    # THEN its trajectory goes on to the end of what was read, every frame the replay's
    live = read_tum(tmp_path / "live.tum")
    expected = np.array([[p.t_s, p.x_mm, p.y_mm, p.phi_rad] for p in replayed])
    assert steps["n"] == len(expected) > 100
    assert live.shape == expected.shape
    assert np.allclose(live[:, 1:3], expected[:, 1:3], atol=2e-6)  # TUM's 9 decimals of metres


def test_paced_source_sends_watermarks_while_the_mice_are_silent():
    gap = [Report(0.0, 1, 1, 0), Report(0.3, 1, 1, 0)]
    seen = list(PacedSource(gap, speed=3.0, tick_s=0.03))
    marks = [i.t_s for i in seen if isinstance(i, Watermark)]
    assert len(marks) >= 5 and all(0.0 < t < 0.3 for t in marks) and marks == sorted(marks)


def _replay(items: list, params) -> list:
    return list(replay_steps(ListSource(items), params, Method.EKF, default_gate(Method.EKF)))


def _trajectory(items: list, params) -> np.ndarray:
    return _poses(_replay(items, params))


def _poses(steps: list) -> np.ndarray:
    return np.array([(s.pose.t_s, s.pose.x_mm, s.pose.y_mm, s.pose.phi_rad) for s in steps])


def test_a_mouse_lost_and_back_while_moving_is_taken_back_at_no_cost():
    # GIVEN simulated drives on the flat floor (125 Hz mice: a 1 m straight, a quarter turn
    # on the spot, a quarter arc), and the same drives with sensor 3 unplugged halfway
    # through the straight (the simulator's unplug: its reports stop, the ENODEV comes
    # MouseConfig.unplug_notice_s later) and plugged back in the middle of the spin. The
    # HIL rig replugs in a rest (tests/hil/motion_plan.py): a return in motion is tested here.
    scenario = Scenario(
        "replug", (translate(1000.0), sim_spin(math.pi / 2), arc(400.0, math.pi / 2))
    )
    config = SimConfig.for_surface("flat").with_rates(125)
    end_errors = []
    for seed in range(6):
        sim = simulate(scenario, config, seed=seed)
        t_lost, t_back = 0.5 * sim.plan.t_stop_s[0], sim.plan.t_stop_s[1] - 0.3
        faults = FaultConfig(unplugs=(Interval(3, t_lost, t_back),))
        unplugged = simulate(scenario, replace(config, faults=faults), seed=seed).reports
        reports = list(sim.reports)
        # the same drive: the other mice's reports are the same
        assert [r for r in unplugged if isinstance(r, Report) and r.sensor != 3] == [
            r for r in reports if isinstance(r, Report) and r.sensor != 3
        ]
        # WHEN both are replayed
        clean = _trajectory(reports, sim.true_params)
        steps = _replay(list(unplugged), sim.true_params)
        interrupted = _poses(steps)
        assert len(interrupted) == len(clean)  # a frame for every frame, mouse or no mouse
        # THEN once the mouse is back, every moving frame tests all three sensors (the
        # three-relation threshold) and takes them (a mouse left out is tested on one)
        back = [s.gate for s in steps if s.gate.t_s > t_back + 0.3 and s.gate.decision
                is not Decision.IDLE]
        three = chi2.isf(sim.true_params.estimator.gate_false_alarm_prob, 3)
        assert back and all(g.threshold == pytest.approx(three) for g in back)
        assert sum(g.decision is Decision.ACCEPT for g in back) >= 0.99 * len(back)
        # ... and the heading follows the uninterrupted run's, up to the returned mouse's
        # fresh sub-count remainders and its floor ripple learnt afresh: measured 0.15 deg at
        # most over the spin's end and the arc in 12 drives
        k = np.searchsorted(clean[:, 0], t_back + 0.3)
        drift = (interrupted[-1, 3] - clean[-1, 3]) - (interrupted[k, 3] - clean[k, 3])
        assert abs(math.degrees(drift)) < 0.2, (seed, math.degrees(drift))
        final = sim.final_pose
        end_errors.append(
            [
                (math.hypot(*(run[-1, 1:3] - final[:2])), abs(math.degrees(run[-1, 3] - final[2])))
                for run in (clean, interrupted)
            ]
        )
    # ... and the end error, over the drives, stays within 2x the uninterrupted (measured:
    # 1.3x in position, 1.3x in heading over 12 drives; one drive alone can exceed 2x)
    mean = np.mean(np.array(end_errors), axis=0)  # rows: clean, interrupted; (mm, deg)
    assert np.all(mean[1] <= 2.0 * mean[0]), mean


def test_live_command_on_the_simulated_robot_stops_cleanly_on_sigterm(tmp_path):
    out = tmp_path / "live.tum"
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "trimouse",
            "live",
            "--simulate",
            "straight",
            "--method",
            "thesis",
            "--pose-rate",
            "5",
            "--out",
            str(out),
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    first = proc.stdout.readline()  # a pose arrives: the pipeline runs
    assert json.loads(first)["gate"] in ("accept", "idle")
    time.sleep(0.7)
    proc.send_signal(signal.SIGTERM)
    stdout, stderr = proc.communicate(timeout=60)
    assert proc.returncode == 0, stderr
    assert "Traceback" not in stderr
    assert len(read_tum(out)) > 10  # the trajectory up to the stop was written whole


@pytest.mark.parametrize("gate", ["parity", "distance"])
def test_the_warm_up_reaches_the_gate_s_alarm_path(gate: str) -> None:
    # GIVEN a fresh process (its own compiled kernels, none loaded yet) WHEN the live
    # pipeline's warm-up runs THEN the gate's alarm kernel is loaded too: a drive's first
    # fault would otherwise wait for its compilation (seconds) while the mice queue
    script = (
        "from trimouse.estimator import _ekf_kernels as k\n"
        "from trimouse.estimator.method_types import Gate, Method\n"
        "from trimouse.estimator.params import nominal\n"
        "from trimouse.live import warm_up_estimator\n"
        "assert not k.alarm_step.signatures\n"
        f"warm_up_estimator(nominal(60.0, 400.0), Method.EKF, Gate({gate!r}))\n"
        "print(len(k.alarm_step.signatures))\n"
    )
    done = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True,
                          timeout=600, check=False)  # fmt: skip
    assert done.returncode == 0, done.stderr
    assert int(done.stdout.split()[-1]) >= 1


def test_the_live_command_reads_the_mice_with_the_warm_heap_frozen(tmp_path) -> None:
    # GIVEN a fresh process running `trimouse live` on the simulated robot WHEN the run
    # is over THEN what start-up built (the modules, the estimator's warm kernels) is out
    # of the collector's reach: a full collection, which holds the interpreter lock while
    # the reader waits to read, walks only what the run allocated
    script = (
        "import gc, sys\n"
        "from trimouse import cli\n"
        "rc = cli.main(['live', '--simulate', 'straight', '--duration', '1',\n"
        "               '--pose-rate', '0', '--out', sys.argv[1]])\n"
        "from trimouse.estimator import _ekf_kernels as k\n"
        "walked = {id(o) for o in gc.get_objects()}\n"
        "print(rc, gc.get_freeze_count(), id(k.frame_step) in walked, len(walked))\n"
    )
    done = subprocess.run([sys.executable, "-c", script, str(tmp_path / "live.tum")],
                          capture_output=True, text=True, timeout=600, check=False)  # fmt: skip
    assert done.returncode == 0, done.stderr
    rc, frozen, kernel_walked, walked = done.stdout.split()[-4:]
    assert rc == "0" and kernel_walked == "False"
    # the warm heap is most of the objects: several times what a collection still walks
    assert int(frozen) > 3 * int(walked), (frozen, walked)

"""The live pipeline gives what a replay of the same reports gives, even when it lags."""

from __future__ import annotations

import io
import json
import signal
import subprocess
import sys
import time
from dataclasses import replace

import numpy as np

from devices.simulator import SimConfig, simulate
from devices.tum import read_tum
from estimator.methods import Method
from estimator.records import Watermark
from trimouse.live import LivePipeline, PacedSource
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


def test_paced_source_sends_watermarks_while_the_mice_are_silent():
    sim = simulate("stand", SimConfig.perfect(), seed=0)
    items = [w for w in [*sim.reports] if True]
    from estimator.records import Report

    gap = [Report(0.0, 1, 1, 0), Report(0.3, 1, 1, 0)]
    seen = list(PacedSource(gap, speed=3.0, tick_s=0.03))
    marks = [i.t_s for i in seen if isinstance(i, Watermark)]
    assert len(marks) >= 5 and all(0.0 < t < 0.3 for t in marks) and marks == sorted(marks)
    assert items == [] or all(i.t_s >= 0 for i in items)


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

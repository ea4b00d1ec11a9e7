r"""The simulation: a three-mouse robot driven along a known path, seeded and deterministic.

This package is the *truth model*, not the filter model. It never calls
:mod:`estimator.kinematics`: the robot's rigid motion is integrated on a fine time grid,
each sensor point is placed in the field frame at every fine step, and each sensor's
displacement in its own (rotating) frame is accumulated from those fine steps. A bug in
the estimator's count model therefore cannot make the tests agree with themselves.

Symbols and conventions (docs/frames.md):
    F field frame; C body frame (origin at the reference point, y towards sensor 1)
    pose (x, y, phi) of C in F, mm and rad, phi CCW positive, not wrapped
    body twist (v_x, v_y, omega), mm/s and rad/s
    sensor i: position p_i in C, x axis at psi_i in C, resolutions r_x, r_y (mm/count)
    raw counts (as evdev gives them): (d_x / r_x, s_i d_y / r_y), s_i = -1 when flip_y

Pipeline of :func:`simulate`:

1. **Motion** (:mod:`devices.simulator.motion`). A :class:`Scenario` is a sequence of moves
   (translation, spin, arc; trapezoidal profiles under speed and acceleration limits) or
   of twist segments (ramps of the body twist under acceleration limits, then holds: the
   drive families of :mod:`devices.simulator.drives`). On the fine grid ``t_k = k dt``
   (``dt`` = ``SimConfig.fine_step_s``, default 0.1 ms) each step's motion is the exact
   integral of the twist, so a 1000 mm run is exactly 1000 mm.
2. **Rigid motion** (:mod:`devices.simulator.rigid_motion`): the pose by the SE(2)
   exponential of each step's twist, each sensor's chord in its own frame.
3. **What the sensor sees** (:mod:`devices.simulator.sensor_model`, each model off in
   :meth:`SimConfig.perfect`): true parameters drawn off the nominal ones
   (:mod:`devices.simulator.true_robot`); the resolution modulated by floor height and
   stepped; noise growing with distance; random readings above the sensor's maximum speed
   and in fault bursts; zero motion during lift-off and while unplugged
   (:mod:`devices.simulator.faults`).
4. **Polling** (:mod:`devices.simulator.polling`): each mouse on its own clock, whole
   counts sent, the fraction kept.

The result is a :class:`~devices.simulator.result.SimulationResult`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from trimouse.devices.simulator.config import SimConfig
from trimouse.devices.simulator.mice import MouseConfig
from trimouse.devices.simulator.motion import Scenario, plan_motion
from trimouse.devices.simulator.polling import poll_mouse, unplug_statuses
from trimouse.devices.simulator.random_streams import streams
from trimouse.devices.simulator.report_stream import Timeline, merge_reports
from trimouse.devices.simulator.result import SensorTruth, SimulationResult
from trimouse.devices.simulator.rigid_motion import integrate_pose, sensor_steps
from trimouse.devices.simulator.scenarios import build_scenario
from trimouse.devices.simulator.sensor_model import sensed_counts
from trimouse.devices.simulator.true_robot import draw_true_params
from trimouse.estimator.params import SensorParams
from trimouse.estimator.records import N_SENSORS, PoseSample, SensorStatus


@dataclass(frozen=True)
class _FineGrid:
    """The run's fine time grid: ``t_s`` (n+1,) from 0 by ``dt_s``, ``t_mid_s`` (n,) the
    middle of each step, ``pose`` (n+1, 3) the true pose on it."""

    t_s: np.ndarray
    t_mid_s: np.ndarray
    dt_s: float
    duration_s: float
    pose: np.ndarray


def simulate(scenario: Scenario | str, config: SimConfig | None = None,
             seed: int = 0) -> SimulationResult:
    """Simulate ``scenario`` (a :class:`Scenario` or a registered name) under ``config``.

    Deterministic in (scenario, config, seed).
    """
    config = config or SimConfig()
    rngs = streams(seed)
    if isinstance(scenario, str):
        scenario = build_scenario(scenario, config.nominal, seed)
    robot_rng = (rngs["robot"] if config.robot_seed is None
                 else streams(config.robot_seed)["robot"])
    true_params = draw_true_params(config.nominal, config.mount, config.surface, robot_rng)

    plan = plan_motion(scenario, config.motion)
    dt = config.fine_step_s
    n_steps = int(math.ceil(plan.duration_s / dt))
    t_grid, pose = integrate_pose(plan, n_steps, dt)
    grid = _FineGrid(t_grid, t_grid[:-1] + 0.5 * dt, dt, n_steps * dt, pose)

    sensors = []
    timelines: list[Timeline] = []
    statuses: list[SensorStatus] = []
    for i in range(N_SENSORS):
        truth, timeline = _simulate_sensor(i + 1, true_params.sensors[i], config.mice[i],
                                           config, grid, rngs)
        statuses += unplug_statuses(config.faults.unplugs, i + 1, config.mice[i])
        sensors.append(truth)
        timelines.append(timeline)

    return SimulationResult(
        scenario=scenario, config=config, seed=seed, plan=plan,
        reports=merge_reports(timelines, statuses),
        truth=_truth_samples(grid, config.truth_rate_hz, n_steps),
        true_params=true_params, nominal_params=config.nominal,
        sensors=tuple(sensors),  # type: ignore[arg-type]
        duration_s=grid.duration_s,
    )


def _simulate_sensor(sid: int, sp: SensorParams, mouse: MouseConfig, config: SimConfig,
                     grid: _FineGrid,
                     rngs: dict[str, np.random.Generator]) -> tuple[SensorTruth, Timeline]:
    """Sensor ``sid``'s truth over the run and its mouse's report timeline."""
    faults = config.faults
    steps_mm = sensor_steps(grid.pose, np.array([sp.x_mm, sp.y_mm]), sp.orientation_rad)
    counts_inc, fault_list = sensed_counts(steps_mm, grid.t_mid_s, grid.dt_s, grid.duration_s,
                                           sp, sid, config.surface, faults, rngs)
    q_cum = np.vstack([np.zeros((1, 2)), np.cumsum(counts_inc, axis=0)])
    true_cum = np.vstack([np.zeros((1, 2)), np.cumsum(steps_mm, axis=0)])
    polls = poll_mouse(mouse, sid, faults.unplugs, grid.duration_s, grid.t_s, q_cum, true_cum,
                       rngs)
    timeline = (polls.times_s + mouse.usb_latency_s, sid, polls.counts, mouse.usb_latency_s)
    truth = SensorTruth(
        sensor=sid, true_travel_mm=true_cum[-1].copy(), measured_counts=q_cum[-1].copy(),
        reported_counts=polls.counts.sum(axis=0), lost_counts=polls.lost,
        poll_times_s=polls.times_s, poll_counts=polls.counts,
        poll_true_travel_mm=polls.true_travel_mm, poll_measured_counts=polls.measured_counts,
        poll_sample_times_s=polls.sample_times_s,
        report_interval_s=mouse.period_s, usb_latency_s=mouse.usb_latency_s,
        faults=tuple(sorted(fault_list, key=lambda f: f.t_start_s)),
    )
    return truth, timeline


def _truth_samples(grid: _FineGrid, rate_hz: float, n_steps: int) -> list[PoseSample]:
    """The true pose at ``rate_hz`` on the fine grid, plus the final pose."""
    stride = max(int(round(1.0 / (rate_hz * grid.dt_s))), 1)
    idx = np.arange(0, n_steps + 1, stride)
    if idx[-1] != n_steps:
        idx = np.append(idx, n_steps)
    t_grid, pose = grid.t_s, grid.pose
    return [PoseSample(float(t_grid[k]), float(pose[k, 0]), float(pose[k, 1]), float(pose[k, 2]))
            for k in idx]

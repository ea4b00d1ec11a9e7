"""One simulated run's results, and the report source over them.

:class:`SimulationResult` carries the reports, the true trajectory, the true and nominal
parameters, and per sensor the true travel, the sensor's own noisy count-space travel,
every poll and every fault interval, so that tests and benchmarks can score against them.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np
from trimouse.devices.simulator.config import SimConfig
from trimouse.devices.simulator.faults import FaultInterval
from trimouse.devices.simulator.motion import MotionPlan, Scenario, TwistPlan
from trimouse.devices.source import SourceBase
from trimouse.estimator.params import RobotParams
from trimouse.estimator.records import PoseSample, SourceItem


@dataclass(frozen=True)
class SensorTruth:
    """Ground truth of one sensor (``sensor`` 1-3) over the run.

    true_travel_mm (2,): geometric travel in the sensor's own frame (right-handed, mm).
    measured_counts (2,): the sensor's own count-space travel, raw count units (with
    flip_y, resolution, height modulation, noise and faults applied): what an ideal
    integer-remainder readout would have sent.
    reported_counts (2,) int: sum of the reports. lost_counts (2,) int: lost to saturation.
    poll_times_s (M,): every poll (also those with nothing to send), on the report clock
    minus the USB latency. poll_counts (M, 2) int: what each poll sent (zero: no report).
    poll_true_travel_mm (M, 2): the cumulative true travel at each poll.
    poll_sample_times_s (M,): when the firmware read the sensor for each poll (up to
    ``MouseConfig.sample_lead_max_s`` before it); poll_measured_counts (M, 2): the
    cumulative measured count-space travel at those instants, what the poll reports from.
    """

    sensor: int
    true_travel_mm: np.ndarray
    measured_counts: np.ndarray
    reported_counts: np.ndarray
    lost_counts: np.ndarray
    poll_times_s: np.ndarray
    poll_counts: np.ndarray
    poll_true_travel_mm: np.ndarray
    poll_measured_counts: np.ndarray
    poll_sample_times_s: np.ndarray
    report_interval_s: float
    usb_latency_s: float
    faults: tuple[FaultInterval, ...]


@dataclass(frozen=True)
class SimulationResult:
    """One simulated run. ``reports`` are time-ordered Report and SensorStatus items;
    ``truth`` the true pose at ``SimConfig.truth_rate_hz`` plus the final pose."""

    scenario: Scenario
    config: SimConfig
    seed: int
    plan: MotionPlan | TwistPlan
    reports: list[SourceItem]
    truth: list[PoseSample]
    true_params: RobotParams
    nominal_params: RobotParams
    sensors: tuple[SensorTruth, SensorTruth, SensorTruth]
    duration_s: float

    @property
    def fault_intervals(self) -> list[FaultInterval]:
        return sorted((f for s in self.sensors for f in s.faults),
                      key=lambda f: (f.t_start_s, f.sensor))

    def truth_array(self) -> np.ndarray:
        """Shape (N, 4): t_s, x_mm, y_mm, phi_rad."""
        return np.array([[p.t_s, p.x_mm, p.y_mm, p.phi_rad] for p in self.truth])

    @property
    def final_pose(self) -> np.ndarray:
        p = self.truth[-1]
        return np.array([p.x_mm, p.y_mm, p.phi_rad])

    def source(self, *, announce_intervals: bool = True) -> SimulatorSource:
        return SimulatorSource(self, announce_intervals=announce_intervals)


class SimulatorSource(SourceBase):
    """A :class:`devices.source.ReportSource` over a simulated run.

    ``announce_intervals`` True gives each mouse's configured report interval in
    ``report_interval_s`` (as known hardware would); False leaves it to be measured.
    """

    def __init__(self, result: SimulationResult, *, announce_intervals: bool = True) -> None:
        self.result = result
        if announce_intervals:
            self.report_interval_s = tuple(s.report_interval_s for s in result.sensors)  # type: ignore[assignment]
        else:
            self.report_interval_s = (None, None, None)

    def __iter__(self) -> Iterator[SourceItem]:
        return iter(self.result.reports)

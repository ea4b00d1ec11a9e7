"""Records that cross package boundaries: small frozen values and plain arrays.

Sensors are numbered 1, 2, 3 as on the robot (docs/frames.md); arrays indexed by sensor use
``sensor - 1``. Counts are raw, as the mouse gave them (evdev REL_X / REL_Y: REL_Y grows
towards the user for ordinary mice; the parameters' ``flip_y`` turns them into a
right-handed sensor frame, see :mod:`estimator.kinematics`).
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields
from typing import NamedTuple

import numpy as np

SENSOR_IDS: tuple[int, int, int] = (1, 2, 3)
N_SENSORS = 3


@dataclass(frozen=True, slots=True)
class Report:
    """One report of one mouse: the counts it accumulated since its previous report.

    ``t_s`` is the report's time on a monotonic clock (kernel timestamp for evdev).
    """

    t_s: float
    sensor: int
    dx: int
    dy: int


@dataclass(frozen=True, slots=True)
class SensorStatus:
    """A change in a sensor's availability (unplugged, back, reports lost).

    ``connected`` False means the sensor gives no data from ``t_s`` on until a status with
    ``connected`` True; ``dropped`` counts reports the source knows it lost (SYN_DROPPED).
    """

    t_s: float
    sensor: int
    connected: bool
    dropped: int = 0
    reason: str = ""


@dataclass(frozen=True, slots=True)
class Watermark:
    """The source's promise that no later item will have a time before ``t_s``.

    Live sources send it as time passes (also while every mouse is silent), in order with
    their reports, so the framer finishes frames exactly when no report can still reach
    them, and never earlier: a frame is not closed on the wall clock while a report for it
    is still queued behind a busy estimator.
    """

    t_s: float


SourceItem = Report | SensorStatus | Watermark


@dataclass(frozen=True, slots=True)
class Frame:
    """Counts of the three sensors over one fixed-period frame ``(t_start_s, t_end_s]``.

    ``counts``: shape (3, 2), float, raw count units (as the mouse reports, before flip_y);
    a report's integer counts are spread over the frames its poll window overlaps, so a
    frame's counts are fractional but their sum over frames equals the reports' sum.
    ``present``: shape (3,), bool, False where the sensor was disconnected during the frame
    (its counts are then zero and carry no information).
    ``n_reports``: shape (3,), reports that contributed to the frame.
    ``report_interval_s``: shape (3,), each mouse's report interval as the framer knows it
    (given or measured), or None when unknown: the noise model's interpolation term and its
    quantisation of mice that report less than once a poll depend on it.
    """

    t_start_s: float
    t_end_s: float
    counts: np.ndarray
    present: np.ndarray
    n_reports: np.ndarray = field(default_factory=lambda: np.zeros(3, dtype=np.int64))
    report_interval_s: np.ndarray | None = None

    @property
    def dt_s(self) -> float:
        return self.t_end_s - self.t_start_s

    @property
    def moving(self) -> bool:
        """True when any sensor saw any motion in this frame."""
        return bool(np.any(self.counts != 0.0))


class PoseSample(NamedTuple):
    """An estimated or true pose in the field frame at ``t_s``: mm, rad (CCW positive).

    A NamedTuple (immutable, cheap to build: one per frame, also while standing).
    """

    t_s: float
    x_mm: float
    y_mm: float
    phi_rad: float
    covariance: np.ndarray | None = None  # (3, 3) over (x_mm, y_mm, phi_rad) when known


# A pose covariance's upper triangle, row by row, as the outputs write it (``cov[...]``):
# built once, numpy builds it afresh per call at more than the EKF update's cost
POSE_COV_UPPER = np.triu_indices(3)


@dataclass(frozen=True, slots=True)
class FrameBatch:
    """Consecutive frames as columns (the replay's batch path): what a list of
    :class:`Frame` holds, frame j in row j.

    ``t_start_s``, ``t_end_s`` (N,); ``counts`` (N, 6) raw, sensor by sensor (x, y);
    ``present`` (N, 3) bool; ``n_reports`` (N, 3); ``report_interval_s`` (N, 3).
    """

    t_start_s: np.ndarray
    t_end_s: np.ndarray
    counts: np.ndarray
    present: np.ndarray
    n_reports: np.ndarray
    report_interval_s: np.ndarray

    def __len__(self) -> int:
        return int(self.t_start_s.shape[0])

    def frame(self, j: int) -> Frame:
        """Row j as a :class:`Frame` (for the per-frame path)."""
        intervals = self.report_interval_s[j].copy()
        intervals.flags.writeable = False
        return Frame(
            float(self.t_start_s[j]),
            float(self.t_end_s[j]),
            self.counts[j].reshape(N_SENSORS, 2).copy(),
            self.present[j].copy(),
            self.n_reports[j].copy(),
            intervals,
        )

    @classmethod
    def concatenate(cls, batches: list[FrameBatch]) -> FrameBatch:
        """Consecutive batches (a log's chunks) as one."""
        columns = [f.name for f in fields(cls)]
        if not batches:
            return cls.from_frames([])
        return cls(*(np.concatenate([getattr(b, c) for b in batches]) for c in columns))

    @classmethod
    def from_frames(cls, frames: list[Frame]) -> FrameBatch:
        """Frames as columns (frames without intervals get NaN there)."""
        n = len(frames)
        return cls(
            np.array([f.t_start_s for f in frames], dtype=float).reshape(n),
            np.array([f.t_end_s for f in frames], dtype=float).reshape(n),
            np.array([np.asarray(f.counts, dtype=float).reshape(6) for f in frames]).reshape(n, 6),
            np.array([np.asarray(f.present, dtype=bool) for f in frames]).reshape(n, 3),
            np.array([np.asarray(f.n_reports) for f in frames], dtype=np.int64).reshape(n, 3),
            np.array(
                [
                    f.report_interval_s if f.report_interval_s is not None else np.full(3, np.nan)
                    for f in frames
                ],
                dtype=float,
            ).reshape(n, 3),
        )

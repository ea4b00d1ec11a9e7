"""A calibration run framed for the least squares: its counts, which sensors saw, its weights."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from trimouse.calibration.manifest import Run, iter_reports
from trimouse.devices.source_columns import frame_batches

DEFAULT_FRAME_S = 0.1


@dataclass
class RunData:
    """One run framed: counts (F, 6) raw, present mask (F, 3)."""

    run: Run
    counts: np.ndarray
    present: np.ndarray
    weights: np.ndarray = field(default_factory=lambda: np.zeros((0, 6)))
    end_std: np.ndarray = field(default_factory=lambda: np.zeros(3))
    center_std: np.ndarray = field(default_factory=lambda: np.zeros(0))
    scale_c: float = 1.0
    rho: float = 0.0
    # robust loss: per-count IRLS weights rho'(r^2) (F, 6), fixed during a solve; the
    # frame's twist is solved with weights * robust (1 for the linear loss)
    robust: np.ndarray = field(default_factory=lambda: np.ones((0, 6)))

    def twist_weights(self) -> np.ndarray:
        return self.weights * self.robust if self.robust.shape == self.weights.shape \
            else self.weights


def frame_run(run: Run, frame_period_s: float) -> RunData:
    """Frame a run's reports; keep the frames where something moved (and two sensors saw)."""
    counts, present = [np.zeros((0, 6))], [np.zeros((0, 3), dtype=bool)]
    for frames in frame_batches(iter_reports(run.file), frame_period_s):
        keep = np.any(frames.counts != 0.0, axis=1) & (frames.present.sum(axis=1) >= 2)
        counts.append(frames.counts[keep])
        present.append(frames.present[keep])
    return RunData(run=run, counts=np.concatenate(counts), present=np.concatenate(present))

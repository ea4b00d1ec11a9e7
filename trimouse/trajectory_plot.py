"""``replay --plot FILE``: the estimated path and heading of one or more TUM trajectories,
in the figures' style (:mod:`trimouse.plot_style`): FILE (.png or .svg) and the same
figure in the other format beside it."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np

from trimouse.devices.tum import read_tum
from trimouse.plot_style import FORMATS, label_axes, pyplot, save_figure


def plot_format(path: str | Path) -> str | None:
    """matplotlib's format for ``path``'s extension, or None when it is not one we write."""
    suffix = Path(path).suffix.lower().lstrip(".")
    return suffix if suffix in FORMATS else None


def plot_paths(path: str | Path, trajectories: Sequence[tuple[str, str | Path]]) -> None:
    """The path in the plane (m) and the heading over time (deg) of each (label, TUM file),
    written whole or not at all, as ``path`` and its other format beside it."""
    plt = pyplot()
    fig, (ax_path, ax_heading) = plt.subplots(1, 2, figsize=(11, 5))
    try:
        for label, tum in trajectories:
            rows = read_tum(tum)  # t_s, x_mm, y_mm, phi_rad (unwrapped)
            ax_path.plot(rows[:, 1] / 1e3, rows[:, 2] / 1e3, lw=1, label=label)
            ax_heading.plot(rows[:, 0], np.degrees(rows[:, 3]), lw=1, label=label)
        ax_path.set_aspect("equal", adjustable="datalim")
        label_axes(ax_path, "x (m)", "y (m)", "path")
        label_axes(ax_heading, "t (s)", "heading φ (deg)", "heading")
        for ax in (ax_path, ax_heading):
            ax.legend(loc="best")
        fig.tight_layout()
        save_figure(fig, path)
    finally:
        plt.close(fig)

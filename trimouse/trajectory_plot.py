"""``replay --plot``: the estimated path and heading of one or more TUM trajectories, drawn
by matplotlib without a display (Agg), written as PNG or SVG by the file's extension."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np

from trimouse.devices.tum import read_tum
from trimouse.estimator.atomic import atomic_write

FORMATS = {".png": "png", ".svg": "svg"}


def plot_format(path: str | Path) -> str | None:
    """matplotlib's format for ``path``'s extension, or None when it is not one we write."""
    return FORMATS.get(Path(path).suffix.lower())


def plot_paths(path: str | Path, trajectories: Sequence[tuple[str, str | Path]]) -> None:
    """The path in the plane (m) and the heading over time (deg) of each (label, TUM file),
    written whole or not at all."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    # SVG text as text, not outlines: searchable, and the labels readable by a test
    plt.rcParams["svg.fonttype"] = "none"
    fig, (ax_path, ax_heading) = plt.subplots(1, 2, figsize=(11, 5))
    try:
        for label, tum in trajectories:
            rows = read_tum(tum)  # t_s, x_mm, y_mm, phi_rad (unwrapped)
            ax_path.plot(rows[:, 1] / 1e3, rows[:, 2] / 1e3, lw=1, label=label)
            ax_heading.plot(rows[:, 0], np.degrees(rows[:, 3]), lw=1, label=label)
        ax_path.set_aspect("equal", adjustable="datalim")
        ax_path.set_xlabel("x (m)")
        ax_path.set_ylabel("y (m)")
        ax_path.set_title("path")
        ax_heading.set_xlabel("t (s)")
        ax_heading.set_ylabel("heading φ (deg)")
        ax_heading.set_title("heading")
        for ax in (ax_path, ax_heading):
            ax.grid(alpha=0.3)
            ax.legend(loc="best")
        fig.tight_layout()
        with atomic_write(path, "wb") as handle:
            fig.savefig(handle, format=plot_format(path), dpi=100)
    finally:
        plt.close(fig)

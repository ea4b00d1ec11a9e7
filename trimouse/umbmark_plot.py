"""``umbmark --plot FILE``: the thesis's Figs. 14/15, the return points of both directions
and their centres of gravity, in the figures' style (:mod:`trimouse.plot_style`): FILE
and the same figure in the other format beside it."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from trimouse.calibration.umbmark import UmbmarkResult
from trimouse.plot_style import label_axes, pyplot, save_figure


def plot_umbmark(result: UmbmarkResult, path: str | Path, *, title: str = "UMBmark") -> list[Path]:
    """Draw ``result``'s return points and centres of gravity; the files written."""
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(6, 6))
    try:
        for direction, marker, colour in (("cw", "o", "tab:blue"), ("ccw", "s", "tab:red")):
            pts = np.array([r.error_mm for r in result.runs if r.direction == direction])
            if pts.size:
                ax.scatter(pts[:, 0], pts[:, 1], marker=marker, color=colour,
                           label=f"{direction} runs")  # fmt: skip
            cg = result.cg_cw if direction == "cw" else result.cg_ccw
            ax.scatter([cg[0]], [cg[1]], marker="X", s=160, color=colour, edgecolor="k",
                       label=f"c.g. {direction}")  # fmt: skip
        ax.axhline(0.0, color="0.6", lw=0.8)
        ax.axvline(0.0, color="0.6", lw=0.8)
        label_axes(ax, "return error x (mm)", "return error y (mm)",
                   f"{title}: E_max = {result.e_max_mm:.1f} mm")  # fmt: skip
        ax.set_aspect("equal", adjustable="datalim")
        ax.legend(loc="best")
        fig.tight_layout()
        return save_figure(fig, path)
    finally:
        plt.close(fig)

"""``tune-gate --plot PREFIX``: the sweep's ROC curve and its pose error against the
false-alarm probability, in the figures' style (:mod:`trimouse.plot_style`), each as PNG
and SVG: ``PREFIX_roc.png``/``.svg`` and ``PREFIX_error.png``/``.svg``."""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path

from trimouse.gate_scores import Score
from trimouse.plot_style import FIGSIZE, figure_paths, label_axes, pyplot, save_figure

KINDS = ("roc", "error")


def plot_files(prefix: str | Path) -> list[Path]:
    """The four files ``plot_sweep`` writes for ``prefix``."""
    return [path for kind in KINDS for path in figure_paths(f"{prefix}_{kind}.png")]


def plot_sweep(prefix: str | Path, rows: Sequence[Score],
               distance: Sequence[tuple[float, Score]], recommended: Score) -> None:  # fmt: skip
    """The ROC curve (detection against false-alarm rate, one point per probability) and
    the ATE and end error against the probability, the distance rule (a point per limit,
    mm) beside both."""
    plt = pyplot()
    fa = [r.false_alarm for r in rows]
    smallest = min((f for f in fa if f > 0), default=1e-6)
    fig, ax = plt.subplots(figsize=FIGSIZE)
    try:
        ax.plot(fa, [100 * r.detection for r in rows], "o-", lw=1, label="parity gate")
        for r in rows:
            ax.annotate(f"{r.pfa:g}", (r.false_alarm, 100 * r.detection), fontsize=7,
                        textcoords="offset points", xytext=(4, -8))  # fmt: skip
        ax.plot([recommended.false_alarm], [100 * recommended.detection], "*", ms=14,
                label=f"recommended ({recommended.pfa:g})")  # fmt: skip
        scored = [(mm, r) for mm, r in distance if not math.isnan(r.detection)]
        if scored:
            ax.plot([r.false_alarm for _, r in scored], [100 * r.detection for _, r in scored],
                    "s--", lw=1, label="thesis's distance rule (labels: mm)")  # fmt: skip
            for mm, r in scored:
                ax.annotate(f"±{mm:g}", (r.false_alarm, 100 * r.detection), fontsize=7,
                            textcoords="offset points", xytext=(4, 4))  # fmt: skip
        # symlog: a setting with no false alarm at all still has a place on the axis
        ax.set_xscale("symlog", linthresh=smallest)
        label_axes(ax, "false-alarm rate (alarms per fault-free moving frame)",
                   "detection rate (% of faulty frames)",
                   "ROC of the parity gate (labels: false-alarm probability)")  # fmt: skip
        ax.legend(loc="lower right")
        fig.tight_layout()
        save_figure(fig, f"{prefix}_roc.png")
    finally:
        plt.close(fig)
    fig, ax = plt.subplots(figsize=FIGSIZE)
    try:
        p = [r.pfa for r in rows]
        ax.plot(p, [r.ate_mm for r in rows], "o-", lw=1, label="ATE (RMS)")
        ax.plot(p, [r.end_error_mm for r in rows], "s-", lw=1, label="end error (mean)")
        for k, (mm, r) in enumerate(distance):
            if not math.isnan(r.ate_mm):
                ax.axhline(r.ate_mm, ls="--", lw=1, color=f"C{2 + k}",
                           label=f"ATE, thesis's rule at ±{mm:g} mm")  # fmt: skip
        ax.axvline(recommended.pfa, ls=":", color="k", label="recommended")
        ax.set_xscale("log")
        label_axes(ax, "false-alarm probability per frame (1)", "position error (mm)",
                   "pose error against the gate's threshold")  # fmt: skip
        ax.legend(loc="best")
        fig.tight_layout()
        save_figure(fig, f"{prefix}_error.png")
    finally:
        plt.close(fig)

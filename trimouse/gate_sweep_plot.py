"""``tune-gate --plot PREFIX``: the sweep's ROC curve and its pose error against the
false-alarm probability, drawn by matplotlib without a display (Agg), each as PNG and SVG:
``PREFIX_roc.png``/``.svg`` and ``PREFIX_error.png``/``.svg``."""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path

from trimouse.estimator.atomic import atomic_write
from trimouse.gate_sweep import Score

FORMATS = ("png", "svg")


def plot_files(prefix: str | Path) -> list[Path]:
    """The four files ``plot_sweep`` writes for ``prefix``."""
    return [Path(f"{prefix}_{kind}.{fmt}") for kind in ("roc", "error") for fmt in FORMATS]


def _save(fig, prefix: str | Path, kind: str) -> None:
    for fmt in FORMATS:
        with atomic_write(f"{prefix}_{kind}.{fmt}", "wb") as handle:
            fig.savefig(handle, format=fmt, dpi=100)


def plot_sweep(prefix: str | Path, rows: Sequence[Score], distance: Score | None,
               recommended: Score) -> None:  # fmt: skip
    """The ROC curve (detection against false-alarm rate, one point per probability) and
    the ATE and end error against the probability, the distance rule beside both."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    plt.rcParams["svg.fonttype"] = "none"  # SVG text as text: searchable, testable
    fa = [r.false_alarm for r in rows]
    smallest = min((f for f in fa if f > 0), default=1e-6)
    fig, ax = plt.subplots(figsize=(6.5, 5))
    try:
        ax.plot(fa, [100 * r.detection for r in rows], "o-", lw=1, label="parity gate")
        for r in rows:
            ax.annotate(f"{r.pfa:g}", (r.false_alarm, 100 * r.detection), fontsize=7,
                        textcoords="offset points", xytext=(4, -8))  # fmt: skip
        ax.plot([recommended.false_alarm], [100 * recommended.detection], "*", ms=14,
                label=f"recommended ({recommended.pfa:g})")  # fmt: skip
        if distance is not None and not math.isnan(distance.detection):
            ax.plot([distance.false_alarm], [100 * distance.detection], "s",
                    label="thesis ±0.5 mm rule")  # fmt: skip
        # symlog: a setting with no false alarm at all still has a place on the axis
        ax.set_xscale("symlog", linthresh=smallest)
        ax.set_xlabel("false-alarm rate (alarms per fault-free moving frame)")
        ax.set_ylabel("detection rate (% of faulty frames)")
        ax.set_title("ROC of the parity gate (labels: false-alarm probability)")
        ax.grid(alpha=0.3)
        ax.legend(loc="lower right")
        fig.tight_layout()
        _save(fig, prefix, "roc")
    finally:
        plt.close(fig)
    fig, ax = plt.subplots(figsize=(6.5, 5))
    try:
        p = [r.pfa for r in rows]
        ax.plot(p, [r.ate_mm for r in rows], "o-", lw=1, label="ATE (RMS)")
        ax.plot(p, [r.end_error_mm for r in rows], "s-", lw=1, label="end error (mean)")
        if distance is not None and not math.isnan(distance.ate_mm):
            ax.axhline(distance.ate_mm, ls="--", color="C2", label="ATE, thesis ±0.5 mm rule")
        ax.axvline(recommended.pfa, ls=":", color="k", label="recommended")
        ax.set_xscale("log")
        ax.set_xlabel("false-alarm probability per frame")
        ax.set_ylabel("position error (mm)")
        ax.set_title("pose error against the gate's threshold")
        ax.grid(alpha=0.3)
        ax.legend(loc="best")
        fig.tight_layout()
        _save(fig, prefix, "error")
    finally:
        plt.close(fig)

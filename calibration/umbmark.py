r"""Borenstein and Feng's UMBmark: systematic odometry error from closed squares.

The robot drives a square (the thesis: 4 m x 4 m) five times clockwise and five times
counter-clockwise and returns to its start. For each run the return-position error is
the dead-reckoned end position minus the true end position, in the start frame,
:math:`\epsilon = (x_{calc} - x_{true},\ y_{calc} - y_{true})` (Borenstein writes
absolute minus calculated; the sign does not change the measure). Per direction the
centre of gravity of the five errors is

.. math:: x_{c.g.} = \tfrac1n\sum \epsilon_x,\quad y_{c.g.} = \tfrac1n\sum \epsilon_y,\quad
          r_{c.g.} = \sqrt{x_{c.g.}^2 + y_{c.g.}^2}

and the benchmark is :math:`E_{max,syst} = \max(r_{c.g.,cw},\ r_{c.g.,ccw})`.
``trimouse.umbmark_plot`` draws the return points of both directions and their centres
of gravity (the thesis's Figs. 14/15).
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class UmbRun:
    name: str
    direction: str  # "cw" or "ccw"
    error_mm: tuple[float, float]  # dead-reckoned end minus true end, start frame
    end_estimate: tuple[float, float, float]  # x_mm, y_mm, phi_rad
    end_truth: tuple[float, float, float]


@dataclass(frozen=True)
class UmbmarkResult:
    runs: tuple[UmbRun, ...]
    cg_cw: tuple[float, float]
    cg_ccw: tuple[float, float]
    r_cg_cw: float
    r_cg_ccw: float
    e_max_mm: float


def return_error(
    end_estimate: Sequence[float], end_truth: Sequence[float] = (0.0, 0.0, 0.0)
) -> tuple[float, float]:
    """Return-position error (mm): estimated end minus true end, both in the start frame."""
    return (
        float(end_estimate[0]) - float(end_truth[0]),
        float(end_estimate[1]) - float(end_truth[1]),
    )


def _cg(errors: Sequence[tuple[float, float]]) -> tuple[float, float]:
    if not errors:
        return (math.nan, math.nan)
    arr = np.asarray(errors, dtype=float)
    return (float(arr[:, 0].mean()), float(arr[:, 1].mean()))


def umbmark(runs: Iterable[UmbRun]) -> UmbmarkResult:
    """Centres of gravity per direction and E_max from the runs (any number per direction)."""
    runs = tuple(runs)
    cw = [r.error_mm for r in runs if r.direction == "cw"]
    ccw = [r.error_mm for r in runs if r.direction == "ccw"]
    if not cw or not ccw:
        raise ValueError("UMBmark needs runs in both directions (cw and ccw)")
    cg_cw, cg_ccw = _cg(cw), _cg(ccw)
    r_cw, r_ccw = math.hypot(*cg_cw), math.hypot(*cg_ccw)
    return UmbmarkResult(runs, cg_cw, cg_ccw, r_cw, r_ccw, max(r_cw, r_ccw))


def umbmark_from_errors(
    cw: Sequence[tuple[float, float]], ccw: Sequence[tuple[float, float]]
) -> UmbmarkResult:
    """Convenience: UMBmark from return errors alone."""
    runs = []
    for direction, errors in (("cw", cw), ("ccw", ccw)):
        for k, e in enumerate(errors, 1):
            err = (float(e[0]), float(e[1]))
            runs.append(UmbRun(f"{direction}{k}", direction, err, (*err, 0.0), (0.0, 0.0, 0.0)))
    return umbmark(runs)


def format_umbmark(result: UmbmarkResult) -> str:
    lines = [f"{'run':<24} {'dir':>4} {'err_x_mm':>10} {'err_y_mm':>10}"]
    for r in result.runs:
        lines.append(f"{r.name:<24} {r.direction:>4} {r.error_mm[0]:10.2f} {r.error_mm[1]:10.2f}")
    lines.append(
        f"centre of gravity cw : x {result.cg_cw[0]:.2f} mm, y {result.cg_cw[1]:.2f} mm, "
        f"r {result.r_cg_cw:.2f} mm"
    )
    lines.append(
        f"centre of gravity ccw: x {result.cg_ccw[0]:.2f} mm, y {result.cg_ccw[1]:.2f} mm, "
        f"r {result.r_cg_ccw:.2f} mm"
    )
    lines.append(f"E_max = {result.e_max_mm:.2f} mm")
    return "\n".join(lines)

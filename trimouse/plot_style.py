"""The one style of every figure the command writes: matplotlib without a display (Agg),
every axis labelled with its unit, each figure written whole as PNG and as SVG side by
side (``path.png`` and ``path.svg``, whichever of the two is named), the SVG's text kept
as text (searchable, and readable by a test).

    plt = pyplot()
    fig, ax = plt.subplots(figsize=FIGSIZE)
    try:
        label_axes(ax, "x (m)", "y (m)")
        ...
        save_figure(fig, "out/paths.png")  # out/paths.png and out/paths.svg
    finally:
        plt.close(fig)
"""

from __future__ import annotations

import re
import weakref
from pathlib import Path
from types import ModuleType

from trimouse.estimator.atomic import atomic_write

FORMATS = ("png", "svg")
FIGSIZE = (6.5, 5.0)  # inches: one panel
DPI = 100
STYLE = {
    "svg.fonttype": "none",  # SVG text as text, not outlines
    "axes.grid": True,
    "grid.alpha": 0.3,
    "axes.titlesize": 11,
    "axes.labelsize": 10,
    "legend.fontsize": 8,
    "lines.linewidth": 1.0,
    "savefig.dpi": DPI,
}
_UNIT = re.compile(r"\(([^()]+)\)\s*$")  # "position error (mm)": the unit in brackets, last
_CATEGORIES_X: weakref.WeakSet = weakref.WeakSet()  # axes whose x axis names things


def pyplot(display: bool = False) -> ModuleType:
    """``matplotlib.pyplot`` with the style set; without a display (Agg) unless ``display``
    (the live plot's window)."""
    import matplotlib

    if not display:
        matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    plt.rcParams.update(STYLE)
    return plt


def unit_of(label: str) -> str | None:
    """The unit a label ends with in brackets (``"t (s)"``: ``"s"``), or None."""
    found = _UNIT.search(label)
    return found.group(1) if found else None


def label_axes(ax: object, xlabel: str, ylabel: str, title: str | None = None, *,
               categories_x: bool = False) -> None:  # fmt: skip
    """Label both axes of ``ax``, each label ending with its unit in brackets (``"%"``,
    ``"mm"``, ``"1"`` for a plain number): a label without one is refused (ValueError).
    ``categories_x``: the x axis names things (runs), no quantity, so it has no unit."""
    for label in (ylabel,) if categories_x else (xlabel, ylabel):
        if unit_of(label) is None:
            raise ValueError(f"axis label {label!r} names no unit, as 'name (unit)'")
    if categories_x:
        _CATEGORIES_X.add(ax)
    ax.set_xlabel(xlabel)  # type: ignore[attr-defined]
    ax.set_ylabel(ylabel)  # type: ignore[attr-defined]
    if title is not None:
        ax.set_title(title)  # type: ignore[attr-defined]


def figure_paths(path: str | Path) -> list[Path]:
    """The PNG and the SVG :func:`save_figure` writes for ``path``: ``path`` itself, as
    SVG when its extension is ``.svg`` and as PNG otherwise, and the other format beside
    it (the same name with the other extension)."""
    path = Path(path)
    if path.suffix.lower() == ".svg":
        return [path.with_suffix(".png"), path]
    return [path, path.with_suffix(".svg")]


def unlabelled_axes(fig: object) -> list[str]:
    """The axes of ``fig`` whose x or y label names no unit (an x axis of named
    categories, labelled so by :func:`label_axes`, needs none), as "axes i: x" or
    "axes i: y"."""
    out = []
    for i, ax in enumerate(fig.axes):  # type: ignore[attr-defined]
        if unit_of(ax.get_xlabel()) is None and ax not in _CATEGORIES_X:
            out.append(f"axes {i}: x")
        if unit_of(ax.get_ylabel()) is None:
            out.append(f"axes {i}: y")
    return out


def save_figure(fig: object, path: str | Path) -> list[Path]:
    """Write ``fig`` as PNG and as SVG (:func:`figure_paths`), each whole or not at all;
    the files written. A figure with an axis whose label names no unit is refused
    (ValueError), nothing written."""
    missing = unlabelled_axes(fig)
    if missing:
        raise ValueError(f"{path}: axes without a unit in their label: {', '.join(missing)}")
    out = figure_paths(path)
    for target, fmt in zip(out, FORMATS, strict=True):
        with atomic_write(target, "wb") as handle:
            fig.savefig(handle, format=fmt, dpi=DPI)  # type: ignore[attr-defined]
    return out

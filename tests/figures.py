"""The check of a figure the command wrote: PNG and SVG, its axes labelled with units."""

from __future__ import annotations

import xml.etree.ElementTree as ET
from pathlib import Path

from trimouse.plot_style import figure_paths, unit_of

PNG = b"\x89PNG\r\n\x1a\n"


def svg_texts(path: Path) -> set[str]:
    """The SVG's text elements (the style keeps text as text)."""
    return {"".join(e.itertext()) for e in ET.parse(path).iter() if e.tag.endswith("text")}


def assert_figure(path: Path, labels: list[str]) -> None:
    """``path``'s figure written as a PNG and an SVG, ``labels`` (each with a unit) on it."""
    png, svg = figure_paths(path)
    assert png.read_bytes()[:8] == PNG, png
    texts = svg_texts(svg)
    for label in labels:
        assert unit_of(label) is not None and label in texts, (svg, label, texts)

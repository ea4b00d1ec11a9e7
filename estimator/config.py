"""Estimator settings: the ``[estimator]`` table of the parameters TOML.

Every key is optional; each field's metadata gives its unit and what it does, and the
loader (:mod:`estimator.params_toml`) accepts exactly these keys, so a typo is an error.
Precedence: command-line flag > parameters file > the defaults below.
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields


def _setting(default: object, unit: str, doc: str) -> object:
    return field(default=default, metadata={"unit": unit, "doc": doc})


@dataclass(frozen=True)
class EstimatorConfig:
    """Settings of the framer, the filter and the gate (see each field's ``doc``)."""

    frame_period_s: float = _setting(
        0.008,
        "s",
        "Length of one estimation frame. At least the slowest mouse's report interval "
        "(8 ms for 125 Hz mice, the xHCI default), so every frame holds a report of each "
        "moving mouse.",
    )
    report_interval_s: float = _setting(
        0.0,
        "s",
        "Report interval of the mice when known (e.g. 0.001 for 1 kHz mice); 0 measures "
        "it per mouse online from the smallest typical gap between reports.",
    )


def describe_settings() -> list[tuple[str, object, str, str]]:
    """(name, default, unit, doc) of every setting, for the README and ``--help``."""
    return [
        (f.name, f.default, f.metadata.get("unit", ""), f.metadata.get("doc", ""))
        for f in fields(EstimatorConfig)
    ]

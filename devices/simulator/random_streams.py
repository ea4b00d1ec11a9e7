"""The simulator's random number streams: one independent generator per purpose, all from
the run's seed, so switching one model on moves no other."""

from __future__ import annotations

import numpy as np

STREAMS = ("scenario", "robot", "phase", "jitter", "height", "noise", "random", "faults",
           "lead")


def streams(seed: int) -> dict[str, np.random.Generator]:
    """Independent generators per purpose (:data:`STREAMS`), seeded from ``seed``."""
    children = np.random.SeedSequence(seed).spawn(len(STREAMS))
    return {name: np.random.default_rng(c) for name, c in zip(STREAMS, children, strict=True)}

"""Hook for ``trimouse simulate calibration`` (trimouse/cmd_simulate.py looks for this).

Delegates to :func:`calibration.simulated.write_calibration_set`.
"""

from __future__ import annotations

from pathlib import Path

from trimouse.calibration.simulated import write_calibration_set


def simulate_calibration(out_dir: str | Path, config: object, seed: int) -> str:
    """Write a simulated calibration set; ``config`` is the simulate command's SimConfig
    (its surface name and nominal parameters are used). Returns a one-line summary."""
    surface = getattr(getattr(config, "surface", None), "name", "flat") or "flat"
    nominal = getattr(config, "nominal", None)
    result = write_calibration_set(out_dir, seed, surface, nominal_params=nominal)
    return (
        f"calibration set (seed {seed}, surface {surface}) -> {result.manifest}; "
        f"hidden truth in {result.out_dir / 'truth_params.toml'}"
    )

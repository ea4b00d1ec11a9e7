"""A small calibration set made from the exact count model (not the simulator, for speed):
three 1000 mm translations along the sensors' x axes and a 5-turn rotation, reports of
three 125 Hz mice, and its manifest. Enough for both calibrators in well under a second."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
from trimouse.estimator import kinematics
from trimouse.estimator.params import RobotParams, nominal
from trimouse.estimator.params_toml import save_params

REPORT_S = 0.008

RUNS = (  # file, kind, direction of travel (deg; None: the rotation), truth
    ("trans_1.csv", "translation", 0.0, "distance_mm = 1000.0\ndirection_deg = 0.0"),
    ("trans_2.csv", "translation", 120.0, "distance_mm = 1000.0\ndirection_deg = 120.0"),
    ("trans_3.csv", "translation", -120.0, "distance_mm = 1000.0\ndirection_deg = -120.0"),
    ("rotation.csv", "rotation", None, "angle_deg = 1800.0"),
)


def _reports(params: RobotParams, twist: np.ndarray, seconds: float) -> str:
    geometry = kinematics.Geometry.from_params(params)
    per_report = kinematics.predicted_counts(geometry, twist, REPORT_S)
    rows = ["t,sensor,dx,dy"]
    steps = int(round(seconds / REPORT_S))
    done = np.zeros(6)
    for k in range(1, steps + 1):
        whole = np.round(per_report * k)
        delta = (whole - done).astype(int)
        done = whole
        for i in range(3):
            t = k * REPORT_S + 0.001 * i
            rows.append(f"{t:.6f},{i + 1},{delta[2 * i]},{delta[2 * i + 1]}")
    return "\n".join(rows) + "\n"


def write_calibration_set(out: Path, speed_mm_s: float = 500.0) -> Path:
    """The set in ``out``; returns the manifest's path."""
    out.mkdir(parents=True, exist_ok=True)
    params = nominal(60.0, 400.0)
    save_params(out / "nominal.toml", params)
    lines = ['params = "nominal.toml"', ""]
    for name, kind, direction, truth in RUNS:
        if direction is None:
            twist, seconds = np.array([0.0, 0.0, 2.0 * math.pi]), 5.0
        else:
            a = math.radians(direction)
            twist = np.array([speed_mm_s * math.cos(a), speed_mm_s * math.sin(a), 0.0])
            seconds = 1000.0 / speed_mm_s
        (out / name).write_text(_reports(params, twist, seconds))
        lines += ["[[run]]", f'file = "{name}"', f'kind = "{kind}"', truth, ""]
    manifest = out / "manifest.toml"
    manifest.write_text("\n".join(lines))
    return manifest

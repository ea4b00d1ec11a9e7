"""TUM trajectories (docs/formats.md section 4): ``timestamp tx ty tz qx qy qz qw``.

Metres in the file (the format's convention, readable by evo unchanged), z = 0, the
heading as a unit quaternion about z. In memory: mm and radians, like the rest of
trimouse. An optional covariance sidecar is not part of TUM; see ``write_tum``.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Iterator
from pathlib import Path

import numpy as np
from trimouse.estimator.atomic import atomic_write
from trimouse.estimator.errors import InputError, open_input
from trimouse.estimator.records import PoseSample

MM_PER_M = 1000.0


class NonFiniteOutput(ValueError):
    """A pose (or its covariance) that is NaN or infinite reached a writer: refused, so
    that no file ever holds one (the writer's file is then discarded whole)."""

    def __init__(self, t_s: float, what: str) -> None:
        self.t_s = t_s
        super().__init__(f"{what} at t = {t_s!r} s is not finite")


def tum_line(sample: PoseSample) -> str:
    if not all(math.isfinite(v) for v in (sample.t_s, sample.x_mm, sample.y_mm, sample.phi_rad)):
        raise NonFiniteOutput(sample.t_s, "the pose")
    half = 0.5 * sample.phi_rad
    return (
        f"{sample.t_s:.9f} {sample.x_mm / MM_PER_M:.9f} {sample.y_mm / MM_PER_M:.9f} 0 "
        f"0 0 {math.sin(half):.12f} {math.cos(half):.12f}\n"
    )


def write_tum(path: str | Path, samples: Iterable[PoseSample], *, comment: str = "") -> int:
    """Write poses atomically; returns the number of rows."""
    rows = 0
    with atomic_write(path) as handle:
        for line in comment.splitlines():
            handle.write(f"# {line}\n")
        for sample in samples:
            handle.write(tum_line(sample))
            rows += 1
    return rows


def read_tum(path: str | Path) -> np.ndarray:
    """Read a TUM file: array (N, 4) of (t_s, x_mm, y_mm, phi_rad).

    The heading is unwrapped along the file (continuous, so turns add up), from the
    quaternion's rotation about z.
    """
    path = Path(path)
    rows = []
    with open_input(path, "r", encoding="utf-8") as handle:
        for number, line in enumerate(handle, start=1):
            text = line.strip()
            if not text or text.startswith("#"):
                continue
            cells = text.split()
            if len(cells) != 8:
                raise InputError(path, f"expected 8 columns, got {len(cells)}", line=number)
            try:
                t, tx, ty, _tz, qx, qy, qz, qw = (float(c) for c in cells)
            except ValueError:
                raise InputError(path, "not a number", line=number) from None
            if not all(math.isfinite(v) for v in (t, tx, ty, qz, qw)):
                raise InputError(path, "not finite", line=number)
            norm = math.sqrt(qx * qx + qy * qy + qz * qz + qw * qw)
            if not 0.99 < norm < 1.01:
                raise InputError(path, f"quaternion not unit (norm {norm:.4f})", line=number)
            rows.append((t, tx * MM_PER_M, ty * MM_PER_M, 2.0 * math.atan2(qz, qw)))
    out = np.array(rows, dtype=float).reshape(-1, 4)
    if len(out):
        out[:, 3] = np.unwrap(out[:, 3])
    return out


_ROWS_PER_FORMAT = 4096  # rows formatted by one %-operation (one C call, not one per value)
_TUM_ROW = "%.9f %.9f %.9f 0 0 0 %.12f %.12f\n"  # tum_line's formats, to the character


def tum_rows(t_s: np.ndarray, pose: np.ndarray) -> Iterator[str]:
    """:func:`tum_line` for rows of times ``t_s`` (N,) and poses ``pose`` (N, 3) (x_mm,
    y_mm, phi_rad), as text blocks of many rows each."""
    half = 0.5 * pose[:, 2]
    table = np.column_stack(
        [t_s, pose[:, 0] / MM_PER_M, pose[:, 1] / MM_PER_M, np.sin(half), np.cos(half)]
    )
    finite = np.isfinite(table).all(axis=1)
    if not finite.all():
        raise NonFiniteOutput(float(t_s[np.argmin(finite)]), "the pose")
    for start in range(0, len(table), _ROWS_PER_FORMAT):
        block = table[start : start + _ROWS_PER_FORMAT]
        yield (_TUM_ROW * len(block)) % tuple(block.ravel().tolist())

"""The calibration manifest TOML (docs/formats.md section 3): which runs, with what truth.

::

    params = "nominal.toml"         # starting guess, relative to this file

    [[run]]
    file = "trans_s1_a.csv"         # reports CSV or a native recording, relative to this file
    kind = "translation"
    distance_mm = 1000.0
    direction_deg = 0.0             # nominal direction of travel in the body frame

    [[run]]
    file = "rotation.csv"
    kind = "rotation"
    angle_deg = 1800.0              # signed total rotation about the reference point

    [[run]]
    file = "square.csv"
    kind = "pose"
    end_pose = [0.0, 0.0, 360.0]    # x_mm, y_mm, phi_deg of the end in the start body frame

Compatible extensions (all optional): per run ``name`` (a label for reports) and the
uncertainty of the run's ground truth, used by the least-squares calibrator as the
standard deviation of the known quantity: ``distance_std_mm`` (default 0.5),
``direction_std_deg`` (default 0.05) and ``heading_std_deg`` (default 0.1: a straight run
ends with the heading it started with) for translations; ``angle_std_deg`` (default 0.5)
and ``center_std_mm`` (default 0.5: how far the reference point drifts over the run, in
the body frame) for rotations;
``end_pose_std = [x_mm, y_mm, phi_deg]`` (default [2, 2, 0.5]) for poses.

Refused with :class:`estimator.errors.InputError` naming file, line and field: a missing
run file or parameters file, an unknown kind, a missing distance/angle/end pose, a value
of the wrong type, unknown keys, and keys in other units (``distance_m``, ``angle_rad``:
the manifest is in mm and degrees).
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

from trimouse.devices.report_files import open_reports
from trimouse.estimator.errors import InputError, parse_toml, quoted, read_text
from trimouse.estimator.params import RobotParams
from trimouse.estimator.params_toml import load_params
from trimouse.estimator.records import SourceItem

KINDS = ("translation", "rotation", "pose")
_COMMON = {"file", "kind", "name"}
_KIND_KEYS: dict[str, dict[str, bool]] = {  # key -> required
    "translation": {
        "distance_mm": True,
        "direction_deg": True,
        "distance_std_mm": False,
        "direction_std_deg": False,
        "heading_std_deg": False,
    },
    "rotation": {"angle_deg": True, "angle_std_deg": False, "center_std_mm": False},
    "pose": {"end_pose": True, "end_pose_std": False},
}
_DEFAULT_STD = {
    "distance_std_mm": 0.5,
    "direction_std_deg": 0.05,
    "heading_std_deg": 0.1,
    "angle_std_deg": 0.5,
    "center_std_mm": 0.5,
}
_DEFAULT_END_POSE_STD = (2.0, 2.0, 0.5)
_UNIT_HINTS = {  # keys a user may write in the wrong unit -> the right key
    "distance": "distance_mm",
    "distance_m": "distance_mm",
    "distance_cm": "distance_mm",
    "distance_in": "distance_mm",
    "direction": "direction_deg",
    "direction_rad": "direction_deg",
    "angle": "angle_deg",
    "angle_rad": "angle_deg",
    "angle_turns": "angle_deg",
    "end_pose_m": "end_pose",
    "end_pose_rad": "end_pose",
}
_TOP_KEYS = {"params", "run"}
# Physical ranges (low, high, unit): a run of at most a kilometre and a hundred turns; a
# direction within one turn either way; an uncertainty positive and at most the range.
MAX_DISTANCE_MM = 1e6
MAX_ANGLE_DEG = 36000.0
_RANGES: dict[str, tuple[float, float, str]] = {
    "distance_mm": (0.0, MAX_DISTANCE_MM, "mm"),
    "direction_deg": (-360.0, 360.0, "deg"),
    "angle_deg": (-MAX_ANGLE_DEG, MAX_ANGLE_DEG, "deg"),
    "distance_std_mm": (0.0, MAX_DISTANCE_MM, "mm"),
    "direction_std_deg": (0.0, 360.0, "deg"),
    "heading_std_deg": (0.0, 360.0, "deg"),
    "angle_std_deg": (0.0, MAX_ANGLE_DEG, "deg"),
    "center_std_mm": (0.0, MAX_DISTANCE_MM, "mm"),
}
# end_pose and end_pose_std: x_mm, y_mm, phi_deg
_POSE_RANGES = ((MAX_DISTANCE_MM, "mm"), (MAX_DISTANCE_MM, "mm"), (MAX_ANGLE_DEG, "deg"))


def _in_range(value: float, low: float, high: float, unit: str, path: Path, line: int | None,
              name: str) -> float:  # fmt: skip
    if not low <= value <= high:
        raise InputError(
            path, f"{value!r} is outside its range {low:g}..{high:g} {unit}", line=line,
            field=name,
        )  # fmt: skip
    return value


@dataclass(frozen=True)
class Run:
    """One calibration run and its ground truth (mm, degrees as in the file)."""

    index: int  # 1-based position in the manifest
    file: Path
    kind: str
    name: str
    line: int | None = None
    distance_mm: float | None = None
    direction_deg: float | None = None
    angle_deg: float | None = None
    end_pose: tuple[float, float, float] | None = None
    std: dict[str, object] = field(default_factory=dict)

    def known_end_pose(self) -> tuple[float, float, float]:
        """The end pose (x_mm, y_mm, phi_deg) in the start body frame that the run implies.

        A translation ends at distance along its direction with the heading unchanged; a
        rotation about the reference point ends where it started, turned by its angle.
        """
        if self.kind == "translation":
            a = math.radians(self.direction_deg or 0.0)
            d = self.distance_mm or 0.0
            return (d * math.cos(a), d * math.sin(a), 0.0)
        if self.kind == "rotation":
            return (0.0, 0.0, float(self.angle_deg or 0.0))
        assert self.end_pose is not None
        return self.end_pose

    def std_value(self, key: str) -> float:
        value = self.std.get(key, _DEFAULT_STD.get(key))
        return float(value)  # type: ignore[arg-type]

    def end_pose_std(self) -> tuple[float, float, float]:
        value = self.std.get("end_pose_std", _DEFAULT_END_POSE_STD)
        return tuple(float(v) for v in value)  # type: ignore[return-value, union-attr]


@dataclass(frozen=True)
class Manifest:
    path: Path
    params_path: Path
    params: RobotParams
    runs: tuple[Run, ...]


class _Lines:
    """Line numbers of ``[[run]]`` tables and their keys (tomllib gives none)."""

    def __init__(self, text: str) -> None:
        self.lines = text.splitlines()
        self.run_lines = [n for n, raw in enumerate(self.lines, 1) if raw.strip() == "[[run]]"]

    def top(self, key: str) -> int | None:
        for n, raw in enumerate(self.lines, 1):
            if self.run_lines and n >= self.run_lines[0]:
                break
            if raw.strip().startswith(key):
                return n
        return None

    def run_key(self, index: int, key: str | None = None) -> int | None:
        if index >= len(self.run_lines):
            return None
        start = self.run_lines[index]
        if key is None:
            return start
        end = self.run_lines[index + 1] if index + 1 < len(self.run_lines) else len(self.lines) + 1
        for n in range(start, end):
            stripped = self.lines[n - 1].strip()
            if stripped.startswith(key) and stripped[len(key) :].lstrip().startswith("="):
                return n
        return start


def _number(value: object, path: Path, line: int | None, name: str) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float):
        hint = " (write the number alone, in the key's unit)" if isinstance(value, str) else ""
        raise InputError(
            path, f"expected a number, got {quoted(value)}{hint}", line=line, field=name
        )
    number = float(value)
    if not math.isfinite(number):
        raise InputError(path, f"must be finite, got {quoted(value)}", line=line, field=name)
    return number


def _positive(value: float, path: Path, line: int | None, name: str) -> float:
    if value <= 0.0:
        raise InputError(path, f"must be positive, got {value}", line=line, field=name)
    return value


def _triple(value: object, path: Path, line: int | None, name: str) -> tuple[float, float, float]:
    if not isinstance(value, list) or len(value) != 3:
        raise InputError(
            path, f"expected [x_mm, y_mm, phi_deg], got {quoted(value)}", line=line, field=name
        )
    return tuple(_number(v, path, line, name) for v in value)  # type: ignore[return-value]


def _parse_run(table: object, index: int, path: Path, where: _Lines) -> Run:
    label = f"run[{index + 1}]"
    line0 = where.run_key(index)
    kind = _run_kind(table, index, path, where)
    assert isinstance(table, dict)
    allowed = _KIND_KEYS[kind]
    _refuse_foreign_keys(table, kind, index, path, where)
    for key, required in allowed.items():
        if required and key not in table:
            raise InputError(path, "missing", line=line0, field=f"{label}.{key}")
    file_value, file = _run_file(table, index, path, where)
    name = table.get("name", Path(file_value).stem)
    if not isinstance(name, str):
        raise InputError(
            path, "expected a string", line=where.run_key(index, "name"), field=f"{label}.name"
        )
    values, std = _truth(table, allowed, index, path, where)
    return Run(
        index=index + 1,
        file=file,
        kind=kind,
        name=name,
        line=line0,
        std=std,
        **values,  # type: ignore[arg-type]
    )


def _run_kind(table: object, index: int, path: Path, where: _Lines) -> str:
    """The run's kind, the table checked to be one."""
    label = f"run[{index + 1}]"
    line0 = where.run_key(index)
    if not isinstance(table, dict):
        raise InputError(path, "expected a table", line=line0, field=label)
    kind = table.get("kind")
    if kind is None:
        raise InputError(path, "missing", line=line0, field=f"{label}.kind")
    if kind not in KINDS:
        raise InputError(
            path,
            f"unknown kind {quoted(kind)} (expected one of {', '.join(KINDS)})",
            line=where.run_key(index, "kind"),
            field=f"{label}.kind",
        )
    return kind


def _refuse_foreign_keys(table: dict, kind: str, index: int, path: Path, where: _Lines) -> None:
    """Refuse a key that is not one of the kind's, naming the right unit where it is one."""
    label = f"run[{index + 1}]"
    allowed = _KIND_KEYS[kind]
    for key in table:
        if key in _COMMON or key in allowed:
            continue
        line = where.run_key(index, key)
        if key in _UNIT_HINTS:
            raise InputError(
                path,
                f"wrong units: the manifest uses {_UNIT_HINTS[key]} (mm, degrees)",
                line=line,
                field=f"{label}.{key}",
            )
        other = [k for k, keys in _KIND_KEYS.items() if key in keys]
        reason = f"not a key of a {kind} run" if other else "unknown key"
        raise InputError(path, reason, line=line, field=f"{label}.{key}")


def _run_file(table: dict, index: int, path: Path, where: _Lines) -> tuple[str, Path]:
    """The run file as written and resolved against the manifest's folder; it must exist."""
    label = f"run[{index + 1}]"
    file_value = table.get("file")
    if file_value is None:
        raise InputError(path, "missing", line=where.run_key(index), field=f"{label}.file")
    if not isinstance(file_value, str) or not file_value:
        raise InputError(
            path, "expected a file name", line=where.run_key(index, "file"), field=f"{label}.file"
        )
    file = (path.parent / file_value).resolve()
    if not file.is_file():
        raise InputError(
            path,
            f"no such run file: {file_value}",
            line=where.run_key(index, "file"),
            field=f"{label}.file",
        )
    return file_value, file


def _truth(
    table: dict, allowed: dict[str, bool], index: int, path: Path, where: _Lines
) -> tuple[dict[str, object], dict[str, object]]:
    """The run's known quantities and their stds, each checked against its range."""
    label = f"run[{index + 1}]"
    values: dict[str, object] = {}
    std: dict[str, object] = {}
    for key in allowed:
        if key not in table:
            continue
        line = where.run_key(index, key)
        fname = f"{label}.{key}"
        if key in ("end_pose", "end_pose_std"):
            triple = _pose(table[key], key == "end_pose_std", path, line, fname)
            (std if key == "end_pose_std" else values)[key] = triple
            continue
        number = _number(table[key], path, line, fname)
        if key.endswith("_std_mm") or key.endswith("_std_deg"):
            std[key] = _positive(number, path, line, fname)
        elif key == "distance_mm":
            values[key] = _positive(number, path, line, fname)
        elif key == "angle_deg":
            if number == 0.0:
                raise InputError(path, "must not be zero", line=line, field=fname)
            values[key] = number
        else:
            values[key] = number
        _in_range(number, *_RANGES[key], path, line, fname)
    return values, std


def _pose(value: object, is_std: bool, path: Path, line: int | None,
          name: str) -> tuple[float, float, float]:  # fmt: skip
    """An end pose or its std: three numbers in their ranges (a std positive)."""
    triple = _triple(value, path, line, name)
    for v, (high, unit) in zip(triple, _POSE_RANGES, strict=True):
        _in_range(v, -high, high, unit, path, line, name)
    if is_std:
        for v in triple:
            _positive(v, path, line, name)
    return triple


def parse_manifest(text: str, path: str | Path) -> Manifest:
    """Parse a manifest text located at ``path`` (files are relative to its directory)."""
    path = Path(path)
    data = parse_toml(text, path)
    where = _Lines(text)
    for key in data:
        if key not in _TOP_KEYS:
            raise InputError(path, "unknown key", line=where.top(key), field=key)
    params_value = data.get("params")
    if params_value is None:
        raise InputError(path, "missing (the starting parameters file)", line=1, field="params")
    if not isinstance(params_value, str) or not params_value:
        raise InputError(path, "expected a file name", line=where.top("params"), field="params")
    params_path = (path.parent / params_value).resolve()
    if not params_path.is_file():
        raise InputError(
            path,
            f"no such parameters file: {params_value}",
            line=where.top("params"),
            field="params",
        )
    runs_value = data.get("run", [])
    if not isinstance(runs_value, list) or not runs_value:
        raise InputError(path, "no [[run]] tables", line=None, field="run")
    runs = tuple(_parse_run(table, i, path, where) for i, table in enumerate(runs_value))
    params = load_params(params_path)
    return Manifest(path=path, params_path=params_path, params=params, runs=runs)


def load_manifest(path: str | Path) -> Manifest:
    """Read and validate a manifest; every file it names must exist."""
    return parse_manifest(read_text(path), Path(path))


def iter_reports(file: Path) -> Iterator[SourceItem]:
    """Items of a reports file (a native recording or a reports CSV, told by content)."""
    with open_reports(file) as source:
        yield from source

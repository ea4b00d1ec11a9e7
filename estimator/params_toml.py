"""The parameters TOML (docs/formats.md section 2): load, validate, save.

Validation refuses, naming the file and key: unknown keys (a typo must not pass
silently), a count of ``[[sensor]]`` tables other than three, non-positive or non-finite
resolutions, NaN or infinite values, wrong types. Angles are degrees in the file and
radians in :class:`estimator.params.SensorParams`. Uncertainties may stand beside values
as ``<key>_std``.
"""

from __future__ import annotations

import math
from dataclasses import fields
from pathlib import Path

from trimouse.estimator.atomic import atomic_write
from trimouse.estimator.config import EstimatorConfig, setting_error
from trimouse.estimator.errors import InputError, parse_toml, quoted, read_text
from trimouse.estimator.geometry_check import geometry_problem
from trimouse.estimator.params import RobotParams, SensorParams
from trimouse.estimator.records import N_SENSORS

_SENSOR_FLOATS = ("x_mm", "y_mm", "orientation_deg", "res_x_mm", "res_y_mm")
_SENSOR_KEYS = frozenset(
    _SENSOR_FLOATS + tuple(f"{k}_std" for k in _SENSOR_FLOATS) + ("flip_y", "device")
)
_REQUIRED = frozenset(_SENSOR_FLOATS)
# Physical ranges [low, high] of each sensor value (and of its *_std, from 0 to high): a
# robot within 5 m of its reference point, an angle within one turn either way, a
# resolution from 254,000 CPI to 2.5 CPI.
SENSOR_RANGES: dict[str, tuple[float, float, str]] = {
    "x_mm": (-5000.0, 5000.0, "mm"),
    "y_mm": (-5000.0, 5000.0, "mm"),
    "orientation_deg": (-360.0, 360.0, "deg"),
    "res_x_mm": (1e-4, 10.0, "mm/count"),
    "res_y_mm": (1e-4, 10.0, "mm/count"),
}
_ROBOT_KEYS = frozenset({"name"})
_TOP_KEYS = frozenset({"robot", "sensor", "estimator"})


def _line_of(text: str, needle: str, start_line: int = 1) -> int | None:
    """Best-effort line number of the first line at or after start_line defining ``needle``."""
    for number, line in enumerate(text.splitlines(), start=1):
        if number >= start_line and line.strip().startswith(needle):
            return number
    return None


class _Locator:
    """Finds line numbers for keys in a TOML text (tomllib gives none)."""

    def __init__(self, text: str) -> None:
        self.text = text
        self.sensor_lines = [
            n for n, line in enumerate(text.splitlines(), 1) if line.strip() == "[[sensor]]"
        ]
        self.estimator_line = _line_of(text, "[estimator]")
        self.robot_line = _line_of(text, "[robot]")

    def sensor_key(self, index: int, key: str) -> int | None:
        if index < len(self.sensor_lines):
            found = _line_of(self.text, key, self.sensor_lines[index])
            return found if found is not None else self.sensor_lines[index]
        return None

    def table_key(self, table_line: int | None, key: str) -> int | None:
        if table_line is None:
            return _line_of(self.text, key)
        return _line_of(self.text, key, table_line) or table_line


def _finite_float(value: object, path: Path, line: int | None, key: str) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise InputError(path, f"expected a number, got {quoted(value)}", line=line, field=key)
    number = float(value)
    if not math.isfinite(number):
        raise InputError(path, f"must be finite, got {quoted(value)}", line=line, field=key)
    return number


def _sensor_error(path: Path, where: _Locator, index: int, key: str, reason: str,
                  at: str | None = None) -> InputError:
    """The error of sensor ``index``'s ``key``, on the line of ``at`` (default ``key``)."""
    line = where.sensor_key(index, key if at is None else at)
    return InputError(path, reason, line=line, field=f"sensor[{index + 1}].{key}")


def _parse_sensor(table: dict, index: int, path: Path, where: _Locator) -> SensorParams:
    for key in table:
        if key not in _SENSOR_KEYS:
            raise _sensor_error(path, where, index, key, "unknown key")
    for key in sorted(_REQUIRED - table.keys()):
        raise _sensor_error(path, where, index, key, "missing", at="[[sensor]]")
    values = _sensor_numbers(table, index, path, where)
    flip_y = table.get("flip_y", True)
    if not isinstance(flip_y, bool):
        raise _sensor_error(path, where, index, "flip_y", "expected true or false")
    device = table.get("device")
    if device is not None and not isinstance(device, str):
        raise _sensor_error(path, where, index, "device", "expected a string")
    orientation_std = values.get("orientation_deg_std")
    return SensorParams(
        x_mm=values["x_mm"],
        y_mm=values["y_mm"],
        orientation_rad=math.radians(values["orientation_deg"]),
        res_x_mm=values["res_x_mm"],
        res_y_mm=values["res_y_mm"],
        flip_y=flip_y,
        device=device,
        x_mm_std=values.get("x_mm_std"),
        y_mm_std=values.get("y_mm_std"),
        orientation_rad_std=None if orientation_std is None else math.radians(orientation_std),
        res_x_mm_std=values.get("res_x_mm_std"),
        res_y_mm_std=values.get("res_y_mm_std"),
    )


def _sensor_numbers(table: dict, index: int, path: Path, where: _Locator) -> dict[str, float]:
    """A sensor's numbers and their ``*_std``, each finite and within its range."""
    name = f"sensor[{index + 1}]"
    values: dict[str, float] = {}
    for key in _SENSOR_FLOATS:
        values[key] = _finite_float(table[key], path, where.sensor_key(index, key), f"{name}.{key}")
        std_key = f"{key}_std"
        if std_key in table:
            std = _finite_float(
                table[std_key], path, where.sensor_key(index, std_key), f"{name}.{std_key}"
            )
            if std < 0.0:
                raise _sensor_error(path, where, index, std_key, "must not be negative")
            values[std_key] = std
    for key in ("res_x_mm", "res_y_mm"):
        if values[key] <= 0.0:
            raise _sensor_error(
                path, where, index, key, f"resolution must be positive, got {values[key]}"
            )
    for key, (low, high, unit) in SENSOR_RANGES.items():
        for checked, bottom in ((key, low), (f"{key}_std", 0.0)):
            value = values.get(checked)
            if value is not None and not bottom <= value <= high:
                raise _sensor_error(
                    path, where, index, checked,
                    f"{value!r} is outside its range {bottom:g}..{high:g} {unit}",
                )
    return values


# Keys old parameter files may still carry, and what replaces each (the error says so).
_REPLACED_KEYS = {
    "accel_psd_mm2_s3": "replaced by max_accel_mm_s2, the robot's acceleration limit",
    "angular_accel_psd_rad2_s3": "replaced by max_angular_accel_rad_s2",
    "scale_noise_rms": "replaced by scale_ripple_rms and scale_ripple_length_mm",
    "asynchrony_gain": "replaced by poll_interpolation_gain (a per-edge error, see README)",
    "distance_noise_count2_per_count": (
        "replaced by distance_noise_mm_per_sqrt_m = sqrt(value * res_mm * 1000)"
    ),
}


def _parse_estimator(table: dict, path: Path, where: _Locator) -> EstimatorConfig:
    known = {f.name: f for f in fields(EstimatorConfig)}
    values: dict[str, object] = {}
    for key, value in table.items():
        line = where.table_key(where.estimator_line, key)
        if key in _REPLACED_KEYS:
            raise InputError(path, _REPLACED_KEYS[key], line=line, field=f"estimator.{key}")
        if key not in known:
            raise InputError(path, "unknown key", line=line, field=f"estimator.{key}")
        default = known[key].default
        if isinstance(default, int | float) and not isinstance(default, bool):
            reason = setting_error(key, value)
            if reason is not None:
                raise InputError(path, reason, line=line, field=f"estimator.{key}")
            values[key] = float(value) if isinstance(default, float) else value
        elif isinstance(default, bool):
            if not isinstance(value, bool):
                raise InputError(
                    path, "expected true or false", line=line, field=f"estimator.{key}"
                )
            values[key] = value
        elif isinstance(default, str):
            if not isinstance(value, str):
                raise InputError(path, "expected a string", line=line, field=f"estimator.{key}")
            values[key] = value
        else:
            values[key] = value
    try:
        return EstimatorConfig(**values)
    except (TypeError, ValueError) as err:
        raise InputError(path, str(err), line=where.estimator_line, field="estimator") from None


def parse_params(text: str, path: str | Path = "<string>") -> RobotParams:
    """Parse a parameters TOML text; raises :class:`InputError` naming file, line and key."""
    path = Path(path)
    data = parse_toml(text, path)
    where = _Locator(text)
    for key in data:
        if key not in _TOP_KEYS:
            raise InputError(
                path,
                "unknown key",
                line=_line_of(text, key) or _line_of(text, f"[{key}"),
                field=key,
            )
    robot = data.get("robot", {})
    if not isinstance(robot, dict):
        raise InputError(path, "expected a table", line=where.robot_line, field="robot")
    for key in robot:
        if key not in _ROBOT_KEYS:
            raise InputError(
                path,
                "unknown key",
                line=where.table_key(where.robot_line, key),
                field=f"robot.{key}",
            )
    name = robot.get("name", "")
    if not isinstance(name, str):
        raise InputError(
            path,
            "expected a string",
            line=where.table_key(where.robot_line, "name"),
            field="robot.name",
        )
    sensors = data.get("sensor", [])
    if not isinstance(sensors, list) or len(sensors) != N_SENSORS:
        count = len(sensors) if isinstance(sensors, list) else 0
        line = where.sensor_lines[N_SENSORS] if count > N_SENSORS else None
        raise InputError(
            path, f"expected exactly 3 [[sensor]] tables, found {count}", line=line, field="sensor"
        )
    parsed = tuple(_parse_sensor(table, i, path, where) for i, table in enumerate(sensors))
    estimator_table = data.get("estimator", {})
    if not isinstance(estimator_table, dict):
        raise InputError(path, "expected a table", line=where.estimator_line, field="estimator")
    estimator = _parse_estimator(estimator_table, path, where)
    params = RobotParams(sensors=parsed, estimator=estimator, name=name)  # type: ignore[arg-type]
    problem = geometry_problem(params)
    if problem is not None:
        sensor, reason = problem
        lines = where.sensor_lines
        line = lines[(sensor or 1) - 1] if len(lines) == N_SENSORS else None
        field = f"sensor[{sensor}]" if sensor is not None else "sensor"
        raise InputError(path, f"degenerate geometry: {reason}", line=line, field=field)
    return params


def load_params(path: str | Path) -> RobotParams:
    """Read and validate a parameters TOML file."""
    return parse_params(read_text(path), Path(path))


def _toml_value(value: object) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return repr(value)  # shortest exact round trip
    if isinstance(value, int):
        return str(value)
    if isinstance(value, str):
        return _toml_string(value)
    if isinstance(value, tuple | list):
        return "[" + ", ".join(_toml_value(v) for v in value) + "]"
    raise TypeError(f"cannot write {value!r} to TOML")


_LINE_BREAKS = "\x85\u2028\u2029"  # lines to Python's splitlines, not to TOML


def _toml_string(text: str) -> str:
    """A TOML basic string of ``text``: backslash, quote and every control character
    escaped, so that any name reads back as it was."""
    out = []
    for char in text:
        if char in ('"', "\\"):
            out.append("\\" + char)
        elif ord(char) < 32 or ord(char) == 127 or char in _LINE_BREAKS:
            out.append(f"\\u{ord(char):04x}")
        else:
            out.append(char)
    return '"' + "".join(out) + '"'


def _comment_lines(comment: str) -> list[str]:
    """``comment`` as TOML comment lines: one per line, control characters (which a TOML
    comment may not hold) shown as '?'."""
    return [
        "# " + "".join("?" if (ord(c) < 32 and c != "\t") or ord(c) == 127 else c for c in line)
        for line in comment.splitlines()
    ]


def _degrees(angle_rad: float | None) -> float | None:
    return None if angle_rad is None else math.degrees(angle_rad)


def params_to_toml(params: RobotParams, *, comment: str = "") -> str:
    """The TOML text of ``params``; parse_params(params_to_toml(p)) == p (angles via degrees)."""
    lines: list[str] = []
    if comment:
        lines.extend(_comment_lines(comment))
    lines.append("[robot]")
    lines.append(f"name = {_toml_value(params.name)}")
    for s in params.sensors:
        lines.append("")
        lines.append("[[sensor]]")
        for key, value, std in (
            ("x_mm", s.x_mm, s.x_mm_std),
            ("y_mm", s.y_mm, s.y_mm_std),
            ("orientation_deg", math.degrees(s.orientation_rad), _degrees(s.orientation_rad_std)),
            ("res_x_mm", s.res_x_mm, s.res_x_mm_std),
            ("res_y_mm", s.res_y_mm, s.res_y_mm_std),
        ):
            lines.append(f"{key} = {_toml_value(float(value))}")
            if std is not None:
                lines.append(f"{key}_std = {_toml_value(float(std))}")
        lines.append(f"flip_y = {_toml_value(s.flip_y)}")
        if s.device is not None:
            lines.append(f"device = {_toml_value(s.device)}")
    defaults = EstimatorConfig()
    changed = [
        (f.name, getattr(params.estimator, f.name))
        for f in fields(EstimatorConfig)
        if getattr(params.estimator, f.name) != getattr(defaults, f.name)
    ]
    lines.append("")
    lines.append("[estimator]  # every key optional; defaults in the README")
    lines.extend(f"{name} = {_toml_value(value)}" for name, value in changed)
    return "\n".join(lines) + "\n"


def save_params(path: str | Path, params: RobotParams, *, comment: str = "") -> None:
    """Write ``params`` atomically (a temporary file renamed over ``path``)."""
    text = params_to_toml(params, comment=comment)
    with atomic_write(path) as handle:
        handle.write(text)

"""Every command-line value's type and physical range, in one place: argparse ``type=``
callables that every ``cmd_*.py`` uses, so one flag is checked the same way by every
subcommand and a bad value is refused while the arguments are parsed, before any work,
as one line that names the flag as the user typed it, the value and the range (exit 2).

Numbers are ASCII decimal text (``1_0``, digits of other scripts and ``inf``/``nan`` are
refused); a flag that sets an ``[estimator]`` key takes that key's range
(:func:`estimator.config.setting_range`), so the file and the flag agree.
"""

from __future__ import annotations

import argparse
import math
import re
from collections.abc import Callable
from pathlib import Path

from trimouse.estimator.config import format_range, setting_error
from trimouse.estimator.errors import quoted

# what a user types for a number: sign, digits, one point, an exponent (Python's float
# syntax without its underscores, "inf" and "nan")
_DECIMAL = re.compile(r"[+-]?(\d+\.?\d*|\.\d+)([eE][+-]?\d+)?", re.ASCII)
_INTEGER = re.compile(r"[+-]?\d+", re.ASCII)

# Ranges shared by several commands (low, high, unit)
RATE_HZ = (1.0, 20000.0, "Hz")  # a mouse's poll rate: USB's 1 kHz, 8 kHz gaming mice x 2.5
DURATION_S = (0.001, 1e7, "s")  # up to four months of one run
SEED = (0, 2**32 - 1, "")
# The calibrator's frames: it solves every frame's twist inside its least squares, so its
# cost grows with the frames (16 runs of the simulated set: 8 s and 0.2 GB at 0.1 s frames,
# 15 s and 0.4 GB at 0.01 s, over 4 minutes and 1 GB at 0.001 s); its default is 0.1 s
CALIBRATION_FRAME_S = (0.01, 1.0, "s")


def _range_text(low: float, high: float, unit: str) -> str:
    return f"{low:g}..{high:g}" + (f" {unit}" if unit else "")


def parse_decimal(text: str) -> float:
    """A finite number written in ASCII decimal, else ValueError saying so."""
    stripped = text.strip()
    if not _DECIMAL.fullmatch(stripped):
        raise ValueError(f"not a decimal number: {quoted(text)}")
    value = float(stripped)
    if not math.isfinite(value):
        raise ValueError(f"not a finite number: {quoted(text)}")
    return value


def parse_integer(text: str) -> int:
    """A whole number written in ASCII decimal digits, else ValueError saying so."""
    stripped = text.strip()
    if not _INTEGER.fullmatch(stripped):
        raise ValueError(f"not a whole number in decimal digits: {quoted(text)}")
    return int(stripped)


def number(low: float, high: float, unit: str = "") -> Callable[[str], float]:
    """A number in [low, high]."""

    def parse(text: str) -> float:
        try:
            value = parse_decimal(text)
        except ValueError as err:
            raise argparse.ArgumentTypeError(str(err)) from None
        if not low <= value <= high:
            raise argparse.ArgumentTypeError(
                f"{value:g} is outside its range {_range_text(low, high, unit)}"
            )
        return value

    parse.__name__ = "number"  # argparse's name for the type in its own messages
    return parse


def integer(low: int, high: int, unit: str = "") -> Callable[[str], int]:
    """A whole number in [low, high]."""

    def parse(text: str) -> int:
        try:
            value = parse_integer(text)
        except ValueError as err:
            raise argparse.ArgumentTypeError(str(err)) from None
        if not low <= value <= high:
            raise argparse.ArgumentTypeError(
                f"{value} is outside its range {_range_text(low, high, unit)}"
            )
        return value

    parse.__name__ = "integer"
    return parse


def setting(name: str) -> Callable[[str], float]:
    """A value of the ``[estimator]`` key ``name``, in that key's range."""

    def parse(text: str) -> float:
        try:
            value: float = parse_decimal(text)
        except ValueError as err:
            raise argparse.ArgumentTypeError(str(err)) from None
        reason = setting_error(name, value)
        if reason is not None:
            raise argparse.ArgumentTypeError(
                f"{value:g} is outside its range {format_range(name)} (as {name})"
            )
        return value

    parse.__name__ = "setting"
    return parse


def numbers(
    low: float, high: float, unit: str = "", *, count: int | None = None, most: int = 20
) -> Callable[[str], list[float]]:
    """A comma-separated list of numbers, each in [low, high]; ``count`` of them if given,
    else at most ``most`` (each may cost a whole run: the work stays bounded)."""
    one = number(low, high, unit)

    def parse(text: str) -> list[float]:
        values = [one(part) for part in text.split(",") if part.strip()]
        if not values:
            raise argparse.ArgumentTypeError(f"no numbers in {quoted(text)}")
        if count is not None and len(values) != count:
            raise argparse.ArgumentTypeError(
                f"{len(values)} numbers in {quoted(text)}, {count} needed"
            )
        if len(values) > most:
            raise argparse.ArgumentTypeError(f"{len(values)} numbers, at most {most}")
        return values

    parse.__name__ = "numbers"
    return parse


def sensors(text: str) -> tuple[int, ...]:
    """A comma-separated list of sensors, each 1, 2 or 3."""
    out = []
    for part in text.split(","):
        if part.strip() not in ("1", "2", "3"):
            raise argparse.ArgumentTypeError(f"sensor {quoted(part)} is not 1, 2 or 3")
        out.append(int(part))
    return tuple(out)


MAX_EVENT_TIME_S = 1e5  # a simulated event's time: beyond any scenario's length


def _sensor_and_two(text: str, form: str) -> tuple[int, float, float]:
    parts = text.split(":")
    if len(parts) != 3:
        raise argparse.ArgumentTypeError(f"{quoted(text)} is not {form}")
    if parts[0].strip() not in ("1", "2", "3"):
        raise argparse.ArgumentTypeError(
            f"{quoted(text)}: sensor {quoted(parts[0])} is not 1, 2 or 3"
        )
    try:
        a, b = parse_decimal(parts[1]), parse_decimal(parts[2])
    except ValueError as err:
        raise argparse.ArgumentTypeError(f"{quoted(text)}: {err}") from None
    if abs(a) > MAX_EVENT_TIME_S:
        raise argparse.ArgumentTypeError(f"{quoted(text)}: beyond {MAX_EVENT_TIME_S:g} s")
    return int(parts[0]), a, b


def sensor_interval(text: str) -> tuple[int, float, float]:
    """``S:T0:T1``: sensor 1-3 over [T0, T1) s, 0 <= T0 < T1 <= 1e5."""
    sensor, t0, t1 = _sensor_and_two(text, "S:T0:T1")
    if not 0.0 <= t0 < t1 <= MAX_EVENT_TIME_S:
        raise argparse.ArgumentTypeError(
            f"{quoted(text)} needs 0 <= T0 < T1 <= {MAX_EVENT_TIME_S:g}"
        )
    return sensor, t0, t1


def sensor_step(text: str) -> tuple[int, float, float]:
    """``S:T:FRAC``: sensor 1-3's resolution times 1 + FRAC from T s on, 0 <= T <= 1e5,
    -1 < FRAC <= 10."""
    sensor, t, frac = _sensor_and_two(text, "S:T:FRAC")
    if t < 0.0 or not -1.0 < frac <= 10.0:
        raise argparse.ArgumentTypeError(f"{quoted(text)} needs T >= 0 and -1 < FRAC <= 10")
    return sensor, t, frac


def existing_file(text: str) -> str:
    """The name of a file that exists (a directory or a missing file is refused)."""
    path = Path(text)
    if not path.exists():
        raise argparse.ArgumentTypeError(f"{quoted(text)}: no such file")
    if path.is_dir():
        raise argparse.ArgumentTypeError(f"{quoted(text)}: a directory, not a file")
    return text


def one_line_text(max_chars: int = 200) -> Callable[[str], str]:
    """Text without control characters (a newline would end a name's line in the files
    it is written to), at most ``max_chars`` long."""

    def parse(text: str) -> str:
        if any(ord(c) < 32 or ord(c) == 127 for c in text):
            raise argparse.ArgumentTypeError(
                f"{quoted(text)} holds a control character (newline, tab, ...)"
            )
        if len(text) > max_chars:
            raise argparse.ArgumentTypeError(f"longer than {max_chars} characters")
        return text

    parse.__name__ = "text"
    return parse

"""Running the command in process on hostile input, and what must hold whatever it was
given (tests/test_fuzz.py, tests/test_hostile_values.py): exit 0 or 2, no traceback, an
error in one line, no NaN or infinity in any output, every input file unchanged."""

from __future__ import annotations

import contextlib
import hashlib
import io
import math
import re
import tomllib
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

from trimouse import cli

_NOT_FINITE = re.compile(r"(?<![A-Za-z_])(nan|inf|infinity)(?![A-Za-z_])", re.IGNORECASE)


@dataclass(frozen=True)
class Outcome:
    code: int
    stdout: str
    stderr: str


def run_cli(*argv: object) -> Outcome:
    """``trimouse ARGV`` in this process (a subprocess costs a second of imports): its exit
    status, stdout and stderr. An exception the command lets out is raised here."""
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        try:
            code = cli.main([str(a) for a in argv])
        except SystemExit as exit_:  # argparse's refusals
            code = exit_.code if isinstance(exit_.code, int) else int(exit_.code is not None)
    return Outcome(code, out.getvalue(), err.getvalue())


def digest(paths: Iterable[Path]) -> dict[Path, str]:
    return {p: hashlib.sha256(p.read_bytes()).hexdigest() for p in paths if p.is_file()}


def non_finite_in(path: Path) -> str | None:
    """The first NaN or infinity written in a text file, or None (a TOML file's values,
    not its strings: a robot may be named "nan")."""
    if not path.is_file():
        return None
    text = path.read_text(encoding="utf-8", errors="replace")
    if path.suffix == ".toml":
        return _non_finite_value(tomllib.loads(text))
    found = _NOT_FINITE.search(text)
    return None if found is None else found.group(0)


def _non_finite_value(value: object) -> str | None:
    if isinstance(value, float) and not math.isfinite(value):
        return repr(value)
    children = value.values() if isinstance(value, dict) else value
    if isinstance(value, dict | list):
        for child in children:  # type: ignore[union-attr]
            found = _non_finite_value(child)
            if found is not None:
                return found
    return None


def assert_well_behaved(
    outcome: Outcome, inputs: dict[Path, str], outputs: Iterable[Path] = ()
) -> None:
    """What every command owes any input (see the module docstring)."""
    assert outcome.code in (0, 2), outcome.stderr
    assert "Traceback" not in outcome.stderr
    if outcome.code == 2:
        # the error is one line, the last (progress lines of a command may precede it)
        lines = outcome.stderr.strip().splitlines()
        assert lines and not any(ln[:1].isspace() for ln in lines), outcome.stderr
        assert "error" in lines[-1] or ": " in lines[-1], outcome.stderr
    for path in outputs:
        assert non_finite_in(path) is None, (path, non_finite_in(path))
    assert digest(inputs) == inputs, "an input file was changed"

"""The command's dispatch: a command module that does not import is an internal error,
and ``--version`` imports no command module."""

from __future__ import annotations

import subprocess
import sys

# The real command's main, with one command module added that does not exist (as an
# installation that lost a file would have it).
PROBE = """
import sys
import trimouse.cli as cli
cli.COMMAND_MODULES = (*cli.COMMAND_MODULES, "trimouse.cmd_not_installed")
status = cli.main(sys.argv[1:])
loaded = sorted(m for m in sys.modules if m.startswith("trimouse.cmd_"))
print("loaded:", " ".join(loaded), file=sys.stderr)
sys.exit(status)
"""


def _probe(*argv: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-c", PROBE, *argv], capture_output=True, text=True,
                          timeout=120)  # fmt: skip


def test_a_missing_command_module_is_an_internal_error_not_a_skip() -> None:
    result = _probe("--help")
    assert result.returncode == 1, result.stdout
    assert result.stdout == ""  # no help that quietly lacks a command
    error, loaded = result.stderr.splitlines()
    assert error.startswith("trimouse: internal error: ModuleNotFoundError")
    assert "trimouse.cmd_not_installed" in error and "please report this as a bug" in error
    assert loaded.startswith("loaded: trimouse.cmd_")


def test_version_imports_no_command_module() -> None:
    result = _probe("--version")
    assert result.returncode == 0, result.stderr
    assert result.stdout.startswith("trimouse ")
    assert result.stderr == "loaded: \n"


def test_a_command_imports_only_its_own_module() -> None:
    result = _probe("params", "--help")
    assert result.returncode == 0, result.stderr
    assert result.stderr == "loaded: trimouse.cmd_params\n"

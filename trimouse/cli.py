"""The ``trimouse`` command: one module per subcommand (``trimouse/cmd_*.py``).

Each command module defines ``NAME``, ``HELP``, ``add_arguments(parser)`` and
``run(args) -> int`` (evo's shape: a parser builder and a run per command). Exit status:
0 success; 2 bad usage, bad input or a file that cannot be read or written (one line on
stderr, no traceback); 130 and 143 interrupted by SIGINT and SIGTERM (temporaries
removed); 1 an internal error: one line saying where, asking for a bug report (the
traceback with ``TRIMOUSE_DEBUG=1``).
Precedence of settings everywhere: command-line flag > parameters file > documented default.
"""

from __future__ import annotations

import argparse
import importlib
import os
import sys
import traceback
from collections.abc import Sequence
from pathlib import Path

from trimouse import __version__
from trimouse.estimator.errors import InputError, quoted
from trimouse.interruption import exit_status, interrupted_status, raise_on_sigterm

# Order is the order of `trimouse --help`.
COMMAND_MODULES: tuple[str, ...] = (
    "trimouse.cmd_demo",
    "trimouse.cmd_devices",
    "trimouse.cmd_identify",
    "trimouse.cmd_live",
    "trimouse.cmd_record",
    "trimouse.cmd_replay",
    "trimouse.cmd_convert",
    "trimouse.cmd_export",
    "trimouse.cmd_calibrate",
    "trimouse.cmd_simulate",
    "trimouse.cmd_params",
    "trimouse.cmd_tune_gate",
    "trimouse.cmd_umbmark",
)

EXIT_OK = 0
EXIT_INTERNAL = 1
EXIT_BAD_INPUT = 2


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> None:  # one line, exit 2, as argparse does, no usage dump
        self.exit(EXIT_BAD_INPUT, f"{self.prog}: error: {message}\n")


def command_name(module_name: str) -> str:
    """The subcommand a module defines: ``trimouse.cmd_tune_gate`` -> ``tune-gate`` (each
    module's ``NAME``; a test holds them equal)."""
    return module_name.rsplit(".cmd_", 1)[1].replace("_", "-")


def build_parser(only: str | None = None) -> argparse.ArgumentParser:
    """The whole parser, or with the one subcommand ``only``: a command imports its own
    module and nothing of the others (their imports cost a replay half a second)."""
    parser = _Parser(prog="trimouse", description="Dead reckoning from three optical mice.")
    parser.add_argument("--version", action="version", version=f"trimouse {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    sub.required = True
    modules = [m for m in COMMAND_MODULES if only is None or command_name(m) == only]
    for module_name in modules:
        # a command module that does not import is a broken installation: an internal error
        module = importlib.import_module(module_name)
        command = sub.add_parser(module.NAME, help=module.HELP, description=module.HELP)
        module.add_arguments(command)
        command.set_defaults(_run=module.run)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    first = argv[0] if argv else None
    names = {command_name(m) for m in COMMAND_MODULES}
    raise_on_sigterm()
    prefix = f"trimouse {first}" if first in names else "trimouse"
    try:
        # --version needs no command module: a name that matches none imports none
        parser = build_parser(first if first in names or first == "--version" else None)
        try:
            args = parser.parse_args(argv)
        except SystemExit as exit_:  # a refused option value (trimouse.options), --help
            return exit_.code if isinstance(exit_.code, int) else EXIT_BAD_INPUT
        return int(args._run(args))
    except InputError as err:
        print(f"{prefix}: {one_line(str(err))}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except KeyboardInterrupt as err:
        print(f"{prefix}: interrupted; unfinished outputs removed", file=sys.stderr)
        return exit_status(err)
    except BrokenPipeError:
        return EXIT_OK
    except OSError as err:  # the system's refusal (no space, permission), not a bug
        where = f"{quoted(err.filename)}: " if err.filename else ""
        print(f"{prefix}: {where}{one_line(err.strerror or str(err))}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except Exception as err:
        interrupted = interrupted_status()
        if interrupted is not None:  # an interruption some code turned into another error
            print(f"{prefix}: interrupted; unfinished outputs removed", file=sys.stderr)
            return interrupted
        if os.environ.get("TRIMOUSE_DEBUG") == "1":
            raise
        print(f"{prefix}: {internal_error(err)}", file=sys.stderr)
        return EXIT_INTERNAL


def one_line(message: str) -> str:
    return message.replace("\r", "\\r").replace("\n", "\\n")


_OURS = tuple(str(Path(__file__).resolve().parent.parent / p) + os.sep
              for p in ("trimouse", "estimator", "devices", "calibration"))


def internal_error(err: BaseException) -> str:
    """One line for a bug: the exception and the innermost frame in our code."""
    frames = [f for f in traceback.extract_tb(err.__traceback__)
              if os.path.abspath(f.filename).startswith(_OURS)]
    where = ""
    if frames:
        root = Path(__file__).resolve().parent.parent
        where = f" at {Path(frames[-1].filename).resolve().relative_to(root)}:{frames[-1].lineno}"
    return (f"internal error: {type(err).__name__}{where}: {one_line(quoted(str(err), 200))}; "
            "please report this as a bug (TRIMOUSE_DEBUG=1 shows the traceback)")


if __name__ == "__main__":
    sys.exit(main())

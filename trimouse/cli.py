"""The ``trimouse`` command: one module per subcommand (``trimouse/cmd_*.py``).

Each command module defines ``NAME``, ``HELP``, ``add_arguments(parser)`` and
``run(args) -> int`` (evo's shape: a parser builder and a run per command). Exit status:
0 success, 2 bad usage or bad input (one line on stderr, no traceback), 1 internal error.
Precedence of settings everywhere: command-line flag > parameters file > documented default.
"""

from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Sequence

from trimouse import __version__
from trimouse.estimator.errors import InputError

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
        try:
            module = importlib.import_module(module_name)
        except ModuleNotFoundError as err:
            if err.name == module_name:  # command not built yet
                continue
            raise
        command = sub.add_parser(module.NAME, help=module.HELP, description=module.HELP)
        module.add_arguments(command)
        command.set_defaults(_run=module.run)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    first = argv[0] if argv else None
    names = {command_name(m) for m in COMMAND_MODULES}
    # --version needs no command module: a name that matches none imports none
    parser = build_parser(first if first in names or first == "--version" else None)
    try:
        args = parser.parse_args(argv)
    except SystemExit as exit_:  # a refused option value (trimouse.options), --help, --version
        return exit_.code if isinstance(exit_.code, int) else EXIT_BAD_INPUT
    try:
        return int(args._run(args))
    except InputError as err:
        print(f"trimouse {args.command}: {err}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except KeyboardInterrupt:
        return 130
    except BrokenPipeError:
        return EXIT_OK


if __name__ == "__main__":
    sys.exit(main())

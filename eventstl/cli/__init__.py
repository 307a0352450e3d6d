# PYTHON_ARGCOMPLETE_OK  (tells argcomplete's shell hook that `eventstl` completes itself)
"""The `eventstl` command: one subcommand module per job, each with add_parser() and run().

Every command returns an exit code: 0 success, 1 mission violated or stopped with feedback,
2 bad input. Bad input is a MissionError, printed as FILE:LINE:COL: error: message.
"""

from __future__ import annotations

import argparse
import importlib
import os
import sys

from eventstl import __version__
from eventstl.signals import EXIT_INTERRUPTED
from eventstl.spec.errors import MissionError

# Subcommand modules in the order `--help` lists them; each defines add_parser(subparsers).
COMMAND_MODULES = (
    "eventstl.cli.check",
    "eventstl.cli.sim",
    "eventstl.cli.fleet",
    "eventstl.cli.pki",
    "eventstl.cli.runs",
    "eventstl.cli.sweep",
    "eventstl.cli.calibrate",
    "eventstl.cli.fake_create",
    "eventstl.cli.world",
    "eventstl.cli.console",
    "eventstl.cli.doctor",
    "eventstl.cli.bench",
)
COMMANDS_OF = {
    "eventstl.cli.check": ("check",),
    "eventstl.cli.sim": ("sim",),
    "eventstl.cli.fleet": ("base", "robot", "robot-stop", "pose", "event", "estop", "resume",
                           "status"),
    "eventstl.cli.pki": ("pki",),
    "eventstl.cli.runs": ("verify", "plot"),
    "eventstl.cli.sweep": ("sweep",),
    "eventstl.cli.calibrate": ("calibrate",),
    "eventstl.cli.fake_create": ("fake-create",),
    "eventstl.cli.world": ("world",),
    "eventstl.cli.console": ("console",),
    "eventstl.cli.doctor": ("doctor",),
    "eventstl.cli.bench": ("bench",),
}
"""The commands each module's add_parser() adds. A command names its module, so only that one
(and what it imports) is loaded: every e2e test starts several `eventstl` processes, and
importing all twelve costs about 0.3 s of CPU each time. `--help`, a name not listed here and
shell completion load every module."""


class _Parser(argparse.ArgumentParser):
    """argparse that reports usage errors as `error:` lines with exit code 2, like all bad input."""

    def error(self, message: str) -> None:  # noqa: D102 - argparse hook
        self.print_usage(sys.stderr)
        sys.stderr.write(f"{self.prog}: error: {message}\n")
        raise SystemExit(2)


def build_parser(command: str | None = None) -> argparse.ArgumentParser:
    """The parser of every command, or of the commands of `command`'s module only."""
    parser = _Parser(
        prog="eventstl",
        description="Run Event-based STL missions on teams of iRobot Create 2 robots.",
        epilog="Exit codes: 0 success, 1 mission violated or stopped with feedback, 2 bad input.",
    )
    parser.add_argument("--version", action="version", version=f"eventstl {__version__}")
    subparsers = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    modules = [name for name in COMMAND_MODULES if command in COMMANDS_OF.get(name, ())]
    for module_name in modules or COMMAND_MODULES:
        importlib.import_module(module_name).add_parser(subparsers)
    return parser


BLAS_THREADS = "1"
"""OpenBLAS threads per process, unless the environment says otherwise. eventstl's linear
algebra is on 2- to 100-entry arrays, where BLAS threads only cost: starting them is a third of
numpy's import, and a fleet's processes on a 2-core computer (agent, deadman, base, world) are
each better off with one. Set before any command module imports numpy."""


def main(argv: list[str] | None = None) -> int:
    os.environ.setdefault("OPENBLAS_NUM_THREADS", BLAS_THREADS)
    words = sys.argv[1:] if argv is None else argv
    completing = "_ARGCOMPLETE" in os.environ
    parser = build_parser(words[0] if words and not completing else None)
    if completing:
        # The shell asks for completions (README "Shell completion"): answer and exit.
        import argcomplete

        argcomplete.autocomplete(parser)
    args = parser.parse_args(argv)
    if args.command is None:
        parser.print_help()
        return 2
    return run_command(args)


def run_command(args: argparse.Namespace) -> int:
    """Run the parsed command `args.run(args)`: its exit code, 2 for bad input (printed as
    FILE:LINE:COL: error: ...), 130 for Ctrl-C."""
    try:
        return int(args.run(args))
    except MissionError as error:
        sys.stderr.write(f"{error}\n")
        return 2
    except KeyboardInterrupt:
        return EXIT_INTERRUPTED
    except ModuleNotFoundError as error:
        if error.name != "spot":
            raise
        sys.stderr.write(
            "eventstl: error: Spot is not installed (PyPI package spottl, x86-64 Linux only); "
            f"`eventstl {args.command}` needs it. Robot computers need only `eventstl robot`.\n"
        )
        return 2


if __name__ == "__main__":
    sys.exit(main())

"""`eventstl COMMAND` loads only the module of COMMAND (cli.COMMANDS_OF), and that table is
what the modules' add_parser() really add."""

from __future__ import annotations

import argparse
import importlib
import subprocess
import sys

import pytest

from eventstl import cli


@pytest.mark.parametrize("module_name", cli.COMMAND_MODULES)
def test_the_table_names_exactly_the_commands_each_module_adds(module_name: str) -> None:
    parser = argparse.ArgumentParser()
    subparsers = parser.add_subparsers()
    importlib.import_module(module_name).add_parser(subparsers)
    assert tuple(subparsers.choices) == cli.COMMANDS_OF[module_name]


def test_a_command_loads_its_module_only_and_help_lists_every_command() -> None:
    probe = ("import sys\nfrom eventstl.cli import main\n"
             "try:\n    main(sys.argv[1:])\nexcept SystemExit:\n    pass\n"
             "print(' '.join(sorted(name for name in sys.modules "
             "if name.startswith(('eventstl.cli.', 'rich')))), file=sys.stderr)\n")

    def loaded(*argv: str) -> tuple[set[str], str]:
        run = subprocess.run([sys.executable, "-c", probe, *argv], capture_output=True,
                             text=True, timeout=60)
        return set(run.stderr.splitlines()[-1].split()), run.stdout

    modules, _ = loaded("estop", "--help")
    assert "eventstl.cli.fleet" in modules
    assert not modules & {"eventstl.cli.check", "eventstl.cli.sim", "eventstl.cli.runs"}
    assert not any(name.startswith("rich") for name in modules)  # `status` imports it
    modules, usage = loaded("--help")
    assert set(cli.COMMAND_MODULES) <= modules
    every = [command for commands in cli.COMMANDS_OF.values() for command in commands]
    assert all(command in usage for command in every)


def test_a_misspelt_command_is_refused_with_every_choice() -> None:
    run = subprocess.run([sys.executable, "-m", "eventstl", "estpo"], capture_output=True,
                         text=True, timeout=60)
    assert run.returncode == 2
    assert "invalid choice: 'estpo'" in run.stderr and "'fake-create'" in run.stderr

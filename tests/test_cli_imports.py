"""The operator commands import what they use, and nothing of the mission parser, the numerics
or X.509.

Every e2e test starts several `python -m eventstl ...` processes, and most of their CPU is
imports: `estop` took 0.3 s more for numpy, lark and cryptography it never used. Each command
runs for real here (against a real router, with no base station, so it gives up after its
timeout) in a fresh interpreter, since this test process has everything loaded; the check is
by module name, not by timing, so it holds on a loaded machine.
"""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

from eventstl.wire.pki import init_lab

PROBE = """
import json, sys
from eventstl.cli import main
code = main(sys.argv[1:])
print(json.dumps({"code": code, "modules": sorted(sys.modules)}))
"""
"""Run `eventstl ARGV` in this interpreter, then print its exit code and every loaded module."""

NEVER = ("numpy", "lark", "yaml", "cryptography", "mcap", "matplotlib", "piqp", "spot",
         "serial", "pycreate2", "textual", "eventstl.spec.mission", "eventstl.spec.abstraction",
         "eventstl.base_station.core", "eventstl.onboard.agent")
"""Top-level packages and modules an operator command needs none of."""


def _run_probe(*argv: str) -> tuple[int, set[str]]:
    result = subprocess.run([sys.executable, "-c", PROBE, *argv], capture_output=True,
                            text=True, timeout=120, check=False)
    assert result.returncode == 0, result.stderr
    report = json.loads(result.stdout.splitlines()[-1])
    return report["code"], set(report["modules"])


def _loaded(modules: set[str], names: tuple[str, ...]) -> list[str]:
    return sorted(name for name in names
                  if any(module == name or module.startswith(f"{name}.") for module in modules))


@pytest.mark.parametrize(("argv", "uses"), [
    (["estop"], ()),
    (["resume"], ()),
    (["event", "set", "alarm"], ()),
    (["pose", "r1", "0", "0", "0"], ()),
    (["status", "--once", "--window", "0.3"], ("rich",)),
])
def test_an_operator_command_loads_no_parser_numerics_or_x509(zenoh_router, argv, uses):
    code, modules = _run_probe(*argv, "--connect", zenoh_router.endpoint, "--timeout", "0.3")
    assert code == 1  # it ran: nothing answered, so it says so and fails
    assert _loaded(modules, NEVER) == []
    assert _loaded(modules, ("rich",)) == list(uses)


def test_the_pki_is_loaded_when_security_is_asked_for(tmp_path, free_port):
    """The X.509 work is imported where --secure needs it, not lost: the command still loads
    the lab's certificate and fails only because no router answers."""
    init_lab(tmp_path, ["r1"], operators=["operator"])
    code, modules = _run_probe("estop", "--secure", str(tmp_path), "--connect",
                               f"tls/127.0.0.1:{free_port}", "--timeout", "0.3")
    assert code == 1
    assert _loaded(modules, ("cryptography",)) == ["cryptography"]

"""On a robot computer without Spot (no aarch64 wheel), `eventstl robot` must still load and
the commands that need Spot must say so cleanly."""

from __future__ import annotations

import subprocess
import sys

WITHOUT_SPOT = """
import importlib.abc, sys
class NoSpot(importlib.abc.MetaPathFinder):
    def find_spec(self, name, path, target=None):
        if name == "spot" or name.startswith("spot."):
            raise ModuleNotFoundError(f"No module named {name!r}", name="spot")
sys.meta_path.insert(0, NoSpot())
from eventstl.cli import main
sys.exit(main(sys.argv[1:]))
"""


def eventstl_without_spot(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-c", WITHOUT_SPOT, *args],
                          capture_output=True, text=True, timeout=120)


def test_robot_command_loads_without_spot() -> None:
    result = eventstl_without_spot("robot", "--help")
    assert result.returncode == 0, result.stderr
    assert "--port" in result.stdout


def test_commands_that_need_spot_say_so(tmp_path) -> None:
    mission = tmp_path / "m.yaml"
    mission.write_text("name: m\nrobots:\n  r1: {model: create2, start: [0, 0, 0]}\n"
                       "spec: |\n  F[0,5] dist(r1, [1, 0]) < 0.5\n")
    result = eventstl_without_spot("check", str(mission))
    assert result.returncode == 2
    assert "Spot is not installed" in result.stderr and "Traceback" not in result.stderr

"""Ctrl-C, as a user sends it: SIGINT to the real `eventstl` process. It exits 130 soon (the
bounds are generous: a loaded machine), leaves no process behind and writes the outputs of
what ran, saying it was interrupted."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

from eventstl.sim.scenarios import tour_mission_text

EXIT_INTERRUPTED = 130
REACT_S = 10.0
"""How long the command may take to exit after SIGINT (it should take well under 1 s)."""


def start(*args: str, env: dict[str, str] | None = None) -> subprocess.Popen[str]:
    return subprocess.Popen([sys.executable, "-m", "eventstl", *args], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, env={**os.environ, **(env or {})})


def children(process: subprocess.Popen[str]) -> list[int]:
    path = Path(f"/proc/{process.pid}/task/{process.pid}/children")
    return [int(pid) for pid in path.read_text().split()] if path.exists() else []


def wait_for(condition, timeout_s: float = 90.0, poll_s: float = 0.1) -> None:
    deadline = time.monotonic() + timeout_s
    while not condition():
        assert time.monotonic() < deadline, "timed out"
        time.sleep(poll_s)


def interrupt(process: subprocess.Popen[str]) -> tuple[str, str]:
    """SIGINT, then the output; asserts the exit code and that it came within REACT_S."""
    process.send_signal(signal.SIGINT)
    try:
        out, err = process.communicate(timeout=REACT_S)
    except subprocess.TimeoutExpired:
        process.kill()
        out, err = process.communicate()
        raise AssertionError(f"still running {REACT_S:g} s after SIGINT:\n{err}") from None
    assert process.returncode == EXIT_INTERRUPTED, err
    assert "Traceback" not in err
    return out, err


def test_ctrl_c_ends_check_during_a_long_automaton_build(tmp_path):
    mission = tmp_path / "tour.yaml"
    mission.write_text(tour_mission_text(15))  # one automaton of 15 stops: Spot never ends
    check = start("check", str(mission), "--monolithic",
                  env={"EVENTSTL_CACHE_DIR": str(tmp_path / "cache")})
    wait_for(lambda: children(check))
    worker = children(check)[0]
    time.sleep(2.0)  # well inside Spot's translation, which holds the GIL
    interrupt(check)
    assert not Path(f"/proc/{worker}").exists()

"""Ctrl-C, as a user sends it: SIGINT to the real `eventstl` process. It exits 130 soon (the
bounds are generous: a loaded machine), leaves no process behind and writes the outputs of
what ran, saying it was interrupted."""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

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


def _signal_state(pid: int) -> str:
    """The process's run state and signal masks (pending, blocked, ignored, caught), to tell a
    SIGINT that never arrived from one that was not acted on."""
    try:
        lines = Path(f"/proc/{pid}/status").read_text().splitlines()
    except OSError:
        return "no /proc status"
    fields = ("State", "SigPnd", "ShdPnd", "SigBlk", "SigIgn", "SigCgt")
    return ", ".join(line.replace("\t", " ") for line in lines if line.startswith(fields))


def interrupt(process: subprocess.Popen[str], react_s: float = REACT_S) -> tuple[str, str]:
    """SIGINT, then the output; asserts the exit code and that it came within `react_s`."""
    process.send_signal(signal.SIGINT)
    try:
        out, err = process.communicate(timeout=react_s)
    except subprocess.TimeoutExpired:
        signals = _signal_state(process.pid)
        process.kill()
        out, err = process.communicate()
        raise AssertionError(f"still running {react_s:g} s after SIGINT ({signals}):\n{err}"
                             ) from None
    assert process.returncode == EXIT_INTERRUPTED, err
    assert "Traceback" not in err
    return out, err


def interrupt_during_build(process: subprocess.Popen[str]) -> None:
    """Ctrl-C while the forked worker builds the automata: the command exits 130 in time and
    its worker is gone."""
    wait_for(lambda: children(process))
    worker = children(process)[0]
    time.sleep(2.0)  # well inside Spot's translation, which holds the worker's GIL
    interrupt(process)
    assert not Path(f"/proc/{worker}").exists()


def test_ctrl_c_ends_check_during_a_long_automaton_build(tmp_path):
    mission = tmp_path / "tour.yaml"
    mission.write_text(tour_mission_text(15))  # one automaton of 15 stops: Spot never ends
    check = start("check", str(mission), "--monolithic",
                  env={"EVENTSTL_CACHE_DIR": str(tmp_path / "cache")})
    interrupt_during_build(check)


def test_ctrl_c_ends_base_during_a_long_automaton_build(tmp_path, free_port):
    # One item of 15 timed stops joined by `&`, as one operand of a `|`: the operands of a
    # `|` are one automaton (an item's top-level `&` alone would be split), which Spot does
    # not finish.
    stops = " & ".join(f"F[{4 * k},{4 * k + 8}] dist(r1, [{k / 10:g}, 0]) < 0.2"
                       for k in range(1, 16))
    stops = f"({stops}) | F[0,1] dist(r1, [9, 0]) < 0.2"
    mission = tmp_path / "one-tour.yaml"
    mission.write_text("name: one-tour\nrobots:\n  r1: {model: create2, start: [0, 0, 0]}\n"
                       f"spec: |\n  tour: {stops}\nsim: {{duration: 70, rate_hz: 10}}\n")
    state_dir, record = tmp_path / "state", tmp_path / "run.mcap"
    base = start("base", str(mission), "--listen", f"tcp/127.0.0.1:{free_port}",
                 "--state-dir", str(state_dir), "--record", str(record),
                 env={"EVENTSTL_CACHE_DIR": str(tmp_path / "cache")})
    interrupt_during_build(base)
    # Nothing was started, so nothing is half-written: no journal, no log, no cache entry.
    assert not state_dir.exists() and not record.exists()
    assert not list((tmp_path / "cache").glob("automaton-*"))


LONG_MISSION = """\
name: long
robots:
  r1: {model: create2, start: [0.0, 0.0, 0.0]}
spec: |
  reach: F[0,300] dist(r1, [1, 0]) < 0.3
  stay: G[0,400] r1.x < 5
sim: {duration: 400, rate_hz: 10}
"""


def _interrupted_outputs(out_dir: Path) -> dict:
    """report.json of an interrupted run, after checking that the log and the figure exist."""
    assert (out_dir / "run.mcap").stat().st_size > 0
    assert (out_dir / "trajectory.png").stat().st_size > 0
    report = json.loads((out_dir / "report.json").read_text())
    assert report["interrupted"] is True
    assert 0.0 < report["end_s"] < report["duration_s"] == 400
    assert report["items"]["reach"]["verdict"] in ("satisfied", "undecided")
    return report


def test_ctrl_c_ends_a_fast_sim_and_writes_the_outputs_of_what_ran(tmp_path):
    mission = tmp_path / "long.yaml"
    mission.write_text(LONG_MISSION)
    out_dir = tmp_path / "out"
    sim = start("sim", str(mission), "--fast", "--out", str(out_dir))
    wait_for(lambda: (out_dir / "run.mcap").exists())
    time.sleep(1.0)
    _, err = interrupt(sim, react_s=60.0)  # writes the outputs first
    assert "interrupted: writing the outputs of what ran" in err
    _interrupted_outputs(out_dir)


@pytest.mark.e2e
def test_ctrl_c_ends_a_full_stack_sim_and_writes_the_outputs_of_what_ran(tmp_path, free_port):
    mission = tmp_path / "long.yaml"
    mission.write_text(LONG_MISSION)
    out_dir = tmp_path / "out"
    errors = tmp_path / "stderr"
    with errors.open("w") as stderr:
        sim = subprocess.Popen(
            [sys.executable, "-m", "eventstl", "sim", str(mission), "--out", str(out_dir),
             "--listen", f"tcp/127.0.0.1:{free_port}"], stdout=subprocess.PIPE,
            stderr=stderr, text=True)
        # Not a terminal: plain progress lines, one every few seconds once the mission runs.
        wait_for(lambda: re.search(r"sim: t = [1-9]", errors.read_text()), timeout_s=180.0)
        stack = children(sim)
        assert len(stack) == 3  # base, world, one robot
        sim.send_signal(signal.SIGINT)
        try:
            sim.wait(timeout=90.0)  # stops the stack in order, then writes the outputs
        except subprocess.TimeoutExpired:
            sim.kill()
            raise
    err = errors.read_text()
    assert sim.returncode == EXIT_INTERRUPTED, err
    assert "interrupted: stopping the stack" in err and "Traceback" not in err
    assert "interrupted at t = " in sim.stdout.read()
    report = _interrupted_outputs(out_dir)
    assert report["simulator"] == "stack" and report["exit_codes"]["base"] == 0
    assert not [pid for pid in stack if Path(f"/proc/{pid}").exists()]


def _started_with_file_output(tmp_path: Path, *args: str) -> tuple[subprocess.Popen, Path, Path]:
    """The command with its stdout and stderr in files (read while it runs)."""
    out, err = tmp_path / "stdout", tmp_path / "stderr"
    with out.open("w") as stdout, err.open("w") as stderr:
        process = subprocess.Popen([sys.executable, "-m", "eventstl", *args], stdout=stdout,
                                   stderr=stderr, text=True)
    return process, out, err


def _sigint_and_wait(process: subprocess.Popen, react_s: float) -> None:
    process.send_signal(signal.SIGINT)
    try:
        process.wait(timeout=react_s)
    except subprocess.TimeoutExpired:
        process.kill()
        raise
    assert process.returncode == EXIT_INTERRUPTED


def test_ctrl_c_ends_a_sweep_with_the_summary_of_the_runs_that_finished(tmp_path):
    out_dir = tmp_path / "sweep"
    physical = Path(__file__).resolve().parents[1] / "examples" / "paper_physical.yaml"
    sweep, _, err = _started_with_file_output(tmp_path, "sweep", str(physical), "--seeds", "40",
                                              "--jobs", "2", "--out", str(out_dir))
    wait_for(lambda: "sweep 1/40" in err.read_text(), timeout_s=180.0)
    workers = children(sweep)
    _sigint_and_wait(sweep, react_s=60.0)
    assert "interrupted: writing the summary of the" in err.read_text()
    summary = json.loads((out_dir / "summary.json").read_text())
    assert summary["interrupted"] is True and 1 <= summary["runs"] < 40
    assert (out_dir / "sweep.png").stat().st_size > 0
    assert not [pid for pid in workers if Path(f"/proc/{pid}").exists()]


def test_ctrl_c_ends_bench_keeping_the_benchmarks_that_finished(tmp_path):
    bench, out, err = _started_with_file_output(tmp_path, "bench", "--only", "drivers",
                                                "--only", "prep")
    wait_for(lambda: "== prep" in out.read_text(), timeout_s=180.0)  # drivers finished
    _sigint_and_wait(bench, react_s=REACT_S)
    assert "interrupted during prep; results of drivers kept" in err.read_text()
    assert "adapter tick" in out.read_text()  # what drivers measured
    assert "Traceback" not in err.read_text()

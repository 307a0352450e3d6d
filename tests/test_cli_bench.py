"""`eventstl bench`: finds the benchmarks in the package and reports their results."""

from __future__ import annotations

import json
import os
import sys
import time
from pathlib import Path

import eventstl
from eventstl.bench import bench_prep
from eventstl.bench.bench_scale import _timed
from eventstl.cli import main
from eventstl.cli.bench import benchmark_names


def test_bench_prep_prints_json_results(capsys, monkeypatch) -> None:
    monkeypatch.setattr(bench_prep, "RUNS", 1)  # what is reported, not how fast: one run
    assert main(["bench", "--only", "prep", "--json"]) == 0
    results = json.loads(capsys.readouterr().out)
    assert set(results) == {"prep"}
    prep = results["prep"]
    assert prep["runs"] == 1 and prep["cold_median_s"] > 0.0
    assert (prep["components"], prep["states"], prep["edges"]) == (9, 17, 29)
    assert prep["monolithic_states"] == 280 and prep["monolithic_edges"] == 21120


def test_unknown_benchmark_is_bad_input(capsys) -> None:
    assert main(["bench", "--only", "nosuch"]) == 2
    error = capsys.readouterr().err
    assert "unknown benchmark 'nosuch'" in error and "prep" in error


def test_the_benchmarks_and_their_missions_are_in_the_package() -> None:
    assert {"prep", "control", "scale", "latency"} <= set(benchmark_names())
    examples = Path(eventstl.__file__).parent / "examples"
    assert (examples / "paper_multi.yaml").is_file()
    assert (examples / "paper_physical.yaml").is_file()


def test_a_command_over_its_scale_budget_is_killed_with_its_forked_children(tmp_path) -> None:
    """`check --monolithic` runs Spot in a forked child: a budget that killed only the parent
    left Spot running, a core lost to every later row of the benchmark."""
    child_pid = tmp_path / "child.pid"
    forks = ("import os, sys, time\n"
             "pid = os.fork()\n"
             "if pid == 0:\n"
             "    time.sleep(60)\n"
             "    sys.exit(0)\n"
             f"open({str(child_pid)!r}, 'w').write(str(pid))\n"
             "time.sleep(60)\n")
    started = time.monotonic()
    assert _timed([sys.executable, "-c", forks], dict(os.environ), budget_s=3.0) is None
    assert time.monotonic() - started < 30.0
    pid = int(child_pid.read_text())
    deadline = time.monotonic() + 10.0
    while _alive(pid) and time.monotonic() < deadline:
        time.sleep(0.05)
    assert not _alive(pid)


def _alive(pid: int) -> bool:
    """Whether process `pid` exists and is not a zombie (an orphan's zombie is reaped by
    init, not by us)."""
    try:
        with open(f"/proc/{pid}/stat") as stat:
            return stat.read().rsplit(")", 1)[1].split()[0] != "Z"
    except FileNotFoundError:
        return False

"""The nested windows on the full stack: `eventstl sim` as separate processes (base station,
world, one onboard agent driving a simulated Create 2 over a pty, Zenoh), judged by the
monitor on the world's true poses and by a plain reading of those poses."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest
from conftest import free_tcp_port

from eventstl.base_station.recorder import read_run

NESTED_MISSION = """\
name: nested-stack
robots:
  r1: {model: create2, start: [0.0, 0.8, 0.0]}
spec: |
  dock: F[0,8] G[0,4] dist(r1, [1, 0]) < 0.3
  patrol: G[0,10] F[0,14] dist(r1, [0, 0.8]) < 0.3
sim: {duration: 25, rate_hz: 10}
"""


@pytest.mark.e2e
def test_reach_then_stay_and_a_patrol_on_the_full_stack(tmp_path):
    mission = tmp_path / "nested.yaml"
    mission.write_text(NESTED_MISSION)
    out = tmp_path / "out"
    run = subprocess.run(
        [sys.executable, "-m", "eventstl", "sim", str(mission), "--out", str(out),
         "--listen", f"tcp/127.0.0.1:{free_tcp_port()}"],
        capture_output=True, text=True, timeout=240)
    assert run.returncode == 0, run.stderr
    report = json.loads((out / "report.json").read_text())
    assert report["simulator"] == "stack" and report["judged_on"] == "truth"
    for name, item in report["items"].items():
        assert item["verdict"] == "satisfied" and item["robustness"] > 0.0, (name, item)
    kinds = {record["kind"] for record in report["feedback"]}
    assert not kinds & {"deadline_missed", "spec_violated"}, report["feedback"]
    truth = np.array([[s.t, s.x, s.y] for s in read_run(out / "run.mcap").truths["r1"]])
    docked = np.hypot(truth[:, 1] - 1.0, truth[:, 2]) < 0.3
    arrived = truth[docked, 0].min()
    assert arrived <= 8.0
    stay = (truth[:, 0] >= arrived) & (truth[:, 0] <= arrived + 4.0)
    assert np.all(docked[stay]), "the Create stayed in the dock for 4 s from its arrival"
    home = np.hypot(truth[:, 1], truth[:, 2] - 0.8) < 0.3
    assert np.any(home & (truth[:, 0] > arrived + 4.0) & (truth[:, 0] <= 14.0)), \
        "and was back at its patrol station within 14 s of leaving it"

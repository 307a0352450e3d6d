"""Half-plane goals (`r3.y > 2`) are planned and driven: their sets lie beyond every disk and
start, where the compatibility checker's witness search once never looked, so the planner
thought them impossible and the robots stood still."""

from __future__ import annotations

import json

import numpy as np

from eventstl.base_station.compatibility import CompatibilityChecker
from eventstl.base_station.recorder import read_run
from eventstl.cli import main
from eventstl.spec.abstraction import abstract
from eventstl.spec.mission import parse_mission_text

MISSION = """\
name: halfplane
robots:
  r1: {model: create2, start: [0.0, -1.0, 0.0]}
  r3: {model: create2, start: [0.0, 0.0, 0.0]}
spec: |
  up: F[0,10] r3.y > 2
  right: F[0,10] r1.x > 1.5
sim: {duration: 12}
"""


def test_the_checker_finds_a_state_in_half_planes_beyond_the_starts() -> None:
    mission = parse_mission_text(MISSION)
    abstraction = abstract(mission)
    checker = CompatibilityChecker(mission, abstraction)
    names = [prop.name for prop in abstraction.propositions]
    assert checker(names)
    assert all(checker([name]) for name in names)


def test_half_plane_goals_are_reached_in_time(tmp_path, capsys) -> None:
    path = tmp_path / "halfplane.yaml"
    path.write_text(MISSION)
    out = tmp_path / "out"
    assert main(["check", str(path)]) == 0
    assert "may never hold" not in capsys.readouterr().out
    assert main(["sim", str(path), "--fast", "--out", str(out)]) == 0
    report = json.loads((out / "report.json").read_text())
    assert all(item["verdict"] == "satisfied" for item in report["items"].values()), report
    states = read_run(out / "run.mcap").states
    r3 = np.array([[s.t, s.y] for s in states["r3"]])
    r1 = np.array([[s.t, s.x] for s in states["r1"]])
    assert np.any((r3[:, 0] <= 10.0) & (r3[:, 1] > 2.0)), "r3 never crossed y = 2 in time"
    assert np.any((r1[:, 0] <= 10.0) & (r1[:, 1] > 1.5)), "r1 never crossed x = 1.5 in time"

"""`eventstl sim --fast` on the nested windows and the alternatives: G[a,b] F[c,d] (patrol),
F[a,b] G[c,d] (reach, then stay), F over '|' and '|' in a G's condition, satisfied as the
monitor judges them and as a plain reading of the logged poses does; an impossible patrol
judged violated."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from eventstl.base_station.recorder import read_run
from eventstl.cli import main

EXAMPLES = Path(__file__).resolve().parent.parent / "examples"
STEP_S = 0.1


def simulate(tmp_path: Path, mission: Path) -> tuple[int, dict, dict[str, np.ndarray]]:
    """Exit code, report.json and each robot's logged (t, x, y) rows."""
    out = tmp_path / "out"
    code = main(["sim", str(mission), "--fast", "--out", str(out)])
    report = json.loads((out / "report.json").read_text())
    run = read_run(out / "run.mcap")
    poses = {robot: np.array([[s.t, s.x, s.y] for s in states])
             for robot, states in run.states.items()}
    return code, report, poses


def inside(poses: np.ndarray, center: tuple[float, float], radius: float) -> np.ndarray:
    return np.hypot(poses[:, 1] - center[0], poses[:, 2] - center[1]) < radius


def when(poses: np.ndarray, first_s: float, last_s: float) -> np.ndarray:
    return (poses[:, 0] >= first_s - 1e-6) & (poses[:, 0] <= last_s + 1e-6)


def patrolled(poses: np.ndarray, center, radius, a: float, b: float, d: float) -> list[float]:
    """The instants s of [a, b] after which the robot is not in the disk within d s."""
    hits = inside(poses, center, radius)
    return [s for s in np.arange(a, b + 1e-9, STEP_S)
            if not np.any(hits & when(poses, s, s + d))]


def assert_satisfied(report: dict) -> None:
    for name, item in report["items"].items():
        assert item["verdict"] == "satisfied" and item["robustness"] > 0.0, (name, item)
        assert not item["vacuous"], name
    kinds = {record["kind"] for record in report["feedback"]}
    assert not kinds & {"deadline_missed", "spec_violated"}, report["feedback"]


def test_the_patrol_example_is_satisfied_as_the_poses_show(tmp_path, capsys) -> None:
    code, report, poses = simulate(tmp_path, EXAMPLES / "patrol.yaml")
    assert code == 0
    assert_satisfied(report)
    r1, r2 = poses["r1"], poses["r2"]
    assert patrolled(r1, (1.5, 0.0), 0.3, 0.0, 40.0, 12.0) == []
    assert patrolled(r1, (0.0, 1.0), 0.3, 0.0, 40.0, 12.0) == []
    # The patrol is a real one: r1 comes back to each station several times.
    arrivals = np.count_nonzero(np.diff(inside(r1, (1.5, 0.0), 0.3).astype(int)) == 1)
    assert arrivals >= 3
    docked = inside(r2, (-1.0, -1.0), 0.3)
    assert any(np.all(docked[when(r2, start, start + 10.0)])
               for start in np.arange(0.0, 15.0 + 1e-9, STEP_S)), "in the dock 10 s"
    either = inside(r2, (1.5, -1.5), 0.3) | inside(r2, (-1.5, 0.5), 0.3)
    assert np.any(either & when(r2, 26.0, 40.0))
    capsys.readouterr()
    assert main(["verify", str(tmp_path / "out" / "run.mcap"), "--json"]) == 0
    verified = json.loads(capsys.readouterr().out)
    for name, item in report["items"].items():
        assert verified["items"][name]["robustness"] == pytest.approx(item["robustness"])


CONDITION_MISSION = """\
name: condition
robots:
  r1: {model: create2, start: [0, 0, 0]}
  r2: {model: create2, start: [0, -1.5, 0]}
spec: |
  go: F[0,10] dist(r1, [1.5, 0]) < 0.3
  follow: G(dist(r1, [1.5, 0]) < 0.3 | r1.y > 5 -> F[0,8] dist(r2, [1.5, -1]) < 0.3)
  apart: G[0,30] dist(r1, r2) > 0.5
sim: {duration: 30, rate_hz: 10}
"""


def test_a_disjunctive_condition_triggers_on_its_alternative_that_holds(tmp_path) -> None:
    mission = tmp_path / "condition.yaml"
    mission.write_text(CONDITION_MISSION)
    code, report, poses = simulate(tmp_path, mission)
    assert code == 0
    assert_satisfied(report)
    r1, r2 = poses["r1"], poses["r2"]
    arrived = r1[inside(r1, (1.5, 0.0), 0.3), 0].min()
    assert np.any(inside(r2, (1.5, -1.0), 0.3) & when(r2, arrived, arrived + 8.0))
    assert not np.any(inside(r2, (1.5, -1.0), 0.3) & (r2[:, 0] < arrived - 5.0)), \
        "r2 waits for the condition"


IMPOSSIBLE_PATROL = """\
name: too-far
robots:
  r1: {model: create2, start: [0, 0, 0]}
spec: |
  east: G[0,20] F[0,4] dist(r1, [1.5, 0]) < 0.3
  west: G[0,20] F[0,4] dist(r1, [-1.5, 0]) < 0.3
sim: {duration: 26, rate_hz: 10}
"""


def test_a_patrol_too_fast_for_the_robot_is_judged_violated(tmp_path) -> None:
    """3 m between the stations at 0.5 m/s: each cannot be visited in every 4 s window."""
    mission = tmp_path / "too_far.yaml"
    mission.write_text(IMPOSSIBLE_PATROL)
    code, report, poses = simulate(tmp_path, mission)
    assert code == 1
    assert report["verdict"] == "violated"
    assert "violated" in {report["items"][name]["verdict"] for name in ("east", "west")}
    r1 = poses["r1"]
    unserved = (patrolled(r1, (1.5, 0.0), 0.3, 0.0, 20.0, 4.0)
                + patrolled(r1, (-1.5, 0.0), 0.3, 0.0, 20.0, 4.0))
    assert unserved, "the poses agree: some 4 s window saw no visit"
    missed = [record for record in report["feedback"] if record["kind"] == "deadline_missed"]
    assert missed and len(missed) <= 12, "reported per run of missed instants, not per tick"

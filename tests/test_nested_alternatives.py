"""'|' in what a U holds and under the nested forms, and a patrol under two conditions:
`eventstl sim --fast` meets them as the monitor judges them and as a plain reading of the
logged poses does; a triggered patrol's arming history survives a base station restart
(the journal) and the latch of its outer condition is exact."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from test_sim_nested import STEP_S, assert_satisfied, inside, when
from test_sim_nested import simulate as simulate_file

from eventstl.base_station.core import BaseStationCore, compile_mission
from eventstl.base_station.obligations import Latch
from eventstl.spec.mission import parse_mission_text


def simulate(tmp_path: Path, text: str) -> tuple[int, dict, dict[str, np.ndarray]]:
    """test_sim_nested's `simulate` of a mission given as text."""
    mission = tmp_path / "mission.yaml"
    mission.write_text(text)
    return simulate_file(tmp_path, mission)


EXAMPLES = Path(__file__).resolve().parent.parent / "examples"
EAST, WEST = (1.0, 0.0), (-1.0, 0.0)  # r1's stations in examples/either.yaml


def test_the_either_example_is_met_as_the_poses_show(tmp_path) -> None:
    """examples/either.yaml: r1 keeps one of two stations in every 6 s window; after a trip
    to near the west one it goes back to the nearer station, not to the one it patrolled
    before. r2 keeps to the alternative of its lane that holds at the start (the second one
    written); r3 reaches one of two docks and stays there."""
    code, report, poses = simulate(tmp_path, (EXAMPLES / "either.yaml").read_text())
    assert code == 0
    assert_satisfied(report)
    r1, r2, r3 = poses["r1"], poses["r2"], poses["r3"]
    station = inside(r1, EAST, 0.3) | inside(r1, WEST, 0.3)
    for s in np.arange(0.0, 20.0 + 1e-9, STEP_S):
        assert np.any(station & when(r1, s, s + 6.0)), f"no station within 6 s of {s:.1f} s"
    assert np.any(inside(r1, EAST, 0.3) & when(r1, 0.0, 8.0)), "the east one first"
    back = r1[inside(r1, (-1.0, 1.0), 0.3), 0].min()
    assert np.any(inside(r1, WEST, 0.3) & when(r1, back, back + 6.0)), "then the west one"
    arrived = r2[inside(r2, (1.5, -1.5), 0.3), 0].min()
    assert arrived <= 12.0 and np.all(r2[when(r2, 0.0, arrived), 2] < -1.0)
    docked = inside(r3, (1.5, 1.5), 0.3) | inside(r3, (-1.5, 1.5), 0.3)
    first = r3[docked, 0].min()
    assert first <= 10.0 and np.all(docked[when(r3, first, first + 6.0)])


TWO_CONDITIONS = """\
name: two-conditions
events: [alarm]
robots:
  r1: {model: create2, start: [0, 0, 0]}
  r2: {model: create2, start: [0, -1, 0]}
spec: |
  go: F[0,6] dist(r1, [1.2, 0]) < 0.3
  back: G(alarm -> F[5,12] G[0,3] (dist(r1, [0, 0.8]) < 0.3 | dist(r1, [-0.8, 0]) < 0.3))
  watch: G(alarm -> G(r1.x > 1 -> G[0,6] F[0,4] (dist(r2, [1, -1]) < 0.3 | r2.x < -0.7)))
  apart: G dist(r1, r2) > 0.4
sim:
  duration: 27
  rate_hz: 10
  events: [{t: 5, alarm: true}, {t: 6, alarm: false}]
"""


def test_a_patrol_under_two_conditions_is_armed_once_both_have_held(tmp_path) -> None:
    """r1 is past x = 1 from about 2 s, the alarm comes at 5 s: r2 stays put until then, and
    patrols one of its stations from then on, for as long as the patrol is armed. After the
    alarm r1 also reaches one of two spots and stays there 3 s (F G over '|' under a
    condition)."""
    code, report, poses = simulate(tmp_path, TWO_CONDITIONS)
    assert code == 0
    assert_satisfied(report)
    r1, r2 = poses["r1"], poses["r2"]
    east = r1[:, 1] > 1.0
    assert r1[east, 0].min() < 4.0 and r1[east, 0].max() > 9.0, "the condition spans the alarm"
    assert np.allclose(r2[when(r2, 0.0, 5.0), 1:], [0.0, -1.0], atol=0.02), "r2 waits"
    station = inside(r2, (1.0, -1.0), 0.3) | (r2[:, 1] < -0.7)
    for s in np.arange(5.0, r1[east, 0].max() + 6.0, STEP_S):
        assert np.any(station & when(r2, s, s + 4.0)), f"no station within 4 s of {s:.1f} s"
    spot = inside(r1, (0.0, 0.8), 0.3) | inside(r1, (-0.8, 0.0), 0.3)
    arrived = r1[spot & (r1[:, 0] >= 10.0), 0].min()
    assert arrived <= 18.0 and np.all(spot[when(r1, arrived, arrived + 3.0)])


def test_outer_conditions_latch_in_turn_from_the_first_instant_they_hold() -> None:
    latch = Latch(2)
    assert not latch.update([False, True]), "the second counts only after the first"
    assert not latch.update([True, False])
    assert latch.update([False, True]) and latch.update([False, False]), "latched for good"
    assert Latch(1).update([True]), "at the same instant"


TWO_CONDITIONS_REACH = """\
name: two-conditions-reach
events: [alarm]
robots:
  r1: {model: create2, start: [1.5, 0, 0]}
  r2: {model: create2, start: [0, -1, 0]}
spec: |
  answer: G(alarm -> G(r1.x > 1 -> F[0,5] dist(r2, [1, -1]) < 0.3))
"""


def test_a_reach_under_two_conditions_opens_obligations_only_once_both_have_held() -> None:
    """r1.x > 1 from the start, the alarm at 10 s: nothing is asked of r2 before, no deadline
    is reported missed, and the goal's window opens with the alarm."""
    compiled = compile_mission(parse_mission_text(TWO_CONDITIONS_REACH, "reach.yaml"))
    core = BaseStationCore(compiled, t0_ns=1)
    missed, first_active = [], None
    for k in range(0, 160):
        core.set_event("alarm", 100 <= k < 110)
        decision = core.tick(k / 10.0).decision
        missed += [record.t for record in decision.feedback
                   if record.kind.value == "deadline_missed"]
        if decision.active and first_active is None:
            first_active = (k, decision.active[0])
    k, active = first_active
    assert k == 100 and active.robot == "r2" and active.t_int == pytest.approx(10.0)
    assert active.t_int + active.b == pytest.approx(15.0)
    assert missed and min(missed) > 15.0, "r2 never moves here: missed after the alarm only"
    snapshot = core.snapshot()["planner"]
    assert snapshot["latched"] == {"answer_2": [True]}


RESTART_MISSION = """\
name: patrol-restart
events: [alarm]
robots:
  r1: {model: create2, start: [1.0, 0.0, 0.0]}
spec: |
  watch: G(alarm -> G[0,15] F[0,4] (dist(r1, [1, 0]) < 0.3 | dist(r1, [-1, 0]) < 0.3))
sim: {duration: 30, rate_hz: 10}
"""
RATE_HZ = 10.0


@pytest.fixture(scope="module")
def restart_mission():
    return compile_mission(parse_mission_text(RESTART_MISSION, "patrol-restart.yaml"))


def _drive(core: BaseStationCore, ticks: range) -> list[tuple]:
    """An alarm from 1 s to 2 s; r1 in its station for 3 s, then away for 3 s, in turn."""
    plans = []
    for k in ticks:
        core.set_event("alarm", 10 <= k < 20)
        core.poses[:] = (1.0 if (k // 30) % 2 == 0 else 0.0, 0.0, 0.0)
        decision = core.tick(k / RATE_HZ).decision
        plans.append((decision.state, decision.next, decision.active))
    return plans


def test_a_restored_base_continues_a_triggered_patrol_after_its_alarm_ended(
        restart_mission) -> None:
    expected = _drive(BaseStationCore(restart_mission, t0_ns=1), range(0, 200))
    before = BaseStationCore(restart_mission, t0_ns=1)
    _drive(before, range(0, 70))  # the alarm ended 5 s ago, the patrol is armed till 17 s
    snapshot = json.loads(json.dumps(before.snapshot()))  # as the journal stores it
    assert snapshot["planner"]["armed"]["watch_1"]["runs"] == [[1.0, 1.9]]
    after = BaseStationCore(restart_mission, t0_ns=1)
    after.restore(snapshot)
    continued = _drive(after, range(70, 200))
    assert continued == expected[70:]
    patrolled = [k for k, (_, _, active) in zip(range(70, 200), continued, strict=True)
                 if any(a.item == "watch" for a in active)]
    assert patrolled and min(patrolled) < 100 and max(patrolled) > 150, \
        "the patrol still asks for the station while r1 is away, until it is disarmed"


def test_a_damaged_arming_history_is_refused_and_changes_nothing(restart_mission) -> None:
    core = BaseStationCore(restart_mission, t0_ns=1)
    _drive(core, range(0, 40))
    snapshot = json.loads(json.dumps(core.snapshot()))
    snapshot["planner"]["armed"]["watch_1"]["runs"] = [[2.0, 1.0]]
    fresh = BaseStationCore(restart_mission, t0_ns=1)
    untouched = fresh.snapshot()
    with pytest.raises(ValueError, match="arming history"):
        fresh.restore(snapshot)
    assert fresh.snapshot() == untouched
    del snapshot["planner"]["armed"]
    with pytest.raises(ValueError):
        fresh.restore(snapshot)
    assert fresh.snapshot() == untouched

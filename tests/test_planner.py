"""Transition choice and obligations: each known trap (docs/architecture.md) gets a test that
the naive method fails."""

from __future__ import annotations

import itertools
import json
import math
from pathlib import Path

import numpy as np
import pytest

from eventstl.base_station.automaton import build_product
from eventstl.base_station.obligations import Obligations
from eventstl.base_station.planner import Planner
from eventstl.feedback import FeedbackKind, FeedbackRecord
from eventstl.geometry import Disk
from eventstl.spec.abstraction import HOLD, REACH, Proposition, abstract
from eventstl.spec.ast import EventRef
from eventstl.spec.mission import load_mission, parse_mission_text
from eventstl.spec.monitor import Trace, evaluate

EXAMPLES = Path(__file__).resolve().parent.parent / "examples"


def disk_oracle(abstraction):
    """Props are compatible unless one robot must be inside two disjoint disks (test oracle)."""

    def compatible(names: frozenset[str]) -> bool:
        disks: dict[str, list[Disk]] = {}
        for name in names:
            for index in abstraction.proposition(name).predicates:
                shape = abstraction.predicates[index].shape
                if isinstance(shape, Disk) and shape.inside:
                    disks.setdefault(shape.robot, []).append(shape)
        return all(
            math.dist(first.center, second.center) <= first.radius + second.radius
            for shapes in disks.values()
            for first, second in itertools.combinations(shapes, 2)
        )

    return compatible


def trusting_oracle(abstraction):
    return lambda names: True


@pytest.fixture(params=[False, True], ids=["components", "one-product"])
def monolithic(request: pytest.FixtureRequest) -> bool:
    """Every transition-choice test runs on the item components and on the one automaton."""
    return request.param


@pytest.fixture
def planner_for(monolithic: bool, tmp_path: Path):
    def make(mission, oracle) -> Planner:
        abstraction = abstract(mission)
        product = build_product(abstraction, cache_dir=tmp_path, monolithic=monolithic)
        return Planner(mission, abstraction, product, oracle(abstraction))

    return make


def state_of(mission, **poses: tuple[float, float, float]) -> np.ndarray:
    x = np.array([value for robot in mission.robots for value in robot.start], dtype=float)
    for name, pose in poses.items():
        index = mission.robot_index(name)
        x[3 * index:3 * index + 3] = pose
    return x


def props_of(plan, robot: str) -> set[str]:
    return {activation.prop for activation in plan.active if activation.robot == robot}


def reach_prop(a: float, b: float, trigger=None) -> Proposition:
    return Proposition("p", "item", REACH, a, b, (0,), ("r1",), trigger)


# --- obligations ------------------------------------------------------------------------


def test_reach_obligation_is_not_met_before_its_window_opens() -> None:
    obligations = Obligations(reach_prop(5.0, 15.0))
    obligations.update(3.0, trigger_holds=False, prop_holds=True)
    assert obligations.is_open
    obligations.update(6.0, trigger_holds=False, prop_holds=True)
    assert not obligations.is_open


def test_triggered_obligation_re_arms_while_the_trigger_stays_on() -> None:
    obligations = Obligations(reach_prop(0.0, 10.0, trigger=EventRef("alarm")))
    assert not obligations.is_open
    obligations.update(2.0, trigger_holds=True, prop_holds=False)
    assert obligations.window().t_int == 2.0
    obligations.update(2.1, trigger_holds=True, prop_holds=False)
    assert obligations.window().t_int == 2.0, "the onset stays the activation time"
    obligations.update(5.0, trigger_holds=True, prop_holds=True)
    assert not obligations.is_open, "mu at 5 meets every open instant, 5 included"
    obligations.update(5.1, trigger_holds=True, prop_holds=False)
    assert obligations.window().t_int == 5.1, "the alarm is still on: a new obligation"
    assert obligations.window().end == pytest.approx(15.1)


def test_missed_deadline_is_reported_once_per_instant() -> None:
    obligations = Obligations(reach_prop(0.0, 1.0, trigger=EventRef("alarm")))
    obligations.update(0.0, trigger_holds=True, prop_holds=False)
    obligations.update(0.5, trigger_holds=False, prop_holds=False)
    assert obligations.update(1.6, trigger_holds=False, prop_holds=False) == [0.0]
    assert obligations.update(1.7, trigger_holds=False, prop_holds=False) == []
    assert not obligations.is_open


def test_hold_window_spans_every_open_instant() -> None:
    prop = Proposition("p", "item", HOLD, 0.0, 5.0, (0,), ("r1",), EventRef("alarm"))
    obligations = Obligations(prop)
    obligations.update(1.0, trigger_holds=True, prop_holds=True)
    obligations.update(3.0, trigger_holds=True, prop_holds=True)
    window = obligations.window()
    assert (window.start, window.end) == (1.0, 8.0)
    obligations.update(9.0, trigger_holds=False, prop_holds=True)
    assert obligations.window() is None


def test_a_trigger_held_under_an_unbounded_always_keeps_bounded_bookkeeping() -> None:
    obligations = Obligations(
        Proposition("p", "item", HOLD, 0.0, float("inf"), (0,), ("r1",), EventRef("alarm"))
    )
    for step in range(5000):
        obligations.update(0.1 * step, trigger_holds=True, prop_holds=True)
    assert len(obligations._open) <= 2
    assert obligations.window().start == 0.0


# --- transition choice ------------------------------------------------------------------


def test_physical_demo_starts_with_both_goals_and_the_separation(planner_for) -> None:
    mission = load_mission(EXAMPLES / "paper_physical.yaml")
    planner = planner_for(mission, disk_oracle)
    plan = planner.step(0.0, state_of(mission), {"alarm": False})
    assert props_of(plan, "r1") == {"psi1", "psi4"}
    assert props_of(plan, "r2") == {"psi2", "psi4"}
    reach = next(a for a in plan.active if a.prop == "psi2")
    assert (reach.t_int, reach.a, reach.b) == (0.0, 1.0, 16.0)


def test_alarm_before_psi1_never_demands_both_of_r1s_goals(planner_for) -> None:
    mission = load_mission(EXAMPLES / "paper_physical.yaml")
    planner = planner_for(mission, disk_oracle)
    x = state_of(mission)
    planner.step(0.0, x, {"alarm": False})
    plan = planner.step(0.1, x, {"alarm": True})
    r1 = props_of(plan, "r1")
    assert not {"psi1", "psi3"} <= r1, "psi1 and psi3 put r1 in two disjoint disks"
    assert r1 & {"psi1", "psi3"}, "one of them is pursued first"
    # The naive choice (shortest path, fewest CBFs, no compatibility) demands both at once.
    naive = planner_for(mission, trusting_oracle)
    naive.step(0.0, x, {"alarm": False})
    assert {"psi1", "psi3"} <= props_of(naive.step(0.1, x, {"alarm": True}), "r1")


def test_alarm_sequences_r1_by_earliest_deadline(planner_for) -> None:
    mission = load_mission(EXAMPLES / "paper_physical.yaml")
    planner = planner_for(mission, disk_oracle)
    x = state_of(mission)
    planner.step(0.0, x, {"alarm": False})
    # Alarm at 1 with r1 at (2.5, -1), past psi3: psi3's deadline is 11, psi1's is 15, and
    # r1 cannot visit psi1 first and still meet psi3's, so psi3 goes first.
    far = x.copy()
    far[0:2] = (2.5, -1.0)
    assert "psi3" in props_of(planner.step(1.0, far, {"alarm": True}), "r1")
    late = planner_for(mission, disk_oracle)
    late.step(0.0, x, {"alarm": False})
    # Alarm at 8: psi1's deadline 15 comes before psi3's 18.
    assert "psi1" in props_of(late.step(8.0, x, {"alarm": True}), "r1")


def test_a_goal_that_re_arms_waits_for_a_goal_the_robot_can_fit_in_first(planner_for) -> None:
    """Alarm at 1 with r1 at its start: psi3 re-arms while the alarm stays on, so served first
    it must be left for psi1 and reached again within 10 s (the 1 m/s^2 Create 2 cannot);
    r1 can reach psi1 (by 15) and then psi3 (by 11) at top speed, turns included."""
    mission = load_mission(EXAMPLES / "paper_physical.yaml")
    planner = planner_for(mission, disk_oracle)
    x = state_of(mission)
    planner.step(0.0, x, {"alarm": False})
    assert "psi1" in props_of(planner.step(1.0, x, {"alarm": True}), "r1")
    # Once psi1 is met, psi3 is all that is left.
    at_psi1 = x.copy()
    at_psi1[0:2] = (-2.0, 1.0)
    assert "psi3" in props_of(planner.step(5.0, at_psi1, {"alarm": True}), "r1")


ROUND_TRIP = (
    "name: round-trip\nevents: [alarm]\nrobots:\n"
    "  r1: {model: holonomic, start: [0, 0, 0], max_speed: [0.7071, 0.7071, 1]}\n"
    "spec: |\n"
    "  goal: F[0,20] dist(r1, [-2, 0]) < 0.5\n"
    "  exit: G(alarm -> F[0,3.5] dist(r1, [-0.5, 1.5]) < 0.5)\n"
)


def test_a_goal_that_re_arms_is_served_first_when_the_round_trip_leaves_more_to_spare(
        planner_for) -> None:
    """r1 starts farther from its goal (1.5 m to its edge) than the exit is (1.1 m), so the
    goal and then the exit (about 2.9 s at 1 m/s) leave less of the exit's 3.5 s than the exit
    first and the goal as a round trip back into it (about 2.7 s from leaving it). Both are
    in time: the order is the one with more to spare, not merely one that fits."""
    mission = parse_mission_text(ROUND_TRIP)
    planner = planner_for(mission, disk_oracle)
    x = state_of(mission)
    planner.step(0.0, x, {"alarm": False})
    assert "exit" in props_of(planner.step(0.1, x, {"alarm": True}), "r1")
    # Due by 2.5 s, the goal cannot wait for the round trip (it would be reached at ~2.6 s).
    tight = parse_mission_text(ROUND_TRIP.replace("F[0,20]", "F[0,2.5]"))
    first = planner_for(tight, disk_oracle)
    first.step(0.0, x, {"alarm": False})
    assert "goal" in props_of(first.step(0.1, x, {"alarm": True}), "r1")


def test_reach_met_before_its_window_does_not_advance_the_automaton(planner_for) -> None:
    mission = parse_mission_text(
        "name: window\nrobots:\n  r1: {model: holonomic, start: [3, 2, 0], max_speed: [1, 1, 1]}\n"
        "spec: |\n  late: F[5,15] dist(r1, [3, 2]) < 0.5\n"
    )
    planner = planner_for(mission, disk_oracle)
    x = state_of(mission)
    start = planner.step(0.0, x, {}).state
    assert planner.step(3.0, x, {}).state == start, "at t=3 the window [5,15] is not open"
    assert "late" in props_of(planner.step(3.1, x, {}), "r1")
    inside = planner.step(5.0, x, {})
    assert inside.state != start and "late" not in props_of(inside, "r1")


def test_bounded_always_is_vacuous_after_its_window(planner_for) -> None:
    mission = parse_mission_text(
        "name: vacuous\nrobots:\n"
        "  r1: {model: holonomic, start: [0, 0, 0], max_speed: [1, 1, 1]}\n"
        "  r2: {model: holonomic, start: [2, 0, 0], max_speed: [1, 1, 1]}\n"
        "spec: |\n  apart: G[0,2] dist(r1, r2) > 1\n  goal: F[0,20] dist(r1, [5, 5]) < 0.5\n"
    )
    planner = planner_for(mission, disk_oracle)
    planner.step(0.0, state_of(mission), {})
    close = state_of(mission, r2=(0.2, 0.0, 0.0))
    plan = planner.step(3.0, close, {})
    assert not any(record.kind == FeedbackKind.SPEC_VIOLATED for record in plan.feedback)
    assert "goal" in props_of(plan, "r1")
    assert "apart" not in props_of(plan, "r1"), "no CBF for a window that has closed"


def test_plan_seq_changes_only_with_the_plan(planner_for) -> None:
    mission = load_mission(EXAMPLES / "paper_physical.yaml")
    planner = planner_for(mission, disk_oracle)
    x = state_of(mission)
    first = planner.step(0.0, x, {"alarm": False})
    again = planner.step(0.1, x, {"alarm": False})
    assert again.seq == first.seq
    changed = planner.step(0.2, x, {"alarm": True})
    assert changed.seq == first.seq + 1


RISK_MISSION = (
    "name: risk\nevents: [alarm]\nrobots:\n"
    "  r1: {{model: holonomic, start: [0, 0, 0], max_speed: [0.7, 0.7, 1]}}\n"
    "spec: |\n  goal: F[0,{goal_deadline}] dist(r1, [8, 0]) < 0.5\n"
    "  react: G(alarm -> F[0,4] dist(r1, [-3, 0]) < 0.5)\n"
)


def test_event_that_would_leave_too_little_time_is_reported_once(planner_for) -> None:
    mission = parse_mission_text(RISK_MISSION.format(goal_deadline=10))
    planner = planner_for(mission, disk_oracle)
    x = state_of(mission)
    feedback = planner.step(0.0, x, {"alarm": False}).feedback
    records = [record for record in feedback if record.kind == FeedbackKind.EVENT_RISK]
    assert len(records) == 1
    assert records[0].events == ("alarm",) and records[0].items == ("goal", "react")
    assert "if alarm is sensed now" in records[0].message
    later = planner.step(1.0, x, {"alarm": False}).feedback
    assert not [r for r in later if r.kind == FeedbackKind.EVENT_RISK], \
        "reported on change, not every tick"


def test_event_with_time_to_spare_is_not_reported(planner_for) -> None:
    mission = parse_mission_text(RISK_MISSION.format(goal_deadline=30))
    planner = planner_for(mission, disk_oracle)
    plan = planner.step(0.0, state_of(mission), {"alarm": False})
    assert not [r for r in plan.feedback if r.kind == FeedbackKind.EVENT_RISK]


def test_reactions_are_not_pursued_before_their_event(planner_for) -> None:
    mission = load_mission(EXAMPLES / "paper_multi.yaml")
    planner = planner_for(mission, disk_oracle)
    plan = planner.step(0.0, state_of(mission), {"approach": False, "align": False})
    active = {activation.prop for activation in plan.active}
    assert active == {"reach1", "reach2", "reach3", "reach4"} | {f"apart_{k}" for k in range(1, 7)}


def test_a_met_reaction_keeps_its_plan_while_the_event_stays_on(planner_for) -> None:
    mission = load_mission(EXAMPLES / "paper_physical.yaml")
    planner = planner_for(mission, disk_oracle)
    done = state_of(mission, r1=(-2.0, 1.0, 0.0), r2=(2.0, 1.0, 0.0))
    for step in range(20):
        planner.step(1.0 + 0.1 * step, done, {"alarm": False})
    at_exit = state_of(mission, r1=(0.0, -1.0, 0.0), r2=(2.0, 1.0, 0.0))
    plans = [planner.step(4.0 + 0.1 * step, at_exit, {"alarm": True}) for step in range(30)]
    assert all("psi3" in props_of(plan, "r1") for plan in plans), "r1 is held at the exit"
    assert len({plan.seq for plan in plans}) <= 2, "no new plan every tick"


# --- nested windows ---------------------------------------------------------------------

NESTED_MISSION = (
    "name: nested\nrobots:\n"
    "  r1: {{model: holonomic, start: [0, 0, 0], max_speed: [1, 1, 1]}}\n"
    "spec: |\n  {item}\n"
)


def run(planner, mission, poses: list[tuple[float, tuple[float, float]]], until_s: float):
    """Step the planner at 10 Hz to `until_s`, r1 at the last pose whose time has come."""
    plans = []
    for step in range(round(until_s * 10) + 1):
        t = round(0.1 * step, 1)
        x, y = [pose for start, pose in poses if start <= t][-1]
        plans.append(planner.step(t, state_of(mission, r1=(x, y, 0.0)), {}))
    return plans


def test_a_patrol_arms_when_the_robot_leaves_and_asks_nothing_after_its_window(
        planner_for) -> None:
    mission = parse_mission_text(NESTED_MISSION.format(
        item="patrol: G[0,20] F[0,5] dist(r1, [0, 0]) < 0.5"))
    planner = planner_for(mission, disk_oracle)
    plans = run(planner, mission, [(0.0, (0.0, 0.0)), (3.0, (3.0, 0.0)), (9.0, (0.0, 0.0)),
                                   (12.0, (3.0, 0.0))], 40.0)
    at = {plan.t: plan for plan in plans}
    assert "patrol" not in props_of(at[2.0], "r1"), "at the goal nothing is due"
    reach = next(a for a in at[3.0].active if a.prop == "patrol")
    assert (reach.t_int, reach.a, reach.b) == (3.0, 0.0, 5.0), "armed at 3, due by 8"
    missed = [(plan.t, record) for plan in plans for record in plan.feedback
              if record.kind == FeedbackKind.DEADLINE_MISSED]
    assert [t for t, _ in missed] == [8.1, 17.1], "one report per run of missed instants"
    assert "opened at t = 3.0 s passed its deadline (+5 s)" in missed[0][1].message
    assert "patrol" in props_of(at[19.0], "r1")
    assert all("patrol" not in props_of(at[t], "r1") for t in (25.1, 30.0, 40.0)), \
        "armed last at 20, due by 25: then the robot is free"


def test_reach_then_stay_holds_from_the_instant_it_arrives(planner_for) -> None:
    mission = parse_mission_text(NESTED_MISSION.format(
        item="dock: F[0,10] G[0,4] dist(r1, [2, 0]) < 0.5"))
    planner = planner_for(mission, disk_oracle)
    plans = run(planner, mission, [(0.0, (0.0, 0.0)), (3.0, (2.0, 0.0))], 12.0)
    at = {plan.t: plan for plan in plans}
    assert props_of(at[1.0], "r1") == {"dock_1"}, "no hold before the robot arrives"
    hold = next(a for a in at[3.0].active if a.prop == "dock_2")
    assert (hold.t_int, hold.a, hold.b) == (3.0, 0.0, 4.0), "held over [3, 7]"
    assert "dock_2" in props_of(at[6.9], "r1")
    assert props_of(at[7.2], "r1") == set(), "the stay is over"
    assert not any(plan.feedback for plan in plans)


def test_leaving_during_the_stay_violates_it(planner_for) -> None:
    mission = parse_mission_text(NESTED_MISSION.format(
        item="dock: F[0,10] G[0,4] dist(r1, [2, 0]) < 0.5"))
    planner = planner_for(mission, disk_oracle)
    plans = run(planner, mission, [(0.0, (2.0, 0.0)), (2.0, (0.0, 0.0))], 6.0)
    kinds = [(plan.t, record.kind) for plan in plans for record in plan.feedback]
    assert kinds == [(2.0, FeedbackKind.SPEC_VIOLATED)]


def test_a_hold_whose_window_has_ended_does_not_block_a_later_goal(planner_for) -> None:
    mission = parse_mission_text(
        "name: later\nrobots:\n"
        "  r1: {model: holonomic, start: [-1, -1, 0], max_speed: [1, 1, 1]}\n"
        "spec: |\n  dock: G[0,25] dist(r1, [-1, -1]) < 0.3\n"
        "  later: F[26,40] dist(r1, [1.5, -1.5]) < 0.3\n"
    )
    planner = planner_for(mission, disk_oracle)
    x = state_of(mission)
    assert "dock" in props_of(planner.step(0.0, x, {}), "r1")
    assert "later" not in props_of(planner.step(20.0, x, {}), "r1")
    assert props_of(planner.step(25.5, x, {}), "r1") == {"later"}


def test_a_goal_waits_for_a_stay_only_while_it_lasts(planner_for) -> None:
    mission = parse_mission_text(NESTED_MISSION.format(
        item="dock: F[0,10] G[0,4] dist(r1, [2, 0]) < 0.5\n"
             "  other: F[0,30] dist(r1, [-2, 0]) < 0.5"))
    planner = planner_for(mission, disk_oracle)
    plans = run(planner, mission, [(0.0, (0.0, 0.0)), (3.0, (2.0, 0.0))], 8.0)
    at = {plan.t: plan for plan in plans}
    assert props_of(at[5.0], "r1") == {"dock_2"}, "the stay [3, 7] comes first"
    assert props_of(at[7.5], "r1") == {"other"}, "then the other goal, not at 10 + 4 s"


def test_a_planner_restored_mid_stay_and_mid_patrol_plans_the_same(planner_for) -> None:
    """A restarted base station continues from its journal: the stay's hold and the patrol's
    open instants come back with it."""
    mission = parse_mission_text(NESTED_MISSION.format(
        item="dock: F[0,10] G[0,4] dist(r1, [2, 0]) < 0.5\n"
             "  patrol: G[0,20] F[0,9] dist(r1, [0, 0]) < 0.5"))
    before = planner_for(mission, disk_oracle)
    run(before, mission, [(0.0, (0.0, 0.0)), (3.0, (2.0, 0.0))], 5.0)
    snapshot = json.loads(json.dumps(before.snapshot()))
    after = planner_for(mission, disk_oracle)
    after.restore(snapshot)
    x = state_of(mission, r1=(2.0, 0.0, 0.0))
    assert after.step(5.1, x, {}).active == before.step(5.1, x, {}).active
    assert props_of(after.step(5.2, x, {}), "r1") == {"dock_2"}, "the stay [3, 7] goes on"
    patrol = next(a for a in after.step(7.5, x, {}).active if a.prop == "patrol")
    assert patrol.t_int + patrol.b == pytest.approx(12.0), \
        "then the patrol, due 9 s after its oldest open instant (3 s, from before the restart)"


def test_a_condition_written_like_another_items_goal_is_the_same_predicate(planner_for) -> None:
    """The abstraction keeps one copy of a predicate written twice; the planner used to look
    the condition's copy up by its position and fail to build."""
    mission = parse_mission_text(NESTED_MISSION.format(
        item="go: F[0,10] dist(r1, [1, 0]) < 0.3\n"
             "  back: G(dist(r1, [1, 0]) < 0.3 | r1.y > 5 -> F[0,8] dist(r1, [0, 0]) < 0.3)"))
    planner = planner_for(mission, disk_oracle)
    assert props_of(planner.step(0.0, state_of(mission), {}), "r1") == {"go"}
    arrived = planner.step(0.1, state_of(mission, r1=(1.0, 0.0, 0.0)), {})
    assert props_of(arrived, "r1") == {"back_2"}, "the condition held: back to [0, 0]"


# --- deadline_missed agrees with the verdict -----------------------------------------------

GRAZED_GOAL = """\
name: grazed
robots:
  r1: {model: holonomic, start: [0, 0, 0], max_speed: [0.5, 0.5, 0.5]}
spec: |
  goal: F[0,4] dist(r1, [2, 0]) < 0.5
"""


def _missed_and_verdict(planner_for, poses_s: list[tuple[float, float, float]]
                        ) -> tuple[list[FeedbackRecord], bool]:
    """Run the base's planner on robot states (sent at s, x m, arriving at the base at t) and
    `evaluate` on the same states at their own times: the base's deadline_missed records and
    the verdict."""
    mission = parse_mission_text(GRAZED_GOAL)
    planner = planner_for(mission, trusting_oracle)
    missed = []
    by_arrival = sorted(poses_s, key=lambda pose: pose[2])
    pose, pose_t = np.zeros(3), {}
    for step in range(61):
        t = 0.1 * step
        for sent_s, x_m, arrival_s in by_arrival:
            if arrival_s <= t + 1e-9:
                pose, pose_t = np.array([x_m, 0.0, 0.0]), {"r1": sent_s}
        plan = planner.step(t, pose, {}, pose_t)
        missed += [record for record in plan.feedback
                   if record.kind == FeedbackKind.DEADLINE_MISSED]
    times = np.array([sent_s for sent_s, _, _ in poses_s])
    states = np.array([[x_m, 0.0, 0.0] for _, x_m, _ in poses_s])
    verdict = evaluate(mission, Trace(times_s=times, states=states, events={}))
    return missed, verdict.items["goal"].satisfied


def test_a_goal_met_inside_the_arrival_margin_is_not_reported_missed(planner_for) -> None:
    # h = 0.02 m at 3 s: met by the spec (verify), short of the planner's 0.05 m arrival margin
    states = [(0.1 * k, min(0.1 * k * 0.5, 1.52), 0.1 * k) for k in range(61)]
    missed, satisfied = _missed_and_verdict(planner_for, states)
    assert satisfied
    assert missed == []


def test_a_goal_met_just_before_the_deadline_but_heard_after_it_is_not_missed(planner_for
                                                                               ) -> None:
    # inside at 3.9 s (deadline 4 s), every state reaching the base 0.3 s after it was sent
    states = [(0.1 * k, 0.0 if k < 39 else 1.8, 0.1 * k + 0.3) for k in range(61)]
    missed, satisfied = _missed_and_verdict(planner_for, states)
    assert satisfied
    assert missed == []


def test_a_goal_never_met_is_reported_missed_once(planner_for) -> None:
    states = [(0.1 * k, 1.4, 0.1 * k + 0.3) for k in range(61)]
    missed, satisfied = _missed_and_verdict(planner_for, states)
    assert not satisfied
    assert len(missed) == 1 and missed[0].items == ("goal",)
    assert 4.0 < missed[0].t <= 4.0 + 0.3 + 0.1 + 1e-9, "reported once the states are late"

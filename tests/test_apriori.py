"""A-priori feedback: conflicting CBFs, inadmissible events, realizability, deadlines (Sec. V)."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from eventstl.base_station.apriori import apriori_feedback, timing_feedback
from eventstl.base_station.automaton import build_product
from eventstl.base_station.compatibility import CompatibilityChecker, compatibility_oracle
from eventstl.feedback import Feedback, Severity
from eventstl.geometry import REACH_MARGIN_M, Disk, disk_region_point
from eventstl.spec.abstraction import abstract
from eventstl.spec.mission import load_mission, parse_mission_text

EXAMPLES = Path(__file__).resolve().parent.parent / "examples"

ROBOTS = """\
  r1: {model: create2, start: [0, 0, 0]}
  r2: {model: holonomic, start: [1, 0, 0], max_speed: [0.5, 0.5, 0.5]}
  r3: {model: holonomic, start: [2, 0, 0], max_speed: [0.5, 0.5, 0.5]}
"""


def mission_text(spec: str) -> str:
    body = "".join(f"  {line.strip()}\n" for line in spec.strip().splitlines())
    return f"name: t\nevents: [alarm]\nrobots:\n{ROBOTS}spec: |\n{body}"


def feedback_for(spec: str, tmp_path: Path, monolithic: bool = False) -> list[Feedback]:
    mission = parse_mission_text(mission_text(spec))
    abstraction = abstract(mission)
    product = build_product(abstraction, tmp_path, monolithic=monolithic)
    return apriori_feedback(mission, abstraction, product)


def example_feedback(name: str, tmp_path: Path, monolithic: bool = False) -> list[Feedback]:
    mission = load_mission(EXAMPLES / f"paper_{name}.yaml")
    abstraction = abstract(mission)
    product = build_product(abstraction, tmp_path, monolithic=monolithic)
    return apriori_feedback(mission, abstraction, product)


def of_kind(feedback: list[Feedback], kind: str) -> list[Feedback]:
    return [entry for entry in feedback if entry.kind == kind]


# --- (1) conflicts --------------------------------------------------------------------------


def test_physical_demo_warns_that_psi1_and_psi3_conflict_when_alarm_comes_first(
    tmp_path: Path,
) -> None:
    feedback = example_feedback("physical", tmp_path)
    (conflict,) = of_kind(feedback, "conflict")
    assert conflict.items == ("psi1", "psi3")
    assert conflict.robots == ("r1",)
    assert conflict.events == ("alarm",)
    assert conflict.data["exact"] is True
    # psi1's and psi3's automata: 4 + 3 edges, 3 of which ask for psi1 or psi3
    assert 0 < conflict.data["transitions"] < conflict.data["of"] == 7
    assert conflict.message.startswith(
        "psi1 and psi3 may conflict: r1 cannot be within 0.5 of [-2, 1] and within 0.5 of "
        "[0, -1] at once; this arises if alarm is sensed before psi1 is met"
    )
    assert not of_kind(feedback, "inadmissible_events")
    assert not of_kind(feedback, "timing")


def test_four_robot_example_warns_about_approach_before_reach1_or_reach3(tmp_path: Path) -> None:
    feedback = example_feedback("multi", tmp_path)
    conflicts = of_kind(feedback, "conflict")
    assert [c.items for c in conflicts] == [("reach1", "approach1"), ("reach3", "approach3")]
    assert [c.robots for c in conflicts] == [("r1",), ("r3",)]
    for conflict, goal in zip(conflicts, ("reach1", "reach3"), strict=True):
        assert f"this arises if approach is sensed before {goal} is met" in conflict.message
    # headings and positions, r2/r4 sharing a goal 0.3 apart: no other conflict
    assert not of_kind(feedback, "timing")
    assert not of_kind(feedback, "inadmissible_events")


def test_single_robot_example_has_nothing_to_warn_about(tmp_path: Path) -> None:
    feedback = example_feedback("single", tmp_path)
    assert [entry.kind for entry in feedback] == ["realizability"]
    assert feedback[0].severity == "info"


def test_inside_one_disk_and_outside_a_disk_containing_it(tmp_path: Path) -> None:
    feedback = feedback_for(
        "psi1: F[0,10] dist(r1, [0, 0]) < 0.5\npsi2: G[0,20] dist(r1, [0.2, 0]) > 2", tmp_path
    )
    (conflict,) = of_kind(feedback, "conflict")
    assert conflict.items == ("psi1", "psi2") and conflict.data["exact"] is True
    assert "farther than 2 from [0.2, 0]" in conflict.message
    assert "whenever psi1 is pursued while psi2 must hold" in conflict.message
    # the windows nest, so the abstract spec itself cannot be met
    (verdict,) = of_kind(feedback, "realizability")
    assert verdict.data["realizable"] is False and verdict.severity == "warning"


def test_two_robots_disks_too_close_for_their_separation(tmp_path: Path) -> None:
    feedback = feedback_for(
        "a: F[0,10] dist(r1, [0, 0]) < 0.2\n"
        "b: F[0,10] dist(r2, [0.1, 0]) < 0.2\n"
        "s: G[0,20] dist(r1, r2) > 1",
        tmp_path,
    )
    (conflict,) = of_kind(feedback, "conflict")
    assert conflict.items == ("a", "b", "s") and conflict.data["exact"] is True
    assert "are at most 0.5 apart, so they cannot stay more than 1 apart" in conflict.message


def test_overlapping_disks_and_a_feasible_separation_do_not_conflict(tmp_path: Path) -> None:
    feedback = feedback_for(
        "a: F[0,10] dist(r1, [0, 0]) < 1\n"
        "b: G(alarm -> F[0,10] dist(r1, [1.5, 0]) < 1)\n"
        "c: F[0,10] dist(r2, [0.1, 0]) < 0.6\n"
        "s: G[0,20] dist(r1, r2) > 1",
        tmp_path,
    )
    assert not of_kind(feedback, "conflict")


def test_general_predicates_without_a_common_state_possibly_conflict(tmp_path: Path) -> None:
    feedback = feedback_for("a: F[0,10] r1.x > 2\nb: G(alarm -> F[0,5] r1.x + 0 < 1)", tmp_path)
    (conflict,) = of_kind(feedback, "conflict")
    assert conflict.items == ("a", "b") and conflict.data["exact"] is False
    assert "no state was found where r1.x > 2 and r1.x + 0 < 1 all hold" in conflict.message


def test_general_predicates_with_a_common_state_do_not_conflict(tmp_path: Path) -> None:
    feedback = feedback_for(
        "a: F[0,10] r1.x > 0.5\n"
        "b: G(alarm -> F[0,5] r1.y * r1.x < -1)\n"
        "c: F[0,10] dist(r1, [1, 0]) < 2\n"
        "d: G(alarm -> F[0,5] abs(abs(r1.theta) - pi) < 0.1)",
        tmp_path,
    )
    assert not of_kind(feedback, "conflict")


@pytest.mark.parametrize(("separation", "conflicting"), [(0.55, True), (0.45, False)])
def test_three_robots_in_one_disk_conflict_only_jointly(
    separation: float, conflicting: bool, tmp_path: Path
) -> None:
    # pairs fit (diameter 0.6) either way; three fit iff the separation is below the side of
    # the inscribed equilateral triangle, 0.3 * sqrt(3) = 0.52
    feedback = feedback_for(
        "a: F[0,10] dist(r1, [0, 0]) < 0.3\n"
        "b: F[0,10] dist(r2, [0, 0]) < 0.3\n"
        "c: F[0,10] dist(r3, [0, 0]) < 0.3\n"
        f"s: G[0,30] (dist(r1, r2) > {separation} & dist(r1, r3) > {separation} & "
        f"dist(r2, r3) > {separation})",
        tmp_path,
    )
    conflicts = of_kind(feedback, "conflict")
    if conflicting:
        (conflict,) = conflicts
        assert conflict.items == ("a", "b", "c", "s") and conflict.data["exact"] is False
        assert conflict.propositions == ("a", "b", "c", "s_1", "s_2", "s_3")
    else:
        assert conflicts == []


def test_the_oracle_answers_the_planner_for_sets_of_propositions() -> None:
    mission = load_mission(EXAMPLES / "paper_physical.yaml")
    compatible = compatibility_oracle(mission, abstract(mission))
    assert compatible(frozenset({"psi1", "psi2", "psi4"}))
    assert not compatible(frozenset({"psi1", "psi3"}))
    assert not compatible(frozenset({"psi1", "psi2", "psi3", "psi4"}))
    assert compatible(frozenset())


def test_conflicts_in_reports_every_separate_conflict_of_a_set() -> None:
    mission = load_mission(EXAMPLES / "paper_multi.yaml")
    abstraction = abstract(mission)
    checker = CompatibilityChecker(mission, abstraction)
    conflicts = checker.conflicts_in(abstraction.controllable)
    assert sorted(c.propositions for c in conflicts) == [
        ("reach1", "approach1"),
        ("reach3", "approach3"),
    ]
    assert all(c.exact for c in conflicts)
    assert checker.conflicts_in(["reach1", "reach2", "reach3", "reach4", "align2"]) == []


disk_strategy = st.builds(
    Disk,
    robot=st.just("r1"),
    center=st.tuples(st.floats(-2, 2), st.floats(-2, 2)),
    radius=st.floats(0.1, 2),
    inside=st.booleans(),
)


@settings(max_examples=200, deadline=None)
@given(st.lists(disk_strategy, min_size=1, max_size=4))
def test_disk_regions_are_decided_exactly(disks: list[Disk]) -> None:
    point = disk_region_point(disks)
    if point is not None:
        for disk in disks:
            distance = math.dist(point, disk.center)
            assert (
                (distance <= disk.radius + 1e-6)
                if disk.inside
                else (distance >= disk.radius - 1e-6)
            )
        return
    # no point: a grid finds none with a margin either
    step = 0.02
    axis = np.arange(-5.0, 5.0 + step, step)
    xs, ys = np.meshgrid(axis, axis)
    inside_all = np.ones_like(xs, dtype=bool)
    for disk in disks:
        distance = np.hypot(xs - disk.center[0], ys - disk.center[1])
        if disk.inside:
            inside_all &= distance < disk.radius - step
        else:
            inside_all &= distance > disk.radius + step
    assert not inside_all.any()


# --- (2) inadmissible events, (3) realizability ---------------------------------------------


def test_an_event_that_forces_conflicting_holds_is_inadmissible(tmp_path: Path) -> None:
    feedback = feedback_for(
        "p: G(alarm -> G dist(r1, [0, 0]) < 0.5)\nq: G dist(r1, [5, 5]) < 0.5", tmp_path
    )
    (inadmissible,) = of_kind(feedback, "inadmissible_events")
    assert inadmissible.severity == "warning"
    assert inadmissible.data["inputs"] == "alarm"
    assert inadmissible.events == ("alarm",)
    assert inadmissible.items == ("p", "q")
    assert inadmissible.message.startswith("if alarm is sensed in automaton state")
    assert "only transitions that need p and q together, which conflict" in inadmissible.message
    (verdict,) = of_kind(feedback, "realizability")
    assert verdict.data["realizable"] is False
    assert "G !(p & q)" in verdict.data["formula"]


def test_events_a_reaction_can_always_follow_are_admissible(tmp_path: Path) -> None:
    feedback = feedback_for(
        "p: G(alarm -> F[0,5] dist(r1, [0, 0]) < 0.5)\nq: F[0,9] dist(r1, [5, 5]) < 0.5", tmp_path
    )
    assert not of_kind(feedback, "inadmissible_events")
    (verdict,) = of_kind(feedback, "realizability")
    assert verdict.data["realizable"] is True and verdict.severity == "info"
    assert verdict.data["time_s"] >= 0.0


# --- (4) timing --------------------------------------------------------------------------------


TIMING_SPEC = """
far: F[0,{far}] dist(r1, [5, 5]) < 0.5
turn: F[0,{turn}] abs(abs(r2.theta) - pi) < 0.1
home: F[0,15] dist(r1, [-2, 1]) < 0.5
react: G(alarm -> F[0,{react}] dist(r1, [0, -1]) < 0.5)
spin: G(alarm -> F[0,{spin}] abs(abs(r3.theta) - pi) < 0.1)
"""


def timing_for(**deadlines: float) -> dict[str, Feedback]:
    mission = parse_mission_text(mission_text(TIMING_SPEC.format(**deadlines)))
    return {entry.items[0]: entry for entry in timing_feedback(mission, abstract(mission))}


def test_goals_out_of_reach_before_their_deadlines() -> None:
    late = timing_for(far=2, turn=2, react=3, spin=5)
    assert sorted(late) == ["far", "react", "spin", "turn"]
    # r1 (a Create 2, 0.5 m/s) from [0, 0] to within 0.5 of [5, 5], the arrival margin inside
    assert late["far"].data["needed_s"] == pytest.approx(
        (math.hypot(5, 5) - 0.5 + REACH_MARGIN_M) / 0.5)
    assert "from its start" in late["far"].message
    # r2 turns at 0.5 rad/s from heading 0 to within 0.1 of pi
    assert late["turn"].data["needed_s"] == pytest.approx((math.pi - 0.1) / 0.5, abs=0.01)
    # after the alarm r1 may be anywhere in far's region: its far side is 7.81 m from react's
    expected = (math.hypot(5, 6) + 0.5 - 0.5 + REACH_MARGIN_M) / 0.5
    assert late["react"].data["needed_s"] == pytest.approx(expected)
    assert "far side of far's region" in late["react"].message
    assert "after alarm" in late["react"].message
    # a triggered heading goal may start from the worst heading, 0
    assert late["spin"].data["needed_s"] == pytest.approx((math.pi - 0.1) / 0.5, abs=0.01)


def test_goals_within_reach_are_not_reported() -> None:
    assert timing_for(far=14, turn=6.5, react=16, spin=6.5) == {}


def test_feedback_records_are_json_ready(tmp_path: Path) -> None:
    for entry in example_feedback("physical", tmp_path):
        data = entry.to_dict()
        assert json.loads(json.dumps(data)) == data
        assert set(data) == {
            "kind",
            "severity",
            "items",
            "robots",
            "propositions",
            "events",
            "message",
            "data",
        }


AGREEMENT_SPECS = [
    "psi1: F[0,10] dist(r1, [0, 0]) < 0.5\npsi2: G[0,20] dist(r1, [0.2, 0]) > 2",
    "a: F[0,10] dist(r1, [0, 0]) < 0.2\nb: F[0,10] dist(r2, [0.1, 0]) < 0.2\n"
    "s: G[0,20] dist(r1, r2) > 1",
    "a: F[0,10] r1.x > 2\nb: G(alarm -> F[0,5] r1.x + 0 < 1)",
    "p: G(alarm -> G dist(r1, [0, 0]) < 0.5)\nq: G dist(r1, [5, 5]) < 0.5",
    "p: G(alarm -> F[0,5] dist(r1, [0, 0]) < 0.5)\nq: F[0,9] dist(r1, [5, 5]) < 0.5",
    "a: F[0,10] dist(r1, [0, 0]) < 0.3\nb: F[0,10] dist(r2, [0, 0]) < 0.3\n"
    "c: F[0,10] dist(r3, [0, 0]) < 0.3\n"
    "s: G[0,30] (dist(r1, r2) > 0.55 & dist(r1, r3) > 0.55 & dist(r2, r3) > 0.55)",
]


@pytest.mark.parametrize("spec", AGREEMENT_SPECS)
def test_components_find_what_the_one_automaton_finds(spec: str, tmp_path: Path) -> None:
    def findings(feedback: list[Feedback]) -> list[tuple[str, tuple[str, ...], object]]:
        return [(entry.kind, entry.items, entry.data.get("realizable")) for entry in feedback]

    components = feedback_for(spec, tmp_path / "components")
    monolithic = feedback_for(spec, tmp_path / "monolithic", monolithic=True)
    assert findings(components) == findings(monolithic)


# --- the nested forms ------------------------------------------------------------------------


def test_patrols_too_far_apart_are_late_and_sequenced_not_unrealizable(tmp_path: Path) -> None:
    feedback = feedback_for("""
        east: G[0,20] F[0,4] dist(r1, [1.5, 0]) < 0.3
        west: G[0,20] F[0,4] dist(r1, [-1.5, 0]) < 0.3
    """, tmp_path)
    late = {entry.items[0]: entry for entry in of_kind(feedback, "timing")}
    assert set(late) == {"east", "west"}
    assert late["east"].data["needed_s"] > 6.0  # 3 m from the far side of west at 0.5 m/s
    assert "but has 4 s after each instant of [0, 20] s" in late["east"].message
    (conflict,) = of_kind(feedback, "conflict")
    assert "meeting them one after the other avoids it" in conflict.message
    (realizable,) = of_kind(feedback, "realizability")
    assert realizable.severity == "info"


def test_a_stay_that_ends_before_a_later_goal_does_not_conflict_with_it(tmp_path: Path) -> None:
    apart = feedback_for("""
        dock: F[0,10] G[0,5] dist(r1, [-1, -1]) < 0.3
        later: F[16,30] dist(r1, [1.5, -1.5]) < 0.3
    """, tmp_path)
    assert of_kind(apart, "conflict") == []
    overlapping = feedback_for("""
        dock: F[0,10] G[0,5] dist(r1, [-1, -1]) < 0.3
        later: F[14,30] dist(r1, [1.5, -1.5]) < 0.3
    """, tmp_path)
    (conflict,) = of_kind(overlapping, "conflict")
    assert conflict.items == ("dock", "later")


def test_parts_of_one_item_that_conflict_are_to_be_met_in_turn(tmp_path: Path) -> None:
    """Two goals of r1 joined by '&' in one item are two components: their conflict is one
    of pursuing them at once, not an item that can never hold."""
    spec = "both: F[0,20] dist(r1, [1, 0]) < 0.3 & F[0,20] dist(r1, [-1, 0]) < 0.3"
    (conflict,) = of_kind(feedback_for(spec, tmp_path / "parts"), "conflict")
    assert conflict.severity == Severity.WARNING and conflict.items == ("both",)
    assert "the parts of both joined by '&' may conflict" in conflict.message
    assert "meeting them one after the other avoids it" in conflict.message
    (one,) = of_kind(feedback_for(spec, tmp_path / "one", monolithic=True), "conflict")
    assert one.severity == Severity.INFO and "never hold" not in one.message


def test_alternatives_of_a_hold_that_exclude_each_other_are_no_warning(tmp_path: Path) -> None:
    feedback = feedback_for("zone: G[0,30] (dist(r1, [-1, 0]) < 0.5 | dist(r1, [1, 1]) < 0.5)",
                            tmp_path)
    (conflict,) = of_kind(feedback, "conflict")
    assert conflict.severity == Severity.INFO and "the planner keeps to them" in conflict.message
    assert not [entry for entry in feedback if entry.severity == Severity.WARNING]

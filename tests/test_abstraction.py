"""STL -> LTL abstraction: propositions, names, LTL text, spec hash (paper Sec. V-A)."""

from __future__ import annotations

import math
from pathlib import Path

import pytest
import spot
from hypothesis import given
from hypothesis import strategies as st

from eventstl.spec.abstraction import (
    COND,
    HOLD,
    REACH,
    AfterReach,
    EveryInstant,
    Once,
    abstract,
    spot_ap,
)
from eventstl.spec.ast import Conj, EventAnd, EventNot, EventRef
from eventstl.spec.errors import MissionError
from eventstl.spec.mission import load_mission, parse_mission_text

EXAMPLES = Path(__file__).resolve().parent.parent / "examples"


def mission(spec: str, events: str = "[alarm, door]") -> object:
    text = (
        "name: t\n"
        f"events: {events}\n"
        "robots:\n"
        "  r1: {model: holonomic, start: [0, 0, 0], max_speed: [1, 1, 1]}\n"
        "  r2: {model: holonomic, start: [1, 0, 0], max_speed: [1, 1, 1]}\n"
        "spec: |\n" + "".join(f"  {line}\n" for line in spec.strip().splitlines())
    )
    return parse_mission_text(text)


def summary(abstraction) -> list[tuple[str, str, str, float, float, tuple[str, ...]]]:
    return [(p.name, p.item, p.kind, p.a, p.b, p.robots) for p in abstraction.propositions]


def test_four_robot_example_has_sixteen_propositions_and_events() -> None:
    abstraction = abstract(load_mission(EXAMPLES / "paper_multi.yaml"))
    reach = [
        ("reach1", "reach1", REACH, 0.0, 10.0, ("r1",)),
        ("reach2", "reach2", REACH, 5.0, 15.0, ("r2",)),
        ("reach3", "reach3", REACH, 0.0, 10.0, ("r3",)),
        ("reach4", "reach4", REACH, 0.0, 10.0, ("r4",)),
    ]
    pairs = [("r1", "r2"), ("r1", "r3"), ("r1", "r4"), ("r2", "r3"), ("r2", "r4"), ("r3", "r4")]
    apart = [(f"apart_{k}", "apart", HOLD, 0.0, 30.0, pair) for k, pair in enumerate(pairs, 1)]
    reactions = [
        ("approach1", "approach1", REACH, 0.0, 10.0, ("r1",)),
        ("approach3", "approach3", REACH, 0.0, 10.0, ("r3",)),
        ("align2", "align2", REACH, 0.0, 10.0, ("r2",)),
        ("align4", "align4", REACH, 0.0, 10.0, ("r4",)),
    ]
    assert summary(abstraction) == reach + apart + reactions
    assert abstraction.events == ("approach", "align")
    assert len(abstraction.propositions) + len(abstraction.events) == 16
    assert len(abstraction.predicates) == 14
    assert abstraction.ltl == (
        "F reach1 & F reach2 & F reach3 & F reach4 & (G apart_1 & G apart_2 & G apart_3 & "
        "G apart_4 & G apart_5 & G apart_6) & G(approach -> F approach1) & "
        "G(approach -> F approach3) & G(align -> F align2) & G(align -> F align4)"
    )
    assert abstraction.proposition("approach1").trigger == EventRef("approach")
    assert abstraction.proposition("reach1").trigger is None
    assert abstraction.controllable == tuple(p.name for p in abstraction.propositions)
    assert abstraction.uncontrollable == ("approach", "align")
    assert abstraction.predicate_text(abstraction.proposition("apart_6")) == "dist(r3, r4) > 0.3"


def test_physical_and_single_examples() -> None:
    physical = abstract(load_mission(EXAMPLES / "paper_physical.yaml"))
    assert physical.ltl == "F psi1 & F psi2 & G(alarm -> F psi3) & G psi4"
    assert summary(physical) == [
        ("psi1", "psi1", REACH, 0.0, 15.0, ("r1",)),
        ("psi2", "psi2", REACH, 1.0, 16.0, ("r2",)),
        ("psi3", "psi3", REACH, 0.0, 10.0, ("r1",)),
        ("psi4", "psi4", HOLD, 0.0, 25.0, ("r1", "r2")),
    ]
    single = abstract(load_mission(EXAMPLES / "paper_single.yaml"))
    assert single.ltl == "G(alarm -> F psi1)"
    assert summary(single) == [("psi1", "psi1", REACH, 0.0, 10.0, ("r1",))]


def test_until_condition_nesting_disjunction_and_event_expressions() -> None:
    abstraction = abstract(
        mission(
            """
            u: dist(r1, [0, 0]) < 3 U[2,10] dist(r1, [2, 2]) < 0.5
            c: G(dist(r1, r2) < 1 -> F[0,5] dist(r2, [4, 4]) < 0.5)
            n: G(alarm -> G(door -> F[0,5] dist(r1, [1, 1]) < 0.5 & G[0,3] r2.x > 0))
            o: F[0,5] dist(r1, [1, 1]) < 0.5 | F[1,6] dist(r2, [1, 1]) < 0.5
            e: G(alarm & !door -> F[0,4] (dist(r1, [1, 1]) < 0.5 & dist(r2, [3, 3]) < 0.5))
            """
        )
    )
    assert abstraction.ltl == (
        "(u_1 U u_2) & G(c_1 -> F c_2) & "
        "(G(alarm -> G(door -> F n_1)) & G(alarm -> G(door -> G n_2))) & "
        "(F o_1 | F o_2) & G((alarm & !door) -> F e)"
    )
    assert summary(abstraction) == [
        ("u_1", "u", HOLD, 2.0, 10.0, ("r1",)),
        ("u_2", "u", REACH, 2.0, 10.0, ("r1",)),
        ("c_1", "c", COND, 0.0, 0.0, ("r1", "r2")),
        ("c_2", "c", REACH, 0.0, 5.0, ("r2",)),
        ("n_1", "n", REACH, 0.0, 5.0, ("r1",)),
        ("n_2", "n", HOLD, 0.0, 3.0, ("r2",)),
        ("o_1", "o", REACH, 0.0, 5.0, ("r1",)),
        ("o_2", "o", REACH, 1.0, 6.0, ("r2",)),
        ("e", "e", REACH, 0.0, 4.0, ("r1", "r2")),
    ]
    condition = abstraction.proposition("c_2").trigger
    assert isinstance(condition, Conj) and condition.preds[0].text == "dist(r1, r2) < 1"
    # the innermost antecedent starts the window of a nested item, once the outer one held
    assert abstraction.proposition("n_1").trigger == Once(EventRef("door"), (EventRef("alarm"),))
    assert abstraction.proposition("e").trigger == EventAnd(
        EventRef("alarm"), EventNot(EventRef("door"))
    )
    # COND propositions are read like events, never steered
    assert "c_1" not in abstraction.controllable
    assert abstraction.uncontrollable == ("alarm", "door", "c_1")
    # the same predicate in three items is compiled once
    shared = abstraction.proposition("n_1").predicates
    assert abstraction.proposition("o_1").predicates == shared
    assert abstraction.proposition("e").predicates[0] == shared[0]
    assert len(abstraction.predicates) == 8
    # Spot reads the LTL with exactly these propositions
    aps = {str(ap) for ap in spot.atomic_prop_collect(spot.formula(abstraction.ltl))}
    assert aps == {p.name for p in abstraction.propositions} | {"alarm", "door"}


def test_predicates_are_compiled_for_the_mission_robots() -> None:
    abstraction = abstract(mission("F[0,5] dist(r2, [1, 1]) < 0.5"))
    (compiled,) = abstraction.predicates
    assert compiled.robots == ("r2",)
    assert compiled.value([0.0, 0.0, 0.0, 1.0, 1.25, 0.0]) == pytest.approx(0.25)


def test_proposition_names_that_clash_are_refused_with_the_item_position() -> None:
    with pytest.raises(MissionError) as failure:
        abstract(mission("a: G[0,5] (r1.x > 0 & r2.x > 0)\na_1: F[0,5] r1.y > 1"))
    assert "a_1" in failure.value.message
    assert failure.value.line == 8


def test_spec_hash_follows_the_abstract_spec_not_the_layout() -> None:
    base = abstract(mission("F[0,10] dist(r1, [3, 1]) < 0.5\nG(alarm -> F[0,5] r2.x > 1)"))
    relaid = abstract(
        mission("# a comment\nF[0,10]   dist(r1,[3,1]) < 0.5\nG(alarm -> F[0,5] r2.x > 1)")
    )
    moved = abstract(mission("F[0,10] dist(r1, [3, 2]) < 0.5\nG(alarm -> F[0,5] r2.x > 1)"))
    retimed = abstract(mission("F[0,11] dist(r1, [3, 1]) < 0.5\nG(alarm -> F[0,5] r2.x > 1)"))
    retriggered = abstract(mission("F[0,10] dist(r1, [3, 1]) < 0.5\nG(door -> F[0,5] r2.x > 1)"))
    assert base.spec_hash == relaid.spec_hash
    hashes = {base.spec_hash, moved.spec_hash, retimed.spec_hash, retriggered.spec_hash}
    assert len(hashes) == 4


def test_proposition_lookup() -> None:
    abstraction = abstract(mission("G[0,5] (r1.x > 0 & r2.x > 0)"))
    assert [p.name for p in abstraction.item_propositions("psi1")] == ["psi1_1", "psi1_2"]
    with pytest.raises(KeyError):
        abstraction.proposition("psi1")


@given(st.from_regex(r"[A-Za-z_][A-Za-z0-9_]{0,6}", fullmatch=True))
def test_spot_reads_every_identifier_as_that_proposition(name: str) -> None:
    formula = spot.formula(spot_ap(name))
    assert formula.kind() == spot.op_ap
    assert formula.ap_name() == name


def test_a_patrol_is_one_reach_armed_at_every_instant_of_its_window() -> None:
    abstraction = abstract(mission("patrol: G[0,40] F[2,12] dist(r1, [1.5, 0]) < 0.3"))
    assert summary(abstraction) == [("patrol", "patrol", REACH, 2.0, 12.0, ("r1",))]
    assert abstraction.propositions[0].trigger == EveryInstant(0.0, 40.0)
    assert abstraction.ltl == "G F patrol"
    assert abstraction.span(abstraction.propositions[0]) == (2.0, 52.0)


def test_reach_then_stay_is_a_reach_and_one_hold_per_predicate_started_by_it() -> None:
    abstraction = abstract(mission("dock: F[0,15] G[1,10] (r1.x > 1 & r1.y < 2)"))
    assert summary(abstraction) == [
        ("dock_1", "dock", REACH, 1.0, 16.0, ("r1",)),
        ("dock_2", "dock", HOLD, 0.0, 9.0, ("r1",)),
        ("dock_3", "dock", HOLD, 0.0, 9.0, ("r1",)),
    ]
    assert {p.trigger for p in abstraction.propositions[1:]} == {AfterReach("dock_1")}
    assert abstraction.ltl == "(F dock_1 & G dock_2 & G dock_3)"
    assert abstraction.span(abstraction.propositions[1]) == (1.0, 25.0)
    assert spot.formula(abstraction.ltl).is_ltl_formula()


def test_nested_forms_under_a_condition_are_opened_by_it() -> None:
    abstraction = abstract(mission(
        "exit: G(alarm -> F[0,10] G[0,5] dist(r1, [0, -1]) < 0.5)\n"
        "watch: G(alarm -> G[0,20] F[1,5] r2.x > 1)\n"
        "near: G(r1.x > 2 -> G F[0,5] r2.x > 1)"))
    exit_reach, exit_hold, watch, _, near = abstraction.propositions
    assert (exit_reach.kind, exit_reach.trigger, exit_reach.a, exit_reach.b) == (
        REACH, EventRef("alarm"), 0.0, 10.0)
    assert exit_hold.trigger == AfterReach("exit_1") and exit_hold.b == 5.0
    assert watch.trigger == EveryInstant(0.0, 20.0, EventRef("alarm"))
    assert (watch.a, watch.b) == (1.0, 5.0)
    assert near.trigger.after.preds[0].text == "r1.x > 2" and near.trigger.b == math.inf
    # The patrols' conditions live in their propositions: Spot's automaton of G(c -> G F p)
    # would guess that c never comes.
    assert abstraction.ltl == "G(alarm -> (F exit_1 & G exit_2)) & G F watch & G F near_2"
    assert [abstraction.span(prop) for prop in (exit_hold, watch)] == [None, None]
    assert [abstraction.antecedent(prop) for prop in (exit_hold, watch)] == [EventRef("alarm")] * 2


def test_the_top_level_conjuncts_of_an_item_are_its_parts() -> None:
    abstraction = abstract(mission(
        "p: G[0,40] F[0,12] r1.x > 1 & F[20,30] r1.y > 1 & (F[0,5] r2.x > 1 | F[0,5] r2.y > 1)\n"
        "q: G(alarm -> F[0,5] r1.x > 0 & F[0,5] r2.x > 0)"))
    assert [(part.item, part.ltl, part.propositions) for part in abstraction.parts] == [
        ("p", "G F p_1", ("p_1",)),
        ("p", "F p_2", ("p_2",)),
        ("p", "(F p_3 | F p_4)", ("p_3", "p_4")),
        ("q", "G(alarm -> F q_1)", ("q_1",)),
        ("q", "G(alarm -> F q_2)", ("q_2",)),
    ]
    assert abstraction.ltl == ("((G F p_1 & F p_2) & (F p_3 | F p_4)) & "
                                "(G(alarm -> F q_1) & G(alarm -> F q_2))")
    shared = abstract(mission("s: G(r1.x > 1 -> G[0,5] F[0,2] r2.x > 1 & F[0,9] r2.y > 1)"))
    assert [(part.ltl, part.propositions) for part in shared.parts] == [
        ("G F s_2", ("s_2",)), ("G(s_1 -> F s_3)", ("s_3",))], "the condition s_1 made once"


def test_eventually_of_alternatives_is_a_disjunction_of_reaches() -> None:
    abstraction = abstract(mission("either: F[0,15] (r1.x > 1 | r2.x > 1)"))
    assert abstraction.ltl == "(F either_1 | F either_2)"
    assert [p.robots for p in abstraction.propositions] == [("r1",), ("r2",)]

"""Büchi automaton from Spot: sizes, compiled labels against Spot's BDDs, cache, graph helpers."""

from __future__ import annotations

import itertools
import json
import re
from pathlib import Path

import pytest
import spot
from spot import buddy

from eventstl.base_station.automaton import (
    TRANSLATE_OPTIONS,
    TRANSLATE_XARGS,
    Automaton,
    Edge,
    build_automaton,
    default_cache_dir,
)
from eventstl.spec.abstraction import abstract
from eventstl.spec.mission import load_mission, parse_mission_text

EXAMPLES = Path(__file__).resolve().parent.parent / "examples"

MIXED_SPEC = """\
name: mixed
events: [alarm, door]
robots:
  r1: {model: holonomic, start: [0, 0, 0], max_speed: [1, 1, 1]}
  r2: {model: holonomic, start: [1, 0, 0], max_speed: [1, 1, 1]}
spec: |
  u: dist(r1, [0, 0]) < 3 U[0,10] dist(r1, [2, 2]) < 0.5
  c: G(dist(r1, r2) < 1 -> F[0,5] dist(r2, [4, 4]) < 0.5)
  n: G(alarm -> G(door -> F[0,5] dist(r1, [1, 1]) < 0.5))
  o: F[0,5] dist(r1, [1, 1]) < 0.5 | F[1,6] dist(r2, [1, 1]) < 0.5
"""


def example(name: str):
    return abstract(load_mission(EXAMPLES / f"paper_{name}.yaml"))


@pytest.fixture(scope="module")
def multi(tmp_path_factory: pytest.TempPathFactory) -> Automaton:
    return build_automaton(example("multi"), cache_dir=tmp_path_factory.mktemp("cache"))


MULTI = pytest.mark.xdist_group("automaton-multi")
"""The tests of `multi` share one xdist worker (`--dist loadgroup`): Spot builds it once."""


@MULTI
def test_four_robot_automaton_is_the_papers_size(multi: Automaton) -> None:
    # the paper's "281 states, 21,121 transitions" counts Spot's 280 / 21,120 plus one
    assert (multi.num_states, multi.num_edges) == (280, 21120)
    assert len(multi.ap_names) == 16
    assert multi.ap_names[-2:] == ("approach", "align")
    assert multi.event_mask == multi.mask(["approach", "align"])
    assert multi.controllable_mask == (1 << 14) - 1
    assert multi.condition_mask == 0
    assert multi.accepting and multi.accepting <= set(range(280))
    assert not multi.from_cache and multi.build_time_s > 0
    assert max(len(edge.cubes) for out in multi.edges for edge in out) <= 4
    assert all(edge.src == state for state in range(280) for edge in multi.edges_from(state))


@pytest.mark.parametrize("name", ["single", "physical"])
def test_small_examples(name: str, tmp_path: Path) -> None:
    automaton = build_automaton(example(name), cache_dir=tmp_path)
    expected = {"single": (2, 4), "physical": (8, 36)}[name]
    assert (automaton.num_states, automaton.num_edges) == expected


@pytest.mark.parametrize("source", ["physical", "mixed"])
def test_dropping_simulation_reductions_keeps_spots_default_automaton_size(source: str) -> None:
    abstraction = example(source) if source != "mixed" else abstract(parse_mission_text(MIXED_SPEC))
    default = spot.translate(abstraction.ltl, *TRANSLATE_OPTIONS)
    ours = spot.translate(abstraction.ltl, *TRANSLATE_OPTIONS, xargs=TRANSLATE_XARGS)
    assert (ours.num_states(), ours.num_edges()) == (default.num_states(), default.num_edges())
    assert ours.prop_state_acc().is_true()


@pytest.mark.parametrize("source", ["physical", "mixed"])
def test_compiled_cubes_agree_with_spots_bdd_labels(source: str, tmp_path: Path) -> None:
    abstraction = example(source) if source != "mixed" else abstract(parse_mission_text(MIXED_SPEC))
    automaton = build_automaton(abstraction, cache_dir=tmp_path)
    reference = spot.translate(abstraction.ltl, *TRANSLATE_OPTIONS, xargs=TRANSLATE_XARGS)
    bdd_dict = reference.get_dict()
    variables = {
        name: buddy.bdd_ithvar(bdd_dict.varnum(spot.formula.ap(name)))
        for name in automaton.ap_names
        if bdd_dict.has_registered_proposition(spot.formula.ap(name), reference)
    }
    assert reference.num_states() == automaton.num_states
    assert [reference.state_is_accepting(s) for s in range(reference.num_states())] == [
        s in automaton.accepting for s in range(automaton.num_states)
    ]
    names = list(variables)
    for state in range(reference.num_states()):
        ours = automaton.edges_from(state)
        theirs = list(reference.out(state))
        assert [(e.src, e.dst) for e in ours] == [(e.src, e.dst) for e in theirs]
        for edge, spot_edge in zip(ours, theirs, strict=True):
            for values in itertools.product((False, True), repeat=len(names)):
                point = buddy.bddtrue
                for name, value in zip(names, values, strict=True):
                    point &= variables[name] if value else buddy.bdd_not(variables[name])
                spot_allows = (spot_edge.cond & point) != buddy.bddfalse
                mask = automaton.mask(n for n, v in zip(names, values, strict=True) if v)
                assert automaton.edge_allows(edge, mask) == spot_allows


def test_labels_read_like_the_spec(tmp_path: Path) -> None:
    automaton = build_automaton(example("single"), cache_dir=tmp_path)
    labels = {(e.src, e.dst): e.label for out in automaton.edges for e in out}
    accepting = next(iter(automaton.accepting))
    waiting = 1 - accepting
    assert automaton.initial == accepting
    assert labels[(accepting, waiting)] in ("!psi1 & alarm", "alarm & !psi1")
    assert labels[(waiting, accepting)] == "psi1"
    alarm, psi1 = automaton.mask(["alarm"]), automaton.mask(["psi1"])
    (leave,) = [e for e in automaton.edges_from(accepting) if e.dst == waiting]
    assert automaton.edge_allows(leave, alarm)
    assert not automaton.edge_allows(leave, alarm | psi1)
    assert automaton.names(alarm | psi1) == ("psi1", "alarm")


def test_second_build_comes_from_the_cache_and_is_identical(tmp_path: Path) -> None:
    abstraction = example("physical")
    first = build_automaton(abstraction, cache_dir=tmp_path)
    second = build_automaton(abstraction, cache_dir=tmp_path)
    assert not first.from_cache and second.from_cache
    assert second.edges == first.edges
    assert (second.initial, second.accepting, second.ap_names) == (
        first.initial,
        first.accepting,
        first.ap_names,
    )
    other = build_automaton(example("single"), cache_dir=tmp_path)
    assert not other.from_cache
    assert len(list(tmp_path.glob("automaton-*.json"))) == 2


def test_use_cache_false_neither_reads_nor_writes(tmp_path: Path) -> None:
    automaton = build_automaton(example("single"), cache_dir=tmp_path, use_cache=False)
    assert not automaton.from_cache
    assert list(tmp_path.iterdir()) == []


def corrupt_variants(entry: dict) -> list[str]:
    variants = ["", "{not json", json.dumps([1, 2, 3]), json.dumps({**entry, "format": 99})]
    broken_edge = {**entry, "edges": [[0, entry["num_states"], 0]] + entry["edges"][1:]}
    float_state = {**entry, "initial": 0.0}
    bad_cube = {**entry, "labels": [[[[1, 1]], "x"]] + entry["labels"][1:]}
    missing = {key: value for key, value in entry.items() if key != "labels"}
    for variant in (broken_edge, float_state, bad_cube, missing):
        variants.append(json.dumps(variant))
    return variants


def test_a_corrupt_cache_entry_is_rebuilt_and_replaced(tmp_path: Path) -> None:
    abstraction = example("physical")
    good = build_automaton(abstraction, cache_dir=tmp_path)
    (path,) = tmp_path.glob("automaton-*.json")
    entry = json.loads(path.read_text())
    for text in corrupt_variants(entry):
        path.write_text(text)
        rebuilt = build_automaton(abstraction, cache_dir=tmp_path)
        assert not rebuilt.from_cache
        assert rebuilt.edges == good.edges
        assert build_automaton(abstraction, cache_dir=tmp_path).from_cache


def test_an_unwritable_cache_is_skipped(tmp_path: Path) -> None:
    blocker = tmp_path / "not-a-directory"
    blocker.write_text("")
    automaton = build_automaton(example("single"), cache_dir=blocker / "cache")
    assert automaton.num_states == 2 and not automaton.from_cache


def test_default_cache_dir_follows_the_environment(
    monkeypatch: pytest.MonkeyPatch, tmp_path: Path
) -> None:
    monkeypatch.setenv("EVENTSTL_CACHE_DIR", str(tmp_path / "here"))
    assert default_cache_dir() == tmp_path / "here"
    build_automaton(example("single"))
    assert len(list((tmp_path / "here").glob("automaton-*.json"))) == 1
    monkeypatch.delenv("EVENTSTL_CACHE_DIR")
    assert default_cache_dir() == Path.home() / ".cache" / "eventstl"


def hand_made(edges: list[tuple[int, int]], accepting: set[int], num_states: int) -> Automaton:
    """An automaton over one proposition p whose edges are all labelled `true`."""
    per_state: list[list[Edge]] = [[] for _ in range(num_states)]
    for src, dst in edges:
        per_state[src].append(Edge(src, dst, ((0, 0),), "true"))
    return Automaton(
        ap_names=("p",),
        ap_bit={"p": 0},
        event_mask=0,
        condition_mask=0,
        controllable_mask=1,
        num_states=num_states,
        initial=0,
        accepting=frozenset(accepting),
        edges=tuple(tuple(out) for out in per_state),
        spec_hash="",
        build_time_s=0.0,
        from_cache=False,
    )


def test_accepting_cycles_and_distances_on_a_hand_made_graph() -> None:
    # 0 -> 1 -> 2 -> 3 -> 2 (cycle 2-3), 1 accepting but transient, 3 accepting on the cycle,
    # 4 accepting with a self-loop but unreachable, 5 a dead end
    automaton = hand_made(
        [(0, 1), (1, 2), (2, 3), (3, 2), (4, 4), (0, 5)], accepting={1, 3, 4}, num_states=6
    )
    assert automaton.accepting_cycle_states() == {3, 4}
    assert automaton.distance_to_accepting_cycle() == (3, 2, 1, 0, 0, None)
    assert automaton.reachable_states() == {0, 1, 2, 3, 5}
    without_back_edge = automaton.accepting_cycle_states(lambda edge: edge.src != 3)
    assert without_back_edge == {4}
    assert automaton.distance_to_accepting_cycle(lambda edge: edge.src != 3) == (
        None,
        None,
        None,
        None,
        0,
        None,
    )


@MULTI
def test_every_state_of_the_four_robot_automaton_can_still_accept(multi: Automaton) -> None:
    distances = multi.distance_to_accepting_cycle()
    assert all(d is not None for d in distances)
    assert multi.reachable_states() == set(range(multi.num_states))
    assert multi.accepting_cycle_states() == multi.accepting


def test_dot_has_every_state_and_edge(tmp_path: Path) -> None:
    automaton = build_automaton(example("physical"), cache_dir=tmp_path)
    dot = automaton.to_dot()
    assert dot.startswith("digraph automaton {") and dot.rstrip().endswith("}")
    edges = re.findall(r'^  (\d+) -> (\d+) \[label="([^"]*)"\];$', dot, re.MULTILINE)
    assert len(edges) == automaton.num_edges
    assert {(int(s), int(d)) for s, d, _ in edges} == {
        (e.src, e.dst) for out in automaton.edges for e in out
    }
    doubles = re.findall(r"^  (\d+) \[shape=doublecircle\];$", dot, re.MULTILINE)
    assert {int(s) for s in doubles} == automaton.accepting
    assert f"start -> {automaton.initial};" in dot


def test_names_spot_would_misread_are_quoted_and_kept(tmp_path: Path) -> None:
    mission = parse_mission_text(
        "name: q\nevents: [Go, X]\nrobots:\n  r1: {model: create2, start: [0, 0, 0]}\n"
        "spec: |\n  Fa: F[0,5] r1.x > 1\n  Xb: G(Go -> F[0,5] r1.y > 1)\n"
        "  true: G(X -> G[0,2] r1.x < 3)\n"
    )
    abstraction = abstract(mission)
    assert abstraction.ltl == 'F "Fa" & G("Go" -> F "Xb") & G("X" -> G "true")'
    automaton = build_automaton(abstraction, cache_dir=tmp_path)
    assert automaton.ap_names == ("Fa", "Xb", "true", "Go", "X")
    # from the start, X on with `true` (the hold) false is a violation: no edge allows it
    violation = automaton.mask(["X"])
    assert not any(
        automaton.edge_allows(e, violation) for e in automaton.edges_from(automaton.initial)
    )
    kept = automaton.mask(["X", "true"])
    assert any(automaton.edge_allows(e, kept) for e in automaton.edges_from(automaton.initial))

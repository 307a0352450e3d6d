"""Property tests: whatever the input, the front end answers with a result or a MissionError
(never another exception), and random well-formed expressions get exact gradients."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import yaml
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from eventstl.spec.ast import Mission, Spec
from eventstl.spec.errors import MissionError
from eventstl.spec.mission import parse_mission_text
from eventstl.spec.parser import parse_spec
from eventstl.spec.predicates import compile_predicate

ROBOTS = ("r1", "r2")
EVENTS = ("alarm", "door")
FAST = settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])

VOCABULARY = [
    "F", "G", "U", "[", "]", "(", ")", ",", ":", ".", "->", "&", "|", "!", "<", "<=", ">", ">=",
    "+", "-", "*", "/", "^", "0", "1", "2.5", "-1", "1e3", "pi", "dist", "abs", "sqrt", "sin",
    "cos", "min", "max", "r1", "r2", "r3", "x", "y", "theta", "alarm", "door", "psi1", "name",
    "#", "\n", " ", "\t", "=", "[0,10]", "r1.x", "dist(r1, [0, 0])", "G(alarm ->", "F[0,1]",
]  # fmt: skip


def parses_or_fails_cleanly(text: str) -> Spec | None:
    try:
        result = parse_spec(text, "m.yaml", 3, 5, ROBOTS, EVENTS)
    except MissionError as error:
        assert error.path == "m.yaml"
        assert error.line is not None and error.line >= 3
        assert error.col is not None and error.col >= 5
        return None
    assert isinstance(result, Spec)
    return result


@FAST
@given(st.text(max_size=80))
def test_random_text_is_a_spec_or_a_mission_error(text: str):
    parses_or_fails_cleanly(text)


@FAST
@given(st.lists(st.sampled_from(VOCABULARY), max_size=30).map(" ".join))
def test_token_soups_are_a_spec_or_a_mission_error(text: str):
    parses_or_fails_cleanly(text)


@FAST
@given(st.lists(st.sampled_from(VOCABULARY), max_size=30).map("".join))
def test_glued_token_soups_are_a_spec_or_a_mission_error(text: str):
    parses_or_fails_cleanly(text)


# --- random well-formed expressions: parse, compile, exact gradient -------------------------

leaves = st.sampled_from(
    ["r1.x", "r1.y", "r1.theta", "r2.x", "r2.y", "r2.theta", "pi"]
) | st.integers(0, 5).map(str)


def smooth_expressions(depth: int = 3) -> st.SearchStrategy[str]:
    """Expressions built from smooth operations only, so central differences are reliable."""
    return st.recursive(
        leaves,
        lambda inner: st.one_of(
            st.tuples(inner, st.sampled_from(["+", "-", "*"]), inner).map(
                lambda parts: f"({parts[0]} {parts[1]} {parts[2]})"
            ),
            st.tuples(st.sampled_from(["sin", "cos"]), inner).map(lambda p: f"{p[0]}({p[1]})"),
            inner.map(lambda e: f"-{e}"),
            inner.map(lambda e: f"({e}) ^ 2"),
            st.tuples(inner, inner).map(lambda p: f"({p[0]}) / (1 + ({p[1]}) ^ 2)"),
        ),
        max_leaves=depth * 3,
    )


@settings(max_examples=60, deadline=None)
@given(
    smooth_expressions(),
    st.sampled_from(["<", "<=", ">", ">="]),
    st.booleans(),
    st.integers(0, 2**32 - 1),
)
def test_random_expressions_have_exact_gradients(expression: str, op: str, negate: bool, seed: int):
    comparison = f"{expression} {op} 0.5"
    text = f"F[0,1] !({comparison})" if negate else f"F[0,1] {comparison}"
    (item,) = parse_spec(text, robots=ROBOTS).items
    (pred,) = item.formula.phi.preds
    assert pred.negated == negate
    compiled = compile_predicate(pred, ROBOTS)
    x = np.random.default_rng(seed).uniform(-1.5, 1.5, size=6)
    value, gradient = compiled.value_and_gradient(x)
    step = 1e-6
    for index in range(6):
        offset = np.zeros(6)
        offset[index] = step
        expected = (compiled.value(x + offset) - compiled.value(x - offset)) / (2 * step)
        assert abs(gradient[index] - expected) <= 1e-4 * max(1.0, abs(expected))
    assert compiled.values(np.vstack([x, x]))[0] == value


# --- mission files ----------------------------------------------------------------------------

names = st.sampled_from(["r1", "r2", "alarm", "door", "t", "F", "dist", "1x", "a b", ""])
numbers = st.one_of(
    st.integers(-5, 5),
    st.floats(allow_nan=True, allow_infinity=True),
    st.just("1.0"),
    st.booleans(),
)
triples = st.one_of(st.lists(numbers, min_size=0, max_size=4), numbers, st.none())
robot_values = st.one_of(
    st.fixed_dictionaries(
        {"model": st.sampled_from(["create2", "holonomic", "tank", 3]), "start": triples},
        optional={"max_speed": triples, "colour": st.just("red")},
    ),
    numbers,
    st.none(),
)
spec_texts = st.one_of(
    st.sampled_from(
        [
            "F[0,10] dist(r1, [0, 0]) < 0.5\n",
            "a: G(alarm -> F[0,5] r1.x > 1)\nb: G[0,3] dist(r1, r2) > 0.3\n",
            "G(door -> F[0,1] r9.x < 1)",
        ]
    ),
    st.text(max_size=40),
    st.integers(),
)
sim_events = st.lists(
    st.dictionaries(
        st.sampled_from(["t", "alarm", "door", "fire"]),
        st.one_of(st.booleans(), st.floats(-1, 50), st.text(max_size=3)),
        max_size=3,
    ),
    max_size=3,
)
missions = st.fixed_dictionaries(
    {},
    optional={
        "name": st.one_of(st.text(max_size=10), st.integers()),
        "events": st.one_of(st.lists(names, max_size=3), names),
        "robots": st.one_of(st.dictionaries(names, robot_values, max_size=3), st.lists(names)),
        "spec": spec_texts,
        "sim": st.one_of(
            st.fixed_dictionaries(
                {},
                optional={
                    "duration": numbers,
                    "rate_hz": numbers,
                    "events": sim_events,
                    "speed": st.just(2),
                },
            ),
            numbers,
        ),
        "extra": st.just(1),
    },
)


def loads_or_fails_cleanly(text: str) -> Mission | None:
    try:
        mission = parse_mission_text(text, "m.yaml")
    except MissionError as error:
        assert error.path == "m.yaml"
        return None
    assert isinstance(mission, Mission)
    assert parse_mission_text(mission.source_text, "m.yaml") == mission
    return mission


def with_literal_spec(document: dict) -> str:
    """The document as YAML with its spec as a literal block, as users write it (PyYAML
    would dump a multi-line spec as a quoted scalar, which the loader refuses)."""
    body = {key: value for key, value in document.items() if key != "spec"}
    block = "".join(f"  {line}\n" for line in document["spec"].splitlines())
    return (yaml.safe_dump(body) if body else "") + "spec: |\n" + block


@settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(missions, st.sampled_from([None, "|", "'"]))
def test_random_mission_dicts_are_a_mission_or_a_mission_error(document: dict, style: str):
    if style == "|" and isinstance(document.get("spec"), str):
        text = with_literal_spec(document)
    else:
        text = yaml.safe_dump(document, default_style=style)
    loads_or_fails_cleanly(text)


@FAST
@given(st.text(max_size=120))
def test_random_text_is_a_mission_or_a_mission_error(text: str):
    loads_or_fails_cleanly(text)


def test_a_valid_random_mission_loads():
    document = {
        "name": "generated",
        "events": ["alarm", "door"],
        "robots": {
            "r1": {"model": "create2", "start": [0, 0, 0]},
            "r2": {"model": "holonomic", "start": [1, 1, 0], "max_speed": [1, 1, 1]},
        },
        "spec": "a: G(alarm -> F[0,5] r1.x > 1)\nb: G[0,3] dist(r1, r2) > 0.3\n",
        "sim": {"duration": 10, "events": [{"t": 1, "alarm": True}]},
    }
    mission = loads_or_fails_cleanly(with_literal_spec(document))
    assert mission is not None
    assert [item.name for item in mission.spec.items] == ["a", "b"]


PHYSICAL = (Path(__file__).resolve().parent.parent / "examples" / "paper_physical.yaml").read_text()
EDIT_TOKENS = [
    "",
    " ",
    "\n",
    ":",
    "-",
    "[",
    "]",
    "{",
    "}",
    "#",
    "|",
    "'",
    "r3",
    "true",
    "1e9",
    "\t",
]


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    st.lists(
        st.tuples(st.integers(0, len(PHYSICAL)), st.integers(0, 6), st.sampled_from(EDIT_TOKENS)),
        min_size=1,
        max_size=4,
    )
)
def test_edited_example_files_are_a_mission_or_a_mission_error(edits: list):
    text = PHYSICAL
    for position, deleted, inserted in edits:
        position = min(position, len(text))
        text = text[:position] + inserted + text[position + deleted :]
    loads_or_fails_cleanly(text)

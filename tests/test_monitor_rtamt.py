"""The monitor against rtamt's offline discrete-time STL monitor on random traces.

rtamt is a test dependency only. Each random item is translated to rtamt's syntax with the
predicate robustness as input signals and events as +-1e6 floats (FACTS.md). The paper's
until checks phi1 from t+a to t2 inclusive; rtamt's checks it from t to t2 exclusive, so
`p1 U[a,b] p2` is given to rtamt as `eventually[a:a](p1 until[0:b-a] (p1 and p2))`.
"""

from __future__ import annotations

import collections

import numpy as np
import pytest
import rtamt

from eventstl.spec.ast import (
    Always,
    AlwaysEither,
    AlwaysEventually,
    And,
    Conj,
    EventAnd,
    EventNot,
    EventOr,
    EventRef,
    Eventually,
    EventuallyAlways,
    Implies,
    Item,
    Num,
    Or,
    Pos,
    Predicate,
    Spec,
    Until,
)
from eventstl.spec.monitor import (
    ROBUSTNESS_CAP,
    SATISFIED,
    UNDECIDED,
    VIOLATED,
    evaluate_spec,
)

PERIOD_S = 0.1
LENGTH = 160  # 16 s
HERE = Pos(1, 1)
SIGNALS = ("mu", "nu", "hold", "goal", "cond")
EVENTS = ("alarm", "door")
PREDICATES = {
    name: Predicate(Num(0.0), "<", Num(1.0), negated=False, text=name, pos=HERE) for name in SIGNALS
}


def window(rng: np.random.Generator, longest_s: float) -> tuple[float, float]:
    first = int(rng.integers(0, 30))
    last = first + int(rng.integers(0, round(longest_s / PERIOD_S) + 1))
    return round(first * PERIOD_S, 1), round(last * PERIOD_S, 1)


def random_conj(rng: np.random.Generator) -> Conj:
    names = rng.choice(["mu", "nu"], size=int(rng.integers(1, 3)), replace=False)
    return Conj(tuple(PREDICATES[name] for name in names))


def random_window_formula(rng: np.random.Generator):
    kind = rng.choice(["F", "G", "U"])
    if kind == "U":
        a, b = window(rng, 2.5)  # rtamt's timed until is cubic in the window
        return Until(Conj((PREDICATES["hold"],)), Conj((PREDICATES["goal"],)), a, b, HERE)
    a, b = window(rng, 8.0)
    node = Eventually if kind == "F" else Always
    return node(random_conj(rng), a, b, HERE)


def random_condition(rng: np.random.Generator):
    kind = rng.choice(["event", "not", "and", "or", "predicate"])
    alarm, door = EventRef("alarm"), EventRef("door")
    return {
        "event": alarm,
        "not": EventNot(door),
        "and": EventAnd(alarm, door),
        "or": EventOr(alarm, EventNot(door)),
        "predicate": Conj((PREDICATES["cond"],)),
    }[kind]


def random_item(rng: np.random.Generator):
    kind = rng.choice(["window", "implies", "and", "or"])
    if kind == "window":
        return random_window_formula(rng)
    if kind == "implies":
        return Implies(random_condition(rng), random_window_formula(rng), HERE)
    combine = And if kind == "and" else Or
    return combine(random_window_formula(rng), random_item(rng))


def to_rtamt(node) -> str:
    if isinstance(node, Conj):
        return " and ".join(f"({pred.text} >= 0)" for pred in node.preds)
    if isinstance(node, Eventually):
        return f"eventually[{node.a:g}:{node.b:g}]({to_rtamt(node.phi)})"
    if isinstance(node, Always):
        return f"always[{node.a:g}:{node.b:g}]({to_rtamt(node.phi)})"
    if isinstance(node, AlwaysEither):
        return f"always[{node.a:g}:{node.b:g}]({any_of(node.alternatives)})"
    if isinstance(node, Until):
        hold, goal = any_of(node.holds), to_rtamt(node.goal)
        span = round(node.b - node.a, 1)
        until = f"(({hold}) until[0:{span:g}] (({hold}) and ({goal})))"
        return f"eventually[{node.a:g}:{node.a:g}]{until}" if node.a > 0 else until
    if isinstance(node, AlwaysEventually):
        inner = f"eventually[{node.c:g}:{node.d:g}]({any_of(node.alternatives)})"
        return f"always[{node.a:g}:{node.b:g}]({inner})"
    if isinstance(node, EventuallyAlways):
        inner = f"always[{node.c:g}:{node.d:g}]({any_of(node.alternatives)})"
        return f"eventually[{node.a:g}:{node.b:g}]({inner})"
    if isinstance(node, Implies):
        return f"always(({to_rtamt(node.cond)}) -> ({to_rtamt(node.body)}))"
    if isinstance(node, And):
        return f"(({to_rtamt(node.left)}) and ({to_rtamt(node.right)}))"
    if isinstance(node, Or):
        return f"(({to_rtamt(node.left)}) or ({to_rtamt(node.right)}))"
    if isinstance(node, EventRef):
        return f"({node.name} >= 0)"
    if isinstance(node, EventNot):
        return f"not({to_rtamt(node.arg)})"
    if isinstance(node, EventAnd):
        return f"(({to_rtamt(node.left)}) and ({to_rtamt(node.right)}))"
    if isinstance(node, EventOr):
        return f"(({to_rtamt(node.left)}) or ({to_rtamt(node.right)}))"
    raise TypeError(node)


def any_of(alternatives: tuple[Conj, ...]) -> str:
    return " or ".join(f"({to_rtamt(phi)})" for phi in alternatives)


def rtamt_robustness(formula, signals: dict[str, np.ndarray]) -> float:
    spec = rtamt.StlDiscreteTimeSpecification()
    for name in signals:
        spec.declare_var(name, "float")
    spec.set_sampling_period(100, "ms", 0.1)
    spec.spec = to_rtamt(formula)
    spec.parse()
    dataset = {"time": (PERIOD_S * np.arange(LENGTH)).tolist()}
    dataset.update({name: values.tolist() for name, values in signals.items()})
    return float(spec.evaluate(dataset)[0][1])


def random_signals(rng: np.random.Generator) -> tuple[dict, dict]:
    """Smooth predicate signals around 0 and events as a few on/off blocks."""
    times = PERIOD_S * np.arange(LENGTH)
    values = {}
    for name in SIGNALS:
        frequencies = rng.uniform(0.05, 0.8, size=3)
        phases = rng.uniform(0, 2 * np.pi, size=3)
        wave = np.sin(2 * np.pi * np.outer(times, frequencies) + phases).sum(axis=1)
        values[name] = wave + rng.uniform(-1.5, 2.5)
    events = {}
    for name in EVENTS:
        held = np.zeros(LENGTH, dtype=bool)
        for _ in range(int(rng.integers(0, 3))):
            start = int(rng.integers(0, LENGTH))
            held[start : start + int(rng.integers(1, 30))] = True
        events[name] = held
    return values, events


def compare(formula, values: dict, events: dict) -> str:
    """Check one item against rtamt; returns the monitor's verdict ("vacuous" if vacuous)."""
    spec = Spec((Item("psi", formula, "psi", HERE),))
    report = evaluate_spec(
        spec,
        PERIOD_S * np.arange(LENGTH),
        {PREDICATES[name]: signal for name, signal in values.items()},
        events,
    )
    verdict = report.items["psi"]
    scaled = {
        name: np.where(held, ROBUSTNESS_CAP, -ROBUSTNESS_CAP) for name, held in events.items()
    }
    expected = rtamt_robustness(formula, values | scaled)
    expected = float(np.clip(expected, -ROBUSTNESS_CAP, ROBUSTNESS_CAP))
    context = f"{to_rtamt(formula)}: monitor {verdict}, rtamt {expected}"
    assert verdict.robustness == pytest.approx(expected, abs=1e-9), context
    if verdict.verdict != UNDECIDED:
        assert (expected >= 0) == (verdict.verdict == SATISFIED), context
    if verdict.complete:
        assert verdict.verdict != UNDECIDED, context
    return "vacuous" if verdict.vacuous else verdict.verdict


def test_monitor_agrees_with_rtamt_on_random_items():
    rng = np.random.default_rng(20240611)
    verdicts = collections.Counter()
    for _ in range(150):
        values, events = random_signals(rng)
        verdicts[compare(random_item(rng), values, events)] += 1
    # The random items must exercise both outcomes, or the agreement says little.
    assert verdicts[SATISFIED] >= 20 and verdicts[VIOLATED] >= 20, verdicts


def test_monitor_agrees_with_rtamt_on_served_and_missed_alarms():
    """Triggers within the first 9 s and a goal visited periodically: every obligation closes
    inside the trace, and some are served, some missed."""
    rng = np.random.default_rng(7)
    times = PERIOD_S * np.arange(LENGTH)
    early = times < 9.0
    verdicts = collections.Counter()
    for _ in range(60):
        values, events = random_signals(rng)
        events = {name: held & early for name, held in events.items()}
        events["door"] |= ~early  # so `!door` holds only early too
        values["cond"] = np.where(early, values["cond"], -1.0)
        revisit_s = rng.uniform(1.0, 6.0)
        values["mu"] = np.cos(2 * np.pi * times / revisit_s) - rng.uniform(0.6, 0.95)
        a, b = window(rng, 4.0)
        reach = Eventually(Conj((PREDICATES["mu"],)), a, b, HERE)
        verdict = compare(Implies(random_condition(rng), reach, HERE), values, events)
        verdicts[verdict] += 1
    assert verdicts[SATISFIED] >= 10 and verdicts[VIOLATED] >= 10, verdicts


def random_nested(rng: np.random.Generator):
    """A patrol G[a,b] F[c,d] or a reach-then-stay F[a,b] G[c,d] of one or two predicates,
    a third of them over two alternatives (phi | goal)."""
    a, b = window(rng, 6.0)
    c, d = window(rng, 4.0)
    node = AlwaysEventually if rng.random() < 0.5 else EventuallyAlways
    others = (Conj((PREDICATES["goal"],)),) if rng.random() < 1 / 3 else ()
    return node(random_conj(rng), a, b, c, d, HERE, others)


def test_monitor_agrees_with_rtamt_on_nested_windows():
    """G[a,b] F[c,d] and F[a,b] G[c,d], alone and joined to other items, windows within the
    trace and past its end."""
    rng = np.random.default_rng(13)
    verdicts = collections.Counter()
    for round_number in range(120):
        values, events = random_signals(rng)
        formula = random_nested(rng)
        if round_number % 3 == 0:
            formula = (And if rng.random() < 0.5 else Or)(formula, random_item(rng))
        verdicts[compare(formula, values, events)] += 1
    assert verdicts[SATISFIED] >= 15 and verdicts[VIOLATED] >= 15, verdicts


def test_monitor_agrees_with_rtamt_on_nested_windows_under_a_condition():
    """G(cond -> G[a,b] F[c,d] phi) and G(cond -> F[a,b] G[c,d] phi), one or two levels of
    implication deep, with conditions early in the trace (obligations that close in it) and
    anywhere (windows past its end)."""
    rng = np.random.default_rng(29)
    times = PERIOD_S * np.arange(LENGTH)
    verdicts = collections.Counter()
    for round_number in range(90):
        values, events = random_signals(rng)
        if round_number % 2 == 0:
            early = times < 6.0
            events = {name: held & early for name, held in events.items()}
            events["door"] |= ~early
            values["cond"] = np.where(early, values["cond"], -1.0)
        if round_number % 3 == 1:  # goals that mostly hold: patrols and stays met too
            for name in ("mu", "nu"):
                values[name] = values[name] + rng.uniform(1.0, 3.0)
        formula = Implies(random_condition(rng), random_nested(rng), HERE)
        if round_number % 5 == 0:
            formula = Implies(random_condition(rng), formula, HERE)
        verdicts[compare(formula, values, events)] += 1
    assert verdicts[SATISFIED] >= 10 and verdicts[VIOLATED] >= 10, verdicts


def alternatives_under_g(rng: np.random.Generator):
    a, b = window(rng, 8.0)
    return AlwaysEither((random_conj(rng), Conj((PREDICATES["goal"],))), a, b, HERE)


def alternatives_held_until(rng: np.random.Generator):
    a, b = window(rng, 2.5)  # rtamt's timed until is cubic in the window
    return Until(random_conj(rng), Conj((PREDICATES["goal"],)), a, b, HERE,
                 (Conj((PREDICATES["hold"],)),))


@pytest.mark.parametrize(("make", "seed", "rounds"), [
    (alternatives_under_g, 31, 60), (alternatives_held_until, 37, 45)])
def test_monitor_agrees_with_rtamt_on_alternatives(make, seed: int, rounds: int):
    """G[a,b] (phi1 | phi2) and (phi1 | phi2) U[a,b] goal are judged on the disjunction at each
    instant, not on one alternative kept all through (that is only how they are planned),
    alone and under a condition."""
    rng = np.random.default_rng(seed)
    verdicts = collections.Counter()
    for round_number in range(rounds):
        values, events = random_signals(rng)
        formula = make(rng)
        if round_number % 3 == 0:
            formula = Implies(random_condition(rng), formula, HERE)
        verdicts[compare(formula, values, events)] += 1
    assert verdicts[SATISFIED] >= 10 and verdicts[VIOLATED] >= 10, verdicts

"""STL -> LTL abstraction (paper Sec. V-A): timed items become controllable propositions.

Shared by the base station (which plans over the propositions) and the onboard agents (which
turn the activations in a plan into CBFs), so both sides name propositions the same way.

The rules, item by item (`p`, `q` are propositions, `e` an event expression):

    F[a,b] phi          -> F p             p: REACH, the conjunction phi
    G[a,b] (m1 & m2)    -> (G p1 & G p2)   one HOLD per predicate, so each separation is its own
    G[a,b] (phi1 | phi2) -> (G.. | G..)    the holds of each alternative: one is kept all through
                                           the window (stronger than the formula, so sound)
    phi1 U[a,b] phi2    -> (p1 U p2)       p1: HOLD for phi1, p2: REACH for phi2
    (h1 | h2) U[a,b] phi2 -> ((p1 U p) | (p2 U p))   one HOLD per alternative, one is kept
                                           until the goal (stronger, so sound)
    G[a,b] F[c,d] phi   -> G F p           p: REACH on [c,d] armed at every instant of [a,b]
                                           (of [s+a, s+b] for every instant s the antecedent
                                           holds, under G(cond -> ...))
    G[a,b] F[c,d] (phi1 | phi2) -> G F (p1 | p2)   one REACH per alternative, sharing one set
                                           of per-instant obligations (`Proposition.shares`):
                                           an instant is met by either, exactly
    F[a,b] G[c,d] phi   -> (F p & G q)     p: REACH on [a+c, b+c] (triggered like any REACH
                                           under G(cond -> ...)); q: HOLD on [0, d-c] from each
                                           instant p is met (one q per predicate, as for G)
    F[a,b] G[c,d] (phi1 | phi2) -> ((F p1 & G q1) | (F p2 & G q2))   one kept for the stay
                                           (stronger, so sound)
    G(e -> psi)         -> G(e -> psi')    events stay events
    G(phi -> psi)       -> G(c -> psi')    c: COND for phi (see below)
    psi1 & psi2, psi1 | psi2 -> & and |

The top-level conjuncts of an item (`psi1 & psi2` not under `|`) are its `parts`: each is
translated on its own (one planner component), since they share no proposition but COND ones;
`G(c -> (psi1 & psi2))` is split as `G(c -> psi1) & G(c -> psi2)`; the operands of a `|` stay
one part (docs/planner.md).

A proposition is named after its item when the item makes exactly one (`reach1`, `psi3`), and
`ITEM_1`, `ITEM_2`, ... in order of appearance otherwise (`apart_1` .. `apart_6`). Propositions
inside `G(cond -> ...)` carry `trigger=cond` (the innermost one when nested, as `Once` with
the outer ones: it is that antecedent's onset which starts their window).

The nested forms are planned with per-instant obligations (`base_station/obligations.py`):
the patrol's REACH is armed at every instant s of [a,b] and due by s+d, like a trigger held on
(`EveryInstant`); the reach-then-stay's HOLD starts when its REACH is met, at the instant
r = t+c of the t in [a,b] the run picked (`AfterReach`), and lasts until r-c+d. Under
`G(cond -> ...)` the patrol is armed on [s+a, s+b] after every instant s at which cond holds
(`EveryInstant.after`), and the reach-then-stay's REACH re-arms with cond as any REACH does;
each time it is met, its HOLD is armed again (the union of the holds is kept: never less).
Under two conditions, `G(c1 -> G(c2 -> psi))`, psi's propositions are triggered by c2 at the
instants once c1 has held (at that instant or before: `Once`), which is the formula exactly
(c2 alone would open obligations the formula does not ask for); the patrol's instants s too.

COND propositions are predicate antecedents. They are read, not steered: the planner evaluates
them like events (true iff every predicate holds now, no window) and no CBF ever targets them,
so they are not in `controllable` but in `uncontrollable`, beside the events.
"""

from __future__ import annotations

import hashlib
import json
import re
from dataclasses import dataclass

from eventstl.spec.ast import (
    Always,
    AlwaysEither,
    AlwaysEventually,
    And,
    Conj,
    EventExpr,
    Eventually,
    EventuallyAlways,
    Implies,
    Item,
    Mission,
    Or,
    Predicate,
    Temporal,
    Until,
    fold_events,
)
from eventstl.spec.errors import MissionError
from eventstl.spec.predicates import CompiledPredicate, compile_predicate

REACH = "reach"  # F[a,b] phi, and the goal of phi1 U[a,b] phi2: phi must hold once in the window
HOLD = "hold"  # G[a,b] phi, and the hold part of an until: phi must hold all through the window
COND = "cond"  # the predicate antecedent of G(phi -> psi): observed, never a CBF target


@dataclass(frozen=True)
class Once:
    """The antecedent of psi in `G(c1 -> G(cond -> psi))`: `cond` at the instants once every
    condition of `outer` (c1; outermost first, each after the one before it) has held, at that
    instant or before."""

    cond: EventExpr | Conj
    outer: tuple[EventExpr | Conj, ...]


Antecedent = EventExpr | Conj | Once
"""The condition of a `G(cond -> ...)` as it opens obligations."""


@dataclass(frozen=True)
class EveryInstant:
    """The trigger of a patrol's REACH (`G[a,b] F[c,d] phi`): every instant of [a, b] (s) at
    the top of an item; under `G(after -> ...)`, every instant of [s+a, s+b] for each instant s
    at which `after` holds."""

    a: float
    b: float
    after: Antecedent | None = None


@dataclass(frozen=True)
class AfterReach:
    """The trigger of the HOLD of `F[a,b] G[c,d] phi`: the instant REACH proposition `reach`
    of the same item is first met."""

    reach: str


Trigger = Antecedent | EveryInstant | AfterReach
"""What opens a proposition's obligations; None (no trigger) opens one at t = 0."""


def _inside(trigger: Antecedent | None, cond: EventExpr | Conj) -> Antecedent:
    """The trigger of the body of `G(cond -> ...)` found where `trigger` holds."""
    if trigger is None:
        return cond
    outer = (*trigger.outer, trigger.cond) if isinstance(trigger, Once) else (trigger,)
    return Once(cond, outer)


@dataclass(frozen=True)
class Proposition:
    """A controllable proposition pi_{mu,[a,b]} of the abstract LTL formula.

    `predicates` index `Abstraction.predicates` and are conjoined. `a`, `b` (s) are relative to
    the activation time t_int: the item's start (0) for top-level items, the trigger's onset for
    items under `G(cond -> ...)` and for nested forms (`EveryInstant`, `AfterReach`). `trigger`
    is that antecedent, None for top-level items. `shares` names the first alternative of a
    patrol over '|' whose per-instant obligations this REACH shares (an instant is met when
    any alternative is), None otherwise.
    """

    name: str
    item: str
    kind: str
    a: float
    b: float
    predicates: tuple[int, ...]
    robots: tuple[str, ...]
    trigger: Trigger | None
    shares: str | None = None


@dataclass(frozen=True)
class Part:
    """A top-level conjunct of an item: its LTL and the propositions made for it (not the
    COND of a condition it shares with other parts), translated by Spot on its own (one planner
    component)."""

    item: str
    ltl: str
    propositions: tuple[str, ...]


@dataclass(frozen=True)
class Abstraction:
    """The abstract LTL spec of a mission and what its propositions stand for.

    `ltl` is in Spot syntax over the proposition names and the mission's events: the
    conjunction of the items' formulas. `parts` are the items' top-level conjuncts in spec
    order; they share no proposition but the uncontrollable ones (events, and the COND of a
    condition split over parts), so each can be translated on its own (the planner's
    components).
    `controllable` are the REACH/HOLD propositions (CBF targets); `uncontrollable` the inputs
    the planner reads but cannot steer: the events, then the COND propositions.
    `spec_hash` (hex sha256 of the LTL, the propositions with their predicates, windows and
    triggers, and the events) changes whenever the abstract spec does, so anything derived
    from it can be cached under it; the automaton cache adds the Spot version to it.
    """

    ltl: str
    parts: tuple[Part, ...]
    propositions: tuple[Proposition, ...]
    predicates: tuple[CompiledPredicate, ...]
    events: tuple[str, ...]
    controllable: tuple[str, ...]
    uncontrollable: tuple[str, ...]
    spec_hash: str

    def proposition(self, name: str) -> Proposition:
        for prop in self.propositions:
            if prop.name == name:
                return prop
        raise KeyError(name)

    def span(self, prop: Proposition) -> tuple[float, float] | None:
        """The mission-time interval (s) that holds every window of `prop` when the clock alone
        decides them: [a, b] untriggered, and the nested forms' bounds; None when an event or
        a condition opens them."""
        trigger = prop.trigger
        if trigger is None:
            return prop.a, prop.b
        if isinstance(trigger, EveryInstant):
            if trigger.after is not None:
                return None
            return trigger.a + prop.a, trigger.b + prop.b
        if isinstance(trigger, AfterReach):
            reach = self.span(self.proposition(trigger.reach))
            return None if reach is None else (reach[0] + prop.a, reach[1] + prop.b)
        return None

    def antecedent(self, prop: Proposition) -> Antecedent | None:
        """The condition whose instants open `prop`'s obligations (through a nested form's
        trigger), None when the clock alone opens them."""
        trigger = prop.trigger
        if isinstance(trigger, EveryInstant):
            return trigger.after
        if isinstance(trigger, AfterReach):
            return self.antecedent(self.proposition(trigger.reach))
        return trigger

    def item_propositions(self, item: str) -> tuple[Proposition, ...]:
        return tuple(prop for prop in self.propositions if prop.item == item)

    def predicate_text(self, prop: Proposition) -> str:
        """The proposition's predicates as the user wrote them, joined by `&`."""
        return " & ".join(self.predicates[index].predicate.text for index in prop.predicates)


def abstract(mission: Mission) -> Abstraction:
    """Abstract the mission's spec into LTL over propositions (rules in the module docstring)."""
    builder = _Builder(mission)
    item_formulas = [builder.item(item) for item in mission.spec.items]
    ltl = " & ".join(item_formulas)  # each is an operand already: binary parts bring parentheses
    propositions = tuple(builder.propositions)
    controllable = tuple(p.name for p in propositions if p.kind != COND)
    uncontrollable = mission.events + tuple(p.name for p in propositions if p.kind == COND)
    return Abstraction(
        ltl=ltl,
        parts=tuple(builder.parts),
        propositions=propositions,
        predicates=tuple(builder.compiled),
        events=mission.events,
        controllable=controllable,
        uncontrollable=uncontrollable,
        spec_hash=_spec_hash(ltl, propositions, builder.compiled, mission.events),
    )


_SPOT_SAFE_NAME = re.compile(r"[a-z_][A-Za-z0-9_]*")


def spot_ap(name: str) -> str:
    """`name` as a Spot atomic proposition, double-quoted when Spot would read it otherwise.

    Spot's lexer reads leading capitals as operators (`Fa` is F(a), `X` is next) and `true`,
    `false` as constants. Kept free of `import spot` so onboard agents (no Spot wheel for
    ARM) can abstract a mission too.
    """
    if _SPOT_SAFE_NAME.fullmatch(name) and name not in ("true", "false"):
        return name
    return f'"{name}"'


def condition_text(condition: Trigger) -> str:
    """A trigger as readable text: the event expression, the predicates joined by `&`, or the
    time a nested form's obligations open."""
    if isinstance(condition, Conj):
        return " & ".join(pred.text for pred in condition.preds)
    if isinstance(condition, EveryInstant):
        after = "" if condition.after is None else f" after {condition_text(condition.after)}"
        return f"each instant of [{condition.a:g}, {condition.b:g}] s{after}"
    if isinstance(condition, Once):
        once = " and ".join(condition_text(outer) for outer in condition.outer)
        return f"{condition_text(condition.cond)} (once {once} has held)"
    if isinstance(condition, AfterReach):
        return f"{condition.reach} is met"
    return _event_ltl(condition, quote=False)


def _event_ltl(expr: EventExpr, quote: bool = True) -> str:
    return fold_events(
        expr,
        ref=lambda name: spot_ap(name) if quote else name,
        not_=lambda arg: f"!{arg}",
        and_=lambda left, right: f"({left} & {right})",
        or_=lambda left, right: f"({left} | {right})",
    )


def _implication(condition: str, body: Temporal, body_ltl: str) -> str:
    """`G(condition -> body)` in LTL, but a patrol's `G F p` alone (under one condition or
    two): its REACH carries the conditions (`EveryInstant.after`) and holds whenever
    nothing is due, so on the planner's valuations the two are the same, and Spot's automaton
    of the implication guesses `G !c` and strands the run if c then comes."""
    while isinstance(body, Implies):
        body = body.body
    if isinstance(body, AlwaysEventually):
        return body_ltl
    return f"G({condition} -> {body_ltl})"


def predicate_key(pred: Predicate) -> tuple[object, ...]:
    """What makes two predicates the same h(x): not where they were written."""
    return (pred.lhs, pred.op, pred.rhs, pred.negated)


def _count_propositions(formula: Temporal) -> int:
    if isinstance(formula, Eventually):
        return 1
    if isinstance(formula, Always):
        return len(formula.phi.preds)
    if isinstance(formula, AlwaysEither):
        return sum(len(phi.preds) for phi in formula.alternatives)
    if isinstance(formula, Until):
        return len(formula.holds) + 1
    if isinstance(formula, AlwaysEventually):
        return len(formula.alternatives)
    if isinstance(formula, EventuallyAlways):
        return sum(1 + len(phi.preds) for phi in formula.alternatives)
    if isinstance(formula, Implies):
        own = 1 if isinstance(formula.cond, Conj) else 0
        return own + _count_propositions(formula.body)
    if isinstance(formula, (And, Or)):
        return _count_propositions(formula.left) + _count_propositions(formula.right)
    raise TypeError(f"not a temporal formula: {formula!r}")


class _Builder:
    """Walks the items once, collecting propositions and distinct compiled predicates."""

    def __init__(self, mission: Mission) -> None:
        self.mission = mission
        self.propositions: list[Proposition] = []
        self.compiled: list[CompiledPredicate] = []
        self._predicate_index: dict[tuple[object, ...], int] = {}
        self._taken = set(mission.events)
        self._item_name = ""
        self._names: list[str] = []
        self.parts: list[Part] = []

    def item(self, item: Item) -> str:
        count = _count_propositions(item.formula)
        if count == 1:
            self._names = [item.name]
        else:
            self._names = [f"{item.name}_{k}" for k in range(1, count + 1)]
        for name in self._names:
            if name in self._taken:
                raise MissionError(
                    f"proposition name '{name}' of item '{item.name}' clashes with an event or "
                    "another proposition; rename the item",
                    self.mission.source_path,
                    item.pos.line,
                    item.pos.col,
                )
            self._taken.add(name)
        self._names.reverse()  # popped in order of appearance
        self._item_name = item.name
        return self._conjuncts(item.formula)

    def _conjuncts(self, formula: Temporal, trigger: Antecedent | None = None,
                   conditions: tuple[str, ...] = ()) -> str:
        """The LTL of an item's top-level conjunction, each conjunct kept as a `Part`; a
        conjunction under G(cond -> ...) is split too, G(c -> (A & B)) being
        G(c -> A) & G(c -> B) (`conditions`: the LTL of the conditions around it, outermost
        first; their COND propositions are shared by the parts, like events)."""
        if isinstance(formula, And):
            left = self._conjuncts(formula.left, trigger, conditions)
            right = self._conjuncts(formula.right, trigger, conditions)
            return f"({left} & {right})"
        if isinstance(formula, Implies):
            condition = self._condition(formula, trigger)
            return self._conjuncts(formula.body, _inside(trigger, formula.cond),
                                   conditions + (condition,))
        first = len(self.propositions)
        ltl = self._formula(formula, trigger)
        for condition in reversed(conditions):
            ltl = _implication(condition, formula, ltl)
        names = tuple(prop.name for prop in self.propositions[first:])
        self.parts.append(Part(self._item_name, ltl, names))
        return ltl

    def _condition(self, formula: Implies, trigger: Antecedent | None) -> str:
        """The LTL of an implication's condition: its COND proposition, or its events."""
        if isinstance(formula.cond, Conj):
            return self._add(COND, formula.cond.preds, 0.0, 0.0, trigger)
        return _event_ltl(formula.cond)

    def _formula(self, formula: Temporal, trigger: Antecedent | None) -> str:
        if isinstance(formula, (AlwaysEventually, EventuallyAlways)):
            return self._nested(formula, trigger)
        if isinstance(formula, Eventually):
            name = self._add(REACH, formula.phi.preds, formula.a, formula.b, trigger)
            return f"F {name}"
        if isinstance(formula, Always):
            return self._holds(formula.phi, formula.a, formula.b, trigger)
        if isinstance(formula, AlwaysEither):
            alternatives = [self._holds(phi, formula.a, formula.b, trigger)
                            for phi in formula.alternatives]
            return "(" + " | ".join(alternatives) + ")"
        if isinstance(formula, Until):
            holds = [self._add(HOLD, hold.preds, formula.a, formula.b, trigger)
                     for hold in formula.holds]
            goal = self._add(REACH, formula.goal.preds, formula.a, formula.b, trigger)
            untils = [f"({hold} U {goal})" for hold in holds]
            return untils[0] if len(untils) == 1 else "(" + " | ".join(untils) + ")"
        if isinstance(formula, Implies):
            condition = self._condition(formula, trigger)
            body = self._formula(formula.body, _inside(trigger, formula.cond))
            return _implication(condition, formula.body, body)
        if isinstance(formula, (And, Or)):
            left = self._formula(formula.left, trigger)
            right = self._formula(formula.right, trigger)
            operator = "&" if isinstance(formula, And) else "|"
            return f"({left} {operator} {right})"
        raise TypeError(f"not a temporal formula: {formula!r}")

    def _holds(self, phi: Conj, a: float, b: float, trigger: Antecedent | None) -> str:
        """`G[a,b] phi` as one HOLD per predicate."""
        names = [self._add(HOLD, (pred,), a, b, trigger) for pred in phi.preds]
        conjuncts = " & ".join(f"G {name}" for name in names)
        return conjuncts if len(names) == 1 else f"({conjuncts})"

    def _nested(self, formula: AlwaysEventually | EventuallyAlways,
                trigger: Antecedent | None) -> str:
        if isinstance(formula, AlwaysEventually):
            every = EveryInstant(formula.a, formula.b, trigger)
            first = len(self.propositions)
            names = [self._add(REACH, phi.preds, formula.c, formula.d, every,
                               self.propositions[first].name if number else None)
                     for number, phi in enumerate(formula.alternatives)]
            return "G F " + (names[0] if len(names) == 1 else f"({' | '.join(names)})")
        stays = []
        for phi in formula.alternatives:
            reach = self._add(REACH, phi.preds, formula.a + formula.c, formula.b + formula.c,
                              trigger)
            after = AfterReach(self.propositions[-1].name)
            holds = [self._add(HOLD, (pred,), 0.0, formula.d - formula.c, after)
                     for pred in phi.preds]
            stays.append("(" + " & ".join([f"F {reach}"] + [f"G {hold}" for hold in holds])
                         + ")")
        return stays[0] if len(stays) == 1 else "(" + " | ".join(stays) + ")"

    def _add(
        self,
        kind: str,
        preds: tuple[Predicate, ...],
        a: float,
        b: float,
        trigger: Trigger | None,
        shares: str | None = None,
    ) -> str:
        indices = tuple(self._predicate(pred) for pred in preds)
        mentioned = {robot for index in indices for robot in self.compiled[index].robots}
        robots = tuple(name for name in self.mission.robot_names if name in mentioned)
        name = self._names.pop()
        self.propositions.append(Proposition(name, self._item_name, kind, float(a), float(b),
                                             indices, robots, trigger, shares))
        return spot_ap(name)

    def _predicate(self, pred: Predicate) -> int:
        key = predicate_key(pred)
        if key not in self._predicate_index:
            self._predicate_index[key] = len(self.compiled)
            self.compiled.append(compile_predicate(pred, self.mission.robot_names))
        return self._predicate_index[key]


def _spec_hash(
    ltl: str,
    propositions: tuple[Proposition, ...],
    compiled: list[CompiledPredicate],
    events: tuple[str, ...],
) -> str:
    def trigger_data(trigger: Trigger | None) -> object:
        if isinstance(trigger, Conj):
            return [repr(predicate_key(pred)) for pred in trigger.preds]
        if isinstance(trigger, EveryInstant):
            return [repr(trigger.a), repr(trigger.b), trigger_data(trigger.after)]
        if isinstance(trigger, Once):
            return [trigger_data(trigger.cond), [trigger_data(outer) for outer in trigger.outer]]
        if isinstance(trigger, AfterReach):
            return repr(trigger)
        return None if trigger is None else _event_ltl(trigger)

    data = {
        "ltl": ltl,
        "events": list(events),
        "propositions": [
            [
                p.name,
                p.item,
                p.kind,
                repr(p.a),
                repr(p.b),
                [repr(predicate_key(compiled[i].predicate)) for i in p.predicates],
                list(p.robots),
                trigger_data(p.trigger),
                p.shares,
            ]
            for p in propositions
        ],
    }
    return hashlib.sha256(json.dumps(data, sort_keys=True).encode()).hexdigest()

"""Run-time transition choice (the paper's findTransition), made correct.

Each tick the planner (1) values every proposition with window semantics (a REACH proposition
is true only when mu holds inside its open window; a HOLD proposition is vacuously true outside
its window), (2) advances every component automaton on that valuation, and (3) picks one
out-edge per component to aim for: consistent with the sensed events, requiring only
propositions that can hold together across all components, closest to acceptance (the sum of
the components' steps to an accepting cycle), then earliest deadline first, then fewest CBFs.
The chosen edges' required propositions become per-robot `Activation`s that the onboard agents
turn into CBFs. The same object runs inside the base station and the fast simulator.

The joint choice is greedy, never a search over the product: components are taken in order of
urgency (those that cannot do without a CBF, such as a separation to hold, first; then by the
earliest open deadline they could serve), and each takes its best edge whose propositions are
compatible with what the components before it took. Where the components' choices do not
conflict this is exactly the product's best choice (the ranking is separable); where they
conflict it sequences them by deadline, as the one-product planner does.
"""

from __future__ import annotations

import bisect
import itertools
import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass

import numpy as np

from eventstl.activation import Activation
from eventstl.base_station.automaton import Automaton, Edge, ProductAutomaton, set_bits
from eventstl.base_station.obligations import ArmedAfter, Latch, Obligations, Window
from eventstl.feedback import FeedbackKind, FeedbackRecord
from eventstl.geometry import REACH_MARGIN_M, Disk, arrival_margin_m, disk_travel_m
from eventstl.spec.abstraction import (
    COND,
    HOLD,
    REACH,
    Abstraction,
    AfterReach,
    Antecedent,
    EveryInstant,
    Once,
    Proposition,
    predicate_key,
)
from eventstl.spec.ast import (
    AlwaysEither,
    And,
    Conj,
    EventExpr,
    EventuallyAlways,
    Implies,
    Mission,
    Or,
    Predicate,
    Temporal,
    fold_events,
)
from eventstl.spec.predicates import PredicateValues, observed_state

MAX_GOALS_PER_ROBOT = 5
"""Orders of at most this many goals are tried (5! = 120) in the event-risk check."""
RISK_CHECK_PERIOD_S = 0.5
"""How often the planner asks "what if an event were sensed now?" (s)."""
MAX_EVIDENCE_LAG_S = 1.0
"""Longest a missed deadline waits for the poses that could show it met (s): a robot whose
states stop coming is reported by the base station as lost."""
CHOICE_CACHE_SIZE = 4096
"""Joint choices remembered per (states, inputs, deadline order); cleared when full."""

TIME_TOLERANCE_S = 1e-9
"""A tick this close to the end of a patrol's arming interval is inside it (float grid noise)."""

Candidate = tuple[int, int, int, int, float, int]
"""(dst, uncontrollable positive mask, uncontrollable negative mask, required controllable mask,
steps to an accepting cycle, CBF count): one cube of one out-edge of a component's state."""


@dataclass(frozen=True)
class Plan:
    """The planner's decision at mission time t (s).

    `state` is the joint state the run is in (one state per component automaton), `next` the
    destinations of the edges aimed for (equal to `state` where a component loops). `seq`
    increases whenever state, next or the activations change, so listeners can tell a new plan
    from a heartbeat.
    """

    t: float
    seq: int
    state: tuple[int, ...]
    next: tuple[int, ...]
    active: tuple[Activation, ...]
    feedback: tuple[FeedbackRecord, ...]


def _has_disjunction(formula: Temporal) -> bool:
    """Whether an item has a `|` of temporal formulas (or of the holds of `G (A | B)`, or of
    the stays of `F G (A | B)`): then no single branch is required."""
    if isinstance(formula, (Or, AlwaysEither)):
        return True
    if isinstance(formula, EventuallyAlways):
        return len(formula.alternatives) > 1
    if isinstance(formula, And):
        return _has_disjunction(formula.left) or _has_disjunction(formula.right)
    if isinstance(formula, Implies):
        return _has_disjunction(formula.body)
    return False


def _event_condition(expr: EventExpr) -> Callable[[Mapping[str, bool]], bool]:
    """The expression as a test on the events' values (unknown events are off)."""
    return fold_events(
        expr,
        ref=lambda name: lambda events: bool(events.get(name, False)),
        not_=lambda inner: lambda events: not inner(events),
        and_=lambda left, right: lambda events: left(events) and right(events),
        or_=lambda left, right: lambda events: left(events) or right(events),
    )


@dataclass
class _CbfOn:
    """When a proposition's CBF was switched on and what h was then."""

    t_on: float
    h0: float
    window: Window


class _StaticHolds:
    """The untriggered single-predicate HOLD propositions (`G[a,b] mu`: separations above all),
    valued and activated as arrays.

    Their obligation is opened at t = 0 and their window is [a, b] (s) from the start, so they
    need no per-instant bookkeeping: one holds outside [a, b] and inside it iff h >= 0, and its
    CBF serves [a, b] from the tick it is first required until it is no longer required or the
    window has ended. A 32-robot team has 496 of them; valuing them one by one dominated the
    planner tick.
    """

    def __init__(self, props: tuple[Proposition, ...], bits: list[int], width: int) -> None:
        self.indices = frozenset(
            index for index, prop in enumerate(props)
            if prop.kind == HOLD and prop.trigger is None and len(prop.predicates) == 1
        )
        order = sorted(self.indices)
        self._props = [props[index] for index in order]
        self._bit_of = {bits[index]: number for number, index in enumerate(order)}
        self._bits = np.asarray([bits[index] for index in order], dtype=np.intp)
        self._predicate = np.asarray([prop.predicates[0] for prop in self._props], dtype=np.intp)
        self._a = np.asarray([prop.a for prop in self._props], dtype=float)
        self._b = np.asarray([prop.b for prop in self._props], dtype=float)
        self.mask = sum(1 << bit for bit in self._bit_of)
        self._width = width
        self._on: dict[int, tuple[Activation, ...]] = {}
        self._key: tuple[int, int] | None = None
        self._active: tuple[Activation, ...] = ()

    def snapshot(self) -> dict[str, list[float]]:
        """Per static hold switched on: [t_on, h0] (s, h), for the base station's journal."""
        return {self._props[number].name: [activations[0].t_int, activations[0].h0]
                for number, activations in self._on.items() if activations}

    def checked(self, snapshot: object) -> dict[int, tuple[float, float]]:
        """A `snapshot()` as (t_on, h0) by hold number; ValueError if it is not one of ours."""
        number_of = {prop.name: number for number, prop in enumerate(self._props)}
        if not isinstance(snapshot, dict) or not set(snapshot) <= set(number_of):
            raise ValueError("the static holds are not this mission's")
        return {number_of[name]: (_finite(t_on), _finite(h0))
                for name, (t_on, h0) in snapshot.items()}

    def restore(self, switched_on: dict[int, tuple[float, float]]) -> None:
        """Switch the holds back on as they were (the next tick rebuilds the plan's list)."""
        self._on = {number: self._activations_of(number, t_on, h0)
                    for number, (t_on, h0) in switched_on.items()}
        self._key = None

    def _activations_of(self, number: int, t_on: float, h0: float) -> tuple[Activation, ...]:
        prop = self._props[number]
        return tuple(Activation(prop.name, prop.item, robot, t_on, max(0.0, prop.a - t_on),
                                prop.b - t_on, h0) for robot in prop.robots)

    def holding(self, t: float, h: np.ndarray) -> int:
        """The valuation bits of the static holds that hold at t (s)."""
        if not self._props:
            return 0
        holds = (t < self._a) | (t > self._b) | (h[self._predicate] >= 0.0)
        flags = np.zeros(self._width, dtype=bool)
        flags[self._bits[holds]] = True
        return int.from_bytes(np.packbits(flags, bitorder="little").tobytes(), "little")

    def activations(self, t: float, h: list[float], required: int) -> tuple[Activation, ...]:
        """The CBFs of the required static holds whose window has not ended, in order."""
        required &= self.mask
        ended = int(np.count_nonzero(self._b < t)) if self._props else 0
        if (required, ended) == self._key:
            return self._active
        on: dict[int, tuple[Activation, ...]] = {}
        active: list[Activation] = []
        for bit in set_bits(required):
            number = self._bit_of[bit]
            prop = self._props[number]
            if prop.b < t:
                continue
            activations = self._on.get(number)
            if activations is None:
                activations = self._activations_of(number, min(t, prop.a),
                                                   h[prop.predicates[0]])
            on[number] = activations
            active.extend(activations)
        self._on, self._key, self._active = on, (required, ended), tuple(active)
        return self._active


class Planner:
    """Transition choice over the component automata with window-aware valuations.

    `compatible(prop_names)` decides whether a set of controllable propositions can hold
    together (the a-priori conflict check); edges that need an incompatible set are never
    aimed for, so conflicting obligations of one robot are sequenced instead of demanded at once.
    """

    def __init__(
        self,
        mission: Mission,
        abstraction: Abstraction,
        product: ProductAutomaton,
        compatible: Callable[[frozenset[str]], bool],
    ) -> None:
        self.abstraction = abstraction
        self.product = product
        self._automata: list[Automaton] = [c.automaton for c in product.components]
        self._compatible = compatible
        self._compatible_cache: dict[int, bool] = {}
        self._props = abstraction.propositions
        self._bits = [product.ap_bit[prop.name] for prop in self._props]
        self._controllable_mask = product.controllable_mask
        self._uncontrollable_mask = ~product.controllable_mask & ((1 << len(product.ap_names)) - 1)
        self._predicates = abstraction.predicates
        self._predicate_values = PredicateValues(abstraction.predicates)
        self._index_of_bit = {bit: index for index, bit in enumerate(self._bits)}
        self._static = _StaticHolds(self._props, self._bits, len(product.ap_names))
        self._tracked = [index for index, prop in enumerate(self._props)
                         if prop.kind != COND and index not in self._static.indices]
        self._conditions = [index for index, prop in enumerate(self._props) if prop.kind == COND]
        self._reach = [index for index, prop in enumerate(self._props) if prop.kind == REACH]
        self._dynamic_mask = sum(1 << self._bits[index] for index, prop in enumerate(self._props)
                                 if index not in self._static.indices)
        index_of = {prop.name: index for index, prop in enumerate(self._props)}
        self._leader = {index: index_of[prop.shares] for index, prop in enumerate(self._props)
                        if prop.shares is not None}
        """An alternative of a patrol over '|' -> its first alternative, whose obligations it
        shares (one set of per-instant obligations, met by any alternative)."""
        self._alternatives = {index: [index] for index in range(len(self._props))}
        for follower, leader in self._leader.items():
            self._alternatives[leader].append(follower)
        self._either = frozenset(index for group in self._alternatives.values()
                                 if len(group) > 1 for index in group)
        """The alternatives of every patrol over '|'."""
        self._obligations = self._shared_obligations()
        self._reached_now: set[int] = set()  # REACH propositions whose obligation met this tick
        self._trigger_source = {index: index_of[prop.trigger.reach]
                                for index, prop in enumerate(self._props)
                                if isinstance(prop.trigger, AfterReach)}
        self._judged = self._shared_obligations()
        """The same obligations as `verify` judges them (mu is h >= 0, no arrival margin, at
        the time the poses are from): what `deadline_missed` is reported from, so feedback
        never contradicts the verdict."""
        self._judged_t = [-math.inf] * len(self._props)
        self._rearms = [False] * len(self._props)
        """Per proposition: its trigger held at the last step (a met obligation re-opens)."""
        self._armed: dict[str, ArmedAfter] = {}
        """Per triggered patrol (its first alternative's name): the instants its condition
        held, which arm it (journaled: `snapshot`)."""
        self._latches: dict[str, Latch] = {}
        """Per proposition under two conditions (a patrol's: its first alternative's name):
        whether its outer condition has held (journaled)."""
        self._triggers = [self._compile_trigger(prop) for prop in self._props]
        self._distance = []
        for automaton in self._automata:
            distance = automaton.distance_to_accepting_cycle(usable=self._has_compatible_cube)
            self._distance.append([math.inf if steps is None else steps for steps in distance])
        self._state = list(product.initial)
        self._target: list[tuple[int, int] | None] = [None] * len(self._automata)
        self._choice_cache: dict[tuple, list[tuple[int, int] | None]] = {}
        self._cbf_on: dict[str, _CbfOn] = {}
        self._seq = 0
        self._last_key: tuple | None = None
        self._robot_speed = {robot.name: robot.max_linear_speed_m_s() for robot in mission.robots}
        self._robot_index = {robot.name: index for index, robot in enumerate(mission.robots)}
        self._robot_turn_rate = {robot.name: robot.max_turn_rate_rad_s()
                                 if robot.model == "create2" else 0.0
                                 for robot in mission.robots}
        """rad/s a robot that must face its way turns at; 0: it moves in any direction."""
        self._goal_disks = [self._goal_disk(prop) for prop in self._props]
        self._arrival_level = [self._arrival(prop) for prop in self._props]
        self._disjunctive_items = frozenset(
            item.name for item in mission.spec.items if _has_disjunction(item.formula)
        )
        self._candidates_by_state: list[dict[tuple[int, int], list[Candidate]]] = [
            {} for _ in self._automata
        ]
        # Holds and patrols whose every window is past ask for nothing (a missed REACH is
        # still pursued, late): they are set aside when choosing, see `_ended`.
        ends = sorted((prop.b, self._bits[index]) for index, prop in enumerate(self._props)
                      if prop.kind == HOLD and prop.trigger is None)
        self._ends = [end for end, _ in ends]
        self._ended_masks = list(itertools.accumulate((1 << bit for _, bit in ends),
                                                      lambda mask, bit: mask | bit, initial=0))
        self._nested = [index for index, prop in enumerate(self._props)
                        if isinstance(prop.trigger, AfterReach)
                        or (isinstance(prop.trigger, EveryInstant) and prop.trigger.after is None)]
        """Nested forms that can be over for good (a patrol under G(cond -> ...) can always
        be armed again)."""
        self._ended = 0
        self._violated: set[int] = set()
        self._missing: set[int] = set()
        self._risky: frozenset[str] = frozenset()
        self._last_risk_check_t = -math.inf

    @property
    def state(self) -> tuple[int, ...]:
        """The joint state: one state per component automaton."""
        return tuple(self._state)

    def _shared_obligations(self) -> list[Obligations]:
        """One `Obligations` per proposition, the alternatives of a patrol sharing one."""
        own = [Obligations(prop) for prop in self._props]
        return [own[self._leader.get(index, index)] for index in range(len(self._props))]

    def _compile_trigger(
        self, prop: Proposition
    ) -> Callable[[Mapping[str, bool], list, float], bool]:
        """Whether prop's trigger holds, given the events, the predicates' h and the time (s)."""
        trigger = prop.trigger
        if trigger is None or prop.kind == COND:  # a COND is valued, never triggered
            return lambda events, h, t: False
        key = prop.shares or prop.name
        if isinstance(trigger, EveryInstant) and trigger.after is not None:
            armed = self._armed.setdefault(key, ArmedAfter(trigger.a, trigger.b,
                                                           TIME_TOLERANCE_S))
            after = self._antecedent(trigger.after, key)
            return lambda events, h, t: armed.update(t, after(events, h))
        if isinstance(trigger, EveryInstant):
            first, last = trigger.a - TIME_TOLERANCE_S, trigger.b + TIME_TOLERANCE_S
            return lambda events, h, t: first <= t <= last
        if isinstance(trigger, AfterReach):
            reach = self._trigger_source[self._props.index(prop)]
            return lambda events, h, t: reach in self._reached_now
        condition = self._antecedent(trigger, key)
        return lambda events, h, t: condition(events, h)

    def _antecedent(self, cond: Antecedent, key: str
                    ) -> Callable[[Mapping[str, bool], list], bool]:
        """Whether a trigger's condition holds now; under two conditions (`Once`) a stateful
        test, to be asked once per tick (its latch, `self._latches[key]`, is journaled)."""
        if not isinstance(cond, Once):
            return self._condition(cond)
        latch = self._latches.setdefault(key, Latch(len(cond.outer)))
        inner = self._condition(cond.cond)
        outer = [self._condition(condition) for condition in cond.outer]
        return lambda events, h: (latch.update([holds(events, h) for holds in outer])
                                  and inner(events, h))

    def _condition(self, cond: EventExpr | Conj) -> Callable[[Mapping[str, bool], list], bool]:
        """Whether an antecedent holds, given the events and the predicates' h."""
        if isinstance(cond, Conj):
            indices = [self._predicate_index(pred) for pred in cond.preds]
            return lambda events, h: all(h[i] >= 0.0 for i in indices)
        condition = _event_condition(cond)
        return lambda events, h: condition(events)

    def _predicate_index(self, predicate: Predicate) -> int:
        """The abstraction's index of `predicate`: the same h(x) written anywhere else counts
        (the abstraction keeps one copy)."""
        key = predicate_key(predicate)
        for index, compiled in enumerate(self._predicates):
            if predicate_key(compiled.predicate) == key:
                return index
        raise KeyError(predicate.text)

    def _has_compatible_cube(self, edge: Edge) -> bool:
        return any(self._is_compatible(positive & self._controllable_mask)
                   for positive, _ in edge.cubes)

    def _met(self, index: int, h: list[float]) -> bool:
        """Whether proposition `index`'s predicates hold now (REACH ones with their margin)."""
        level = self._arrival_level[index]
        return all(h[i] >= level for i in self._props[index].predicates)

    def _arrival(self, prop: Proposition) -> float:
        """The h a REACH proposition must reach to count as met: REACH_MARGIN_M, or half a small
        goal disk's radius (m) so that a tiny disk can still be met."""
        if prop.kind != REACH:
            return 0.0
        disks = [self._predicates[i].shape for i in prop.predicates]
        return min([REACH_MARGIN_M] + [arrival_margin_m(disk) for disk in disks
                                       if isinstance(disk, Disk)])

    def _prop_holds(self, index: int, t: float, h: list[float]) -> bool:
        prop = self._props[index]
        mu = self._met(index, h)
        if prop.kind == COND:
            return mu
        window = self._obligations[index].window()
        if prop.kind == HOLD:
            if window is None or not (window.start <= t <= window.end):
                return True
            return mu
        if window is None:
            if prop.trigger is None:
                return mu and prop.a <= t <= prop.b
            # A patrol with nothing due is met: it asks nothing until it arms again.
            return True if isinstance(prop.trigger, EveryInstant) else mu
        return mu and window.start <= t <= window.end

    def _valuation(self, events: Mapping[str, bool], h: list[float], t: float) -> int:
        """Events and every proposition but the static holds (see `_StaticHolds`)."""
        mask = 0
        for name, value in events.items():
            bit = self.product.ap_bit.get(name)
            if bit is not None and value:
                mask |= 1 << bit
        for index in self._tracked:
            if self._prop_holds(index, t, h):
                mask |= 1 << self._bits[index]
        for index in self._conditions:
            if self._met(index, h):
                mask |= 1 << self._bits[index]
        return mask

    def _nested_done(self, index: int, t: float) -> bool:
        """Whether a nested form's proposition can never be due again: a patrol past its
        arming interval with nothing open; a stay whose REACH is closed (met or missed) and
        whose hold, if it was armed, has ended."""
        prop = self._props[index]
        if self._obligations[index].is_open:
            return False
        trigger = prop.trigger
        if isinstance(trigger, EveryInstant):
            return t > trigger.b + TIME_TOLERANCE_S
        return not self._obligations[self._trigger_source[index]].is_open

    def _is_compatible(self, required: int) -> bool:
        cached = self._compatible_cache.get(required)
        if cached is None:
            names = frozenset(self._props[self._index_of_bit[bit]].name
                              for bit in set_bits(required))
            cached = self._compatible(names)
            self._compatible_cache[required] = cached
        return cached

    def step(self, t: float, x: np.ndarray, events: Mapping[str, bool],
             pose_t: Mapping[str, float] | None = None,
             battery: np.ndarray | None = None) -> Plan:
        """Advance to mission time t (s) with stacked state x, the sensed events and the
        robots' charges (N,) (fraction 0-1, NaN unknown; None: all unknown), which only
        conditions read (`ROBOT.battery`).

        `pose_t`: the mission time (s) each robot's pose in x is from (default t); a deadline
        is reported missed only once the poses of its robots are from after it (waiting at
        most MAX_EVIDENCE_LAG_S), as `verify` judges each pose at its own time."""
        if battery is None:
            battery = np.full(len(self._robot_index), np.nan)
        h_values = self._predicate_values.values(observed_state(x, battery))
        h = h_values.tolist()
        feedback: list[FeedbackRecord] = []
        self._reached_now.clear()
        for index in self._tracked:  # a reach-then-stay's REACH comes before its HOLD
            prop = self._props[index]
            leader = self._leader.get(index)
            if leader is not None:  # its first alternative (before it) kept the obligations
                self._rearms[index] = self._rearms[leader]
                continue
            alternatives = self._alternatives[index]
            trigger = self._triggers[index](events, h, t)
            self._rearms[index] = prop.trigger is not None and trigger
            arrived = any(self._met(alternative, h) for alternative in alternatives)
            self._obligations[index].update(t, trigger, arrived)
            if self._obligations[index].met_now:  # (re-)arms a reach-then-stay's hold
                self._reached_now.add(index)
            judged_t = t
            if pose_t is not None:
                judged_t = max(min((pose_t.get(robot, t) for robot in prop.robots), default=t),
                               t - MAX_EVIDENCE_LAG_S, self._judged_t[index])
                judged_t = min(judged_t, t)
            self._judged_t[index] = judged_t
            met = any(all(h[i] >= 0.0 for i in self._props[alternative].predicates)
                      for alternative in alternatives)
            missed = self._judged[index].update(judged_t, trigger, met)
            if missed and index not in self._missing and prop.item not in self._disjunctive_items:
                # One record per run of missed instants, not one per tick of a held trigger
                # (nor a second one for the last instants of a run that ends as mu holds).
                self._missing.add(index)
                feedback.append(self._missed_feedback(t, prop, missed))
            if met or not self._judged[index].is_open:
                self._missing.discard(index)
        valuation = self._valuation(events, h, t) | self._static.holding(t, h_values)
        self._advance(valuation, t, feedback)
        self._ended = self._ended_masks[bisect.bisect_left(self._ends, t)]
        for index in self._nested:
            if self._nested_done(index, t):
                self._ended |= 1 << self._bits[index]
        if t - self._last_risk_check_t >= RISK_CHECK_PERIOD_S:
            self._last_risk_check_t = t
            feedback.extend(self._event_risks(t, x, events))
        self._target = self._choose(valuation,
                                    tuple(self._open_reach_bits_in_order(t, x, h)))
        required = 0
        for target in self._target:
            if target is not None:
                required |= target[1]
        active = (self._activations(t, h, required & self._dynamic_mask)
                  + self._static.activations(t, h, required))
        next_state = tuple(target[0] if target else state
                           for target, state in zip(self._target, self._state, strict=True))
        key = (self.state, next_state, active)
        if key != self._last_key:
            self._seq += 1
            self._last_key = key
        else:
            active = self._last_key[2]  # the same objects: listeners can tell by identity
        return Plan(t, self._seq, self.state, next_state, active, tuple(feedback))

    def _advance(self, valuation: int, t: float, feedback: list[FeedbackRecord]) -> None:
        """Move every component along an enabled edge (the one aimed for, if enabled)."""
        for number, automaton in enumerate(self._automata):
            state = self._state[number]
            enabled = [edge.dst for edge in automaton.edges_from(state)
                       if automaton.edge_allows(edge, valuation)]
            if not enabled:
                if number not in self._violated:
                    self._violated.add(number)
                    feedback.append(self._violation_feedback(t, number, valuation))
                continue
            target = self._target[number]
            if target is not None and target[0] in enabled:
                self._state[number] = target[0]
                continue
            distance = self._distance[number]
            self._state[number] = min(enabled, key=lambda dst: (distance[dst], dst != state))

    def _violation_feedback(self, t: float, number: int, valuation: int) -> FeedbackRecord:
        items = self.product.components[number].items
        false_holds = sorted({prop.item for prop, bit in zip(self._props, self._bits, strict=True)
                              if prop.kind == HOLD and prop.item in items
                              and not valuation >> bit & 1})
        return FeedbackRecord(
            t, FeedbackKind.SPEC_VIOLATED, tuple(false_holds or items),
            f"no transition of the automaton of {', '.join(items)} allows the current "
            "valuation: the run has violated the spec",
        )

    def _choose(self, valuation: int, by_deadline: tuple[int, ...]
                ) -> list[tuple[int, int] | None]:
        """Per component, the (destination, required mask) to aim for (module docstring);
        `by_deadline`: the open REACH bits in the order to serve them."""
        key = (self.state, valuation & self._uncontrollable_mask, by_deadline, self._ended)
        cached = self._choice_cache.get(key)
        if cached is not None:
            return cached
        deadline_rank = {bit: rank for rank, bit in enumerate(by_deadline)}
        ranked: list[tuple[tuple, int, list[tuple[tuple, int, int]]]] = []
        for number, state in enumerate(self._state):
            options = []
            for dst, positive, negative, required, steps, count in self._candidates(number,
                                                                                    state):
                if positive & ~valuation or negative & valuation:
                    continue
                # Earliest deadline first: pursue the most urgent open obligation, then the next.
                served = sorted(deadline_rank[bit] for bit in set_bits(required)
                                if bit in deadline_rank)
                left_open = tuple(rank not in served for rank in range(len(by_deadline)))
                options.append(((steps, left_open, count), dst, required))
            if not options:
                continue
            options.sort(key=lambda option: option[0])
            best_required = options[0][2]
            # Earliest deadline first across components too: the earliest one their best edge
            # serves (holds serve none and come last; `_sequence` keeps them from being
            # crowded out).
            urgency = min((deadline_rank[bit] for bit in set_bits(best_required)
                           if bit in deadline_rank), default=len(by_deadline))
            ranked.append(((urgency, number), number, options))
        ranked.sort(key=lambda entry: entry[0])
        every_best = 0
        for _, _, options in ranked:
            every_best |= options[0][2] & ~self._ended
        if self._is_compatible(every_best):  # the usual case: no two components conflict
            choice: list[tuple[int, int] | None] = [None] * len(self._automata)
            for _, number, options in ranked:
                choice[number] = (options[0][1], options[0][2])
        else:
            choice = self._sequence(ranked)
        if len(self._choice_cache) >= CHOICE_CACHE_SIZE:
            self._choice_cache.clear()
        self._choice_cache[key] = choice
        return choice

    def _sequence(
        self, ranked: list[tuple[tuple, int, list[tuple[tuple, int, int]]]]
    ) -> list[tuple[int, int] | None]:
        """Greedy joint choice when the components' best edges conflict: each component in
        turn takes its best edge compatible with those taken before. A component left with no
        edge at all (one that cannot wait, such as a hold) is moved to the front and the
        choice made again, at most once per component, so a goal never crowds out a hold.
        Holds and patrols whose every window has ended ask for nothing and conflict with
        nothing."""
        order = [(number, options) for _, number, options in ranked]
        for _ in range(len(order)):
            choice: list[tuple[int, int] | None] = [None] * len(self._automata)
            taken = 0
            stranded = None
            for position, (number, options) in enumerate(order):
                for _, dst, required in options:
                    live = required & ~self._ended
                    if not live & ~taken or self._is_compatible(taken | live):
                        choice[number] = (dst, required)
                        taken |= live
                        break
                else:
                    if stranded is None and position > 0:
                        stranded = position
            if stranded is None:
                return choice
            order.insert(0, order.pop(stranded))
        return choice

    def _candidates(self, number: int, state: int) -> list[Candidate]:
        """The cubes out of component `number`'s `state` whose required propositions can hold
        together (see `Candidate`), those whose windows have all ended aside; built at the
        first visit of each state with each set of ended propositions."""
        by_state = self._candidates_by_state[number]
        cached = by_state.get((state, self._ended))
        if cached is None:
            uncontrollable = ~self._controllable_mask
            distance = self._distance[number]
            cached = []
            for edge in self._automata[number].edges_from(state):
                for positive, negative in edge.cubes:
                    required = positive & self._controllable_mask
                    if self._is_compatible(required & ~self._ended):
                        cached.append((edge.dst, positive & uncontrollable,
                                       negative & uncontrollable, required,
                                       1 + distance[edge.dst], required.bit_count()))
            by_state[(state, self._ended)] = cached
        return cached

    def _open_reach_bits_in_order(self, t: float, x: np.ndarray, h: list[float]) -> list[int]:
        """Bits of the REACH propositions with an open obligation, earliest deadline first
        (the alternatives of a patrol over '|' together, the one nearest to holding first, so
        the robot keeps to the one it is going to or in), except around a goal which re-arms
        (its trigger is still on, so leaving it opens a new obligation due `b` s after
        leaving). Such a goal is served in whichever of two orders leaves more time to spare
        at its tightest deadline: the robot's later goals first and then it, or it first and
        then the later goals as a round trip back into it within `b` (the physical demo's
        alarm: psi1 then the exit, or the exit, psi1 and the exit)."""
        open_reach = []
        for index in self._reach:
            window = self._obligations[index].window()
            if window is not None:
                nearest = (-min(h[i] for i in self._props[index].predicates)
                           if index in self._either else 0.0)
                open_reach.append((window.end, self._leader.get(index, index), nearest, index))
        open_reach.sort()
        order = [entry[-1] for entry in open_reach]
        for position, index in enumerate(order):
            disk = self._goal_disks[index]
            if disk is None or not self._rearms[index]:
                continue
            later = [other for other in order[position + 1:]
                     if (other_disk := self._goal_disks[other]) is not None
                     and other_disk.robot == disk.robot and not self._rearms[other]]
            if not later:
                continue
            goals = [self._goal_of(other) for other in later]
            rearming = self._goal_of(index)
            others_first = self._spare_s(disk.robot, [*goals, rearming], t, x)
            round_trip = self._round_trip_spare_s(disk.robot, rearming, goals,
                                                  self._props[index].b, t, x)
            if others_first >= round_trip:
                order = [other for other in order if other not in later]
                order[order.index(index):order.index(index)] = later
                break
        return [self._bits[index] for index in order]

    def _goal_of(self, index: int) -> tuple[Disk, float, str]:
        """(disk, deadline s, item) of an open goal disk, as `_goals` gives them."""
        return (self._goal_disks[index], self._obligations[index].window().end,  # type: ignore
                self._props[index].item)

    def _activations(self, t: float, h: list[float], required: int) -> tuple[Activation, ...]:
        active: list[Activation] = []
        switched_on: dict[str, _CbfOn] = {}
        for bit in set_bits(required):
            index = self._index_of_bit[bit]
            prop = self._props[index]
            window = self._window_now(index, t)
            if window is None:
                continue
            h_now = min(h[i] for i in prop.predicates)
            previous = self._cbf_on.get(prop.name)
            if previous is None or (
                previous.window != window and not self._still_serves(previous, index, t, h)
            ):
                previous = _CbfOn(t_on=min(t, window.start) if prop.kind == HOLD else t,
                                  h0=h_now, window=window)
            switched_on[prop.name] = previous
            a = max(0.0, previous.window.start - previous.t_on)
            b = previous.window.end - previous.t_on
            for robot in prop.robots:
                active.append(
                    Activation(prop.name, prop.item, robot, previous.t_on, a, b, previous.h0)
                )
        self._cbf_on = switched_on
        return tuple(active)

    def _still_serves(self, previous: _CbfOn, index: int, t: float, h: list[float]) -> bool:
        """Whether a REACH CBF with nothing open behind it can stay as it is.

        With nothing open the window is re-derived from t every tick. If the goal is met (a
        trigger held on, each instant met at once), the CBF is kept until half its window is
        left; if not (an obligation already missed), until its window ends. Either way the
        robot is served the same and the plan does not change every tick.
        """
        prop = self._props[index]
        if prop.kind != REACH or self._obligations[index].is_open:
            return False
        keep_s = 0.5 * (prop.b - prop.a) if self._met(index, h) else 0.0
        return previous.window.end - t > keep_s

    def _window_now(self, index: int, t: float) -> Window | None:
        """The window a required proposition's CBF should serve at t, None if none is due."""
        prop = self._props[index]
        window = self._obligations[index].window()
        if window is not None:
            return window if window.end >= t else None
        if prop.kind == HOLD or isinstance(prop.trigger, EveryInstant):
            return None  # a patrol with nothing due needs no CBF until it arms again
        # A required REACH proposition with nothing open keeps mu holding for one more window.
        return Window(t_int=t, start=t + prop.a, end=t + prop.b)

    def _missed_feedback(
        self, t: float, prop: Proposition, missed: list[float]
    ) -> FeedbackRecord:
        when = ", ".join(f"{instant:.1f}" for instant in missed[:3])
        more = "" if len(missed) <= 3 else f" and {len(missed) - 3} more"
        return FeedbackRecord(
            t, FeedbackKind.DEADLINE_MISSED, (prop.item,),
            f"{prop.item}: the obligation opened at t = {when}{more} s passed its deadline "
            f"(+{prop.b:g} s) unmet",
            robots=tuple(prop.robots),
        )


    def _goal_disk(self, prop: Proposition) -> Disk | None:
        """The disk when a REACH proposition is one robot inside one disk."""
        if prop.kind != REACH or len(prop.predicates) != 1:
            return None
        shape = self._predicates[prop.predicates[0]].shape
        if isinstance(shape, Disk) and shape.inside:
            return shape
        return None

    def _event_risks(
        self, t: float, x: np.ndarray, events: Mapping[str, bool]
    ) -> list[FeedbackRecord]:
        """Feedback for each event that, sensed now, would leave a robot too little time.

        For every event that is off, each robot's open REACH obligations plus those the event
        would open are checked at maximum speed in every visiting order (paper Sec. VI: run-time
        feedback). An event is risky only if it is what breaks the schedule: a robot already
        late without it is the controller's deadline feedback. Goals inside a disjunction and
        the alternatives of a patrol are left out (only one branch is needed). Only changes are
        reported: a newly risky event, once.
        """
        open_goals = self._goals(t, lambda index: False)
        risky: dict[str, list[str]] = {}
        for event in self.abstraction.events:
            if events.get(event, False):
                continue
            sensed = {**events, event: True}

            def opens(index: int, sensed=sensed) -> bool:
                trigger = self._triggers[index]
                return (isinstance(self._props[index].trigger, EventExpr)
                        and trigger(sensed, [], t) and not trigger(events, [], t))

            for robot, robot_goals in self._goals(t, opens).items():
                if len(robot_goals) == len(open_goals.get(robot, ())):
                    continue
                if (self._can_visit_in_time(robot, open_goals.get(robot, []), t, x)
                        and not self._can_visit_in_time(robot, robot_goals, t, x)):
                    risky.setdefault(event, []).extend(item for _, _, item in robot_goals)
        newly = frozenset(risky) - self._risky
        self._risky = frozenset(risky)
        records: list[FeedbackRecord] = []
        for event in sorted(newly):
            items = sorted(set(risky[event]))
            records.append(FeedbackRecord(
                t, FeedbackKind.EVENT_RISK, tuple(items),
                f"if {event} is sensed now the spec may be violated: {', '.join(items)} "
                "cannot all be met in time at maximum speed",
                events=(event,),
            ))
        return records

    def _goals(
        self, t: float, opens: Callable[[int], bool]
    ) -> dict[str, list[tuple[Disk, float, str]]]:
        """Per robot, (disk, deadline s, item) of the goal disks it must still visit: open
        obligations, plus the propositions `opens(index)` says would open now."""
        goals: dict[str, list[tuple[Disk, float, str]]] = {}
        for index, prop in enumerate(self._props):
            disk = self._goal_disks[index]
            if disk is None or prop.item in self._disjunctive_items or index in self._either:
                continue
            window = self._obligations[index].window()
            if window is not None:
                deadline = window.end
            elif prop.trigger is not None and opens(index):
                deadline = t + prop.b
            else:
                continue
            if math.isfinite(deadline):
                goals.setdefault(disk.robot, []).append((disk, deadline, prop.item))
        return goals

    def _can_visit_in_time(
        self,
        robot: str,
        goals: list[tuple[Disk, float, str]],
        t: float,
        x: np.ndarray,
    ) -> bool:
        """Whether some order of visiting the goal disks meets every deadline at top speed."""
        return any(self._spare_s(robot, list(order), t, x) >= 0.0
                   for order in itertools.permutations(goals[:MAX_GOALS_PER_ROBOT]))

    def _spare_s(self, robot: str, goals: list[tuple[Disk, float, str]], t: float,
                 x: np.ndarray) -> float:
        """Time to spare (s) at the tightest deadline when visiting the goal disks in this
        order at top speed (negative: one is missed)."""
        arrivals = self._arrivals(robot, [disk for disk, _, _ in goals], t, x)
        return min((deadline - arrival
                    for (_, deadline, _), arrival in zip(goals, arrivals, strict=True)),
                   default=math.inf)

    def _round_trip_spare_s(self, robot: str, rearming: tuple[Disk, float, str],
                            goals: list[tuple[Disk, float, str]], within_s: float, t: float,
                            x: np.ndarray) -> float:
        """Time to spare (s) when the robot first reaches the re-arming goal, then visits the
        other goals in order and is back in it within `within_s` of leaving it."""
        disk, deadline, _ = rearming
        arrivals = self._arrivals(robot, [disk, *(other for other, _, _ in goals), disk], t, x)
        spares = [deadline - arrivals[0], arrivals[0] + within_s - arrivals[-1]]
        spares += [other_deadline - arrival
                   for (_, other_deadline, _), arrival in zip(goals, arrivals[1:-1], strict=True)]
        return min(spares)

    def _arrivals(self, robot: str, disks: list[Disk], t: float, x: np.ndarray) -> list[float]:
        """Mission times (s) the robot reaches each disk in turn at top speed, a Create 2
        turning on the spot (at its top turn rate) to face each next goal, or its back to it
        (it backs up when that is the smaller turn)."""
        index = self._robot_index[robot]
        here = (float(x[3 * index]), float(x[3 * index + 1]))
        heading = float(x[3 * index + 2])
        speed, turn_rate = self._robot_speed[robot], self._robot_turn_rate[robot]
        now = t
        arrivals = []
        for disk in disks:
            center = disk.center
            gap = math.dist(here, center)
            travel = disk_travel_m(here, disk)
            if travel > 0.0 and turn_rate:
                bearing = math.atan2(center[1] - here[1], center[0] - here[0])
                turn = abs(math.remainder(bearing - heading, 2.0 * math.pi))
                if turn > 0.5 * math.pi:  # backwards: the robot keeps its heading reversed
                    turn = math.pi - turn
                    bearing += math.pi
                now += turn / turn_rate
                heading = bearing
            now += travel / speed
            arrivals.append(now)
            if gap > 0.0:
                keep = min(1.0, travel / gap)
                here = (here[0] + (center[0] - here[0]) * keep,
                        here[1] + (center[1] - here[1]) * keep)
        return arrivals

    def snapshot(self) -> dict:
        """The run's planning state as plain JSON data (the base station's journal): the joint
        state and the edges aimed for, each proposition's open instants (mission s), the CBFs
        switched on, the plan sequence number. `restore` takes it back on a planner of the
        same mission."""
        return {
            "state": list(self._state),
            "seq": self._seq,
            "target": [None if target is None else list(target) for target in self._target],
            "open": {prop.name: list(obligations._open)
                     for prop, obligations in zip(self._props, self._obligations, strict=True)},
            "cbf_on": {name: [on.t_on, on.h0, on.window.t_int, on.window.start,
                              _end_to_json(on.window.end)]
                       for name, on in self._cbf_on.items()},
            "static_on": self._static.snapshot(),
            "armed": {name: armed.snapshot() for name, armed in self._armed.items()},
            "latched": {name: latch.snapshot() for name, latch in self._latches.items()},
            "missing": sorted(self._props[index].name for index in self._missing),
            "violated": sorted(self._violated),
        }

    def restore(self, snapshot: dict) -> None:
        """Continue from a `snapshot()`; ValueError (saying what is wrong) if it is not one of
        this mission's, and then nothing is changed."""
        index_of = {prop.name: index for index, prop in enumerate(self._props)}
        sizes = [automaton.num_states for automaton in self._automata]
        try:
            state, seq = snapshot["state"], snapshot["seq"]
            if not (isinstance(state, list) and len(state) == len(sizes)
                    and all(_is_int(value) and 0 <= value < size
                            for value, size in zip(state, sizes, strict=True))
                    and _is_int(seq) and seq >= 0):
                raise ValueError("joint state or seq out of range")
            targets = snapshot["target"]
            if not (isinstance(targets, list) and len(targets) == len(sizes)):
                raise ValueError("bad targets")
            target_list: list[tuple[int, int] | None] = []
            for target, size in zip(targets, sizes, strict=True):
                if target is not None and not (
                        isinstance(target, list) and len(target) == 2
                        and all(_is_int(value) for value in target)
                        and 0 <= target[0] < size and target[1] >= 0):
                    raise ValueError("bad target")
                target_list.append(None if target is None else (target[0], target[1]))
            opened = snapshot["open"]
            if not isinstance(opened, dict) or set(opened) != set(index_of):
                raise ValueError("the open instants are not of this mission's propositions")
            instants = {name: [_finite(value) for value in values]
                        for name, values in opened.items()}
            cbf_on = {}
            for name, (t_on, h0, t_int, start, end) in snapshot["cbf_on"].items():
                if name not in index_of:
                    raise ValueError(f"unknown proposition {name!r}")
                window = Window(_finite(t_int), _finite(start),
                                math.inf if end is None else _finite(end))
                cbf_on[name] = _CbfOn(_finite(t_on), _finite(h0), window)
            static_on = self._static.checked(snapshot["static_on"])
            armed = snapshot["armed"]
            if not (isinstance(armed, dict) and set(armed) == set(self._armed)):
                raise ValueError("the arming histories are not of this mission's patrols")
            histories = {name: self._armed[name].checked(history)
                         for name, history in armed.items()}
            latched = snapshot["latched"]
            if not (isinstance(latched, dict) and set(latched) == set(self._latches)):
                raise ValueError("the latches are not of this mission's conditions")
            latches = {name: self._latches[name].checked(seen) for name, seen in latched.items()}
            missing = {index_of[name] for name in snapshot["missing"]}
            violated = set(snapshot["violated"])
            if not all(_is_int(number) and 0 <= number < len(sizes) for number in violated):
                raise ValueError("violated components out of range")
        except (KeyError, TypeError, AttributeError) as error:
            raise ValueError(f"not a planner snapshot ({type(error).__name__}: {error})") \
                from None
        self._state, self._seq, self._target = list(state), seq, target_list
        for prop, obligations, judged in zip(self._props, self._obligations, self._judged,
                                             strict=True):
            for kept in (obligations, judged):  # the journal keeps one set; both start from it
                kept._open.clear()
                kept._open.extend(instants[prop.name])
        self._cbf_on = cbf_on
        self._static.restore(static_on)
        for name, history in histories.items():
            self._armed[name].restore(history)
        for name, seen in latches.items():
            self._latches[name].restore(seen)
        self._missing = missing
        self._violated = violated
        self._last_key = None


def _end_to_json(value: float) -> float | None:
    return None if math.isinf(value) else value


def _is_int(value: object) -> bool:
    return isinstance(value, int) and not isinstance(value, bool)


def _finite(value: object) -> float:
    """`value` as a float if it is a finite JSON number, else ValueError."""
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise ValueError(f"{value!r} is not a finite number")
    return float(value)

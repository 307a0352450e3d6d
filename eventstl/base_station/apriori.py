"""A-priori feedback (paper Sec. V "Feedback", Sec. VI-B): what may go wrong, before any run.

Four checks, each a list of plain-words `Feedback` records:

1. conflict: a transition of a component automaton asks for controllable propositions whose
   predicates cannot hold together, so their CBFs would fight; or two items (components) may be
   pursued at once and their propositions cannot hold together. Across components the checks
   stay pairwise (each pair of items that share a robot or are tied by a separation, with the
   separations among their robots), plus groups of up to MAX_JOINT_ITEMS items whose goal disks
   lie closer together than a separation they must keep (where three or more robots can crowd
   one place). Untriggered goals whose windows never meet are never asked for together. One
   robot's disks (inside or outside) are decided exactly both ways; two robots held in disks
   too close together for a required separation are proven to conflict exactly; anything else
   (general predicates, several robots coupled by separations) is compatible iff a search
   finds a witness state where every h >= 0, and reported as "possibly conflicting" when it
   finds none. Reported once per set of items, with when it can arise and how many
   transitions ask for it.
2. inadmissible_events: in a reachable state, combinations of the uncontrollable inputs
   (events, and COND propositions) that no out-edge allows, counting only the edges whose
   required propositions can hold together: if the environment does that there, the spec
   fails whatever the robots do. Summarised per combination, not per state. Checked per
   component, and on the explicit product of each pair of components found to conflict (only
   a conflict between items can make inputs inadmissible that each item alone admits).
3. realizability: Spot's game solver with the inputs uncontrolled and the conflicts of (1)
   forbidden (`G !(p & q)`): can some order of goals meet it whatever the events do? Items
   share no output, so the spec is realizable iff each group of items tied together by
   conflicts is: one game per group, and a group of more than MAX_GAME_ITEMS items is skipped
   with a line saying so. Timing and dynamics are not part of this check.
4. timing: REACH goals no robot can reach before its deadline at its top speed (disks, by
   distance; heading-only predicates, by turn rate; others are skipped because no exact
   distance to their set is known). Top-level goals start from the start pose; triggered goals
   from the worst place the robot may be when the trigger comes: its start, any point of its
   other goal and hold disks (the distance to a disk is convex, so the segments between them
   are covered), and any heading.

Whether a set of propositions can hold together is decided by `compatibility.py`'s
`CompatibilityChecker`, which is also the planner's run-time oracle.
"""

from __future__ import annotations

import itertools
import math
import time
from dataclasses import dataclass

import numpy as np
import spot
from spot import buddy

from eventstl.base_station.automaton import (
    Automaton,
    Edge,
    ProductAutomaton,
    explicit_product,
    set_bits,
)
from eventstl.base_station.compatibility import (
    CompatibilityChecker,
    Conflict,
    disk_phrase,
    join_words,
    number_text,
)
from eventstl.feedback import Feedback, FeedbackKind, Severity
from eventstl.geometry import GEOMETRY_TOLERANCE, Disk, disk_travel_m
from eventstl.spec.abstraction import (
    COND,
    HOLD,
    REACH,
    Abstraction,
    Antecedent,
    Once,
    Proposition,
    condition_text,
    spot_ap,
)
from eventstl.spec.ast import Conj, EventExpr, EventRef, Mission, event_names
from eventstl.spec.predicates import CompiledPredicate, Separation

MAX_INPUTS_ENUMERATED = 10
"""Inadmissible-input enumeration covers 2^inputs combinations per state; more is skipped."""
HEADING_GRID_STEP_RAD = 1e-3
MAX_JOINT_ITEMS = 4
"""Groups of at most this many items crowding one place are checked jointly (module doc)."""
MAX_GAME_ITEMS = 12
"""Realizability games over more items tied by conflicts than this are skipped."""


def apriori_feedback(
    mission: Mission,
    abstraction: Abstraction,
    product: ProductAutomaton,
    checker: CompatibilityChecker | None = None,
) -> list[Feedback]:
    """All four checks of the module docstring, conflicts first, realizability last."""
    checker = checker or CompatibilityChecker(mission, abstraction)
    conflicts = find_conflicts(abstraction, product, checker)
    feedback = [conflict_feedback(abstraction, group) for group in conflicts]
    feedback += inadmissible_feedback(abstraction, product, checker, conflicts)
    feedback += timing_feedback(mission, abstraction)
    every_conflict = [conflict for group in conflicts for conflict in group.conflicts]
    feedback.append(realizability_feedback(abstraction, product, every_conflict))
    return feedback


# --- (1) conflicting CBFs -----------------------------------------------------------------


@dataclass(frozen=True)
class ConflictGroup:
    """The conflicts found between one set of items, with how many transitions ask for them.

    `transitions` counts the edges of the items' automata that ask for the conflict (all of it
    within one item; a part of it when it spans items), out of `of` edges of those automata;
    `within_item` is whether a single component automaton asks for it all on one edge;
    `avoidable` whether that component still reaches its accepting cycles over transitions that
    ask for no conflict (the planner keeps to those: the alternatives of `G[a,b] (A | B)`).
    """

    items: tuple[str, ...]
    conflicts: tuple[Conflict, ...]
    transitions: int
    of: int
    within_item: bool
    avoidable: bool = False


def find_conflicts(
    abstraction: Abstraction, product: ProductAutomaton, checker: CompatibilityChecker
) -> list[ConflictGroup]:
    """Conflicts of the required propositions: per component, between pairs of components,
    and in groups crowding one place (module docstring, check 1), grouped by items."""
    plan = _ConflictSearch(abstraction, product, checker)
    return plan.run()


class _ConflictSearch:
    """The sets of propositions that may be asked for together, and their conflicts."""

    def __init__(
        self, abstraction: Abstraction, product: ProductAutomaton, checker: CompatibilityChecker
    ) -> None:
        self.abstraction = abstraction
        self.product = product
        self.checker = checker
        self.components = [component.automaton for component in product.components]
        robot_of_bit: dict[int, frozenset[str]] = {}
        self.tie_mask = 0  # top-level holds over several robots (separations): see _ties
        for prop in abstraction.propositions:
            bit = product.ap_bit[prop.name]
            robot_of_bit[bit] = frozenset(prop.robots)
            if prop.kind == HOLD and prop.trigger is None and len(prop.robots) > 1:
                self.tie_mask |= 1 << bit
        self.robots_of_bit = robot_of_bit
        self.ties_of_robot: dict[str, list[int]] = {}
        for bit in set_bits(self.tie_mask):
            for robot in robot_of_bit[bit]:
                self.ties_of_robot.setdefault(robot, []).append(bit)
        self.props_by_bit = {product.ap_bit[prop.name]: prop for prop in abstraction.propositions}
        self.separation: dict[frozenset[str], float] = {}
        for bit in set_bits(self.tie_mask):
            for index in self.props_by_bit[bit].predicates:
                shape = abstraction.predicates[index].shape
                if isinstance(shape, Separation):
                    pair = frozenset(shape.robots)
                    self.separation[pair] = max(self.separation.get(pair, 0.0), shape.distance)
        self.required = [self._required_sets(automaton) for automaton in self.components]
        self.found: dict[tuple[str, ...], list[Conflict]] = {}

    def run(self) -> list[ConflictGroup]:
        for sets in self.required:
            # biggest sets first: their witnesses answer their subsets
            for required in sorted(sets, key=lambda mask: -mask.bit_count()):
                self._record(required)
        goals = [[mask & ~self.tie_mask for mask in sets if mask & ~self.tie_mask]
                 for sets in self.required]
        disks = [self._goal_disks(sets) for sets in goals]
        for first, second in itertools.combinations(range(len(goals)), 2):
            for left, right in itertools.product(goals[first], goals[second]):
                if self._may_interact(left, right, disks[first], disks[second]):
                    self._record(left | right | self._ties(left | right))
        for group in self._crowded_groups(disks):
            for choice in itertools.product(*(goals[number] for number in group)):
                union = 0
                for mask in choice:
                    union |= mask
                self._record(union | self._ties(union))
        return [self._group(items, conflicts) for items, conflicts in self.found.items()]

    def _required_sets(self, automaton: Automaton) -> dict[int, int]:
        """Required controllable masks of the reachable edges -> how many edges ask for each."""
        sets: dict[int, int] = {}
        for state in automaton.reachable_states():
            for edge in automaton.edges_from(state):
                for required in {positive & automaton.controllable_mask
                                 for positive, _ in edge.cubes}:
                    if required:
                        sets[required] = sets.get(required, 0) + 1
        return sets

    def _robots(self, mask: int) -> frozenset[str]:
        return frozenset().union(*(self.robots_of_bit[bit] for bit in set_bits(mask)))

    def _ties(self, mask: int) -> int:
        """The separations (multi-robot top-level holds) among the robots of `mask`."""
        robots = self._robots(mask)
        ties = 0
        for robot in robots:
            for bit in self.ties_of_robot.get(robot, ()):
                if self.robots_of_bit[bit] <= robots:
                    ties |= 1 << bit
        return ties

    def _record(self, required: int) -> None:
        for conflict in self.checker.conflicts_in(self.product.names(required)):
            group = self.found.setdefault(conflict.items, [])
            if conflict not in group:
                group.append(conflict)

    def _goal_disks(self, sets: list[int]) -> list[Disk] | None:
        """The inside-disk predicates of a component's goals; None if a goal is anything else
        (then nothing geometric can rule out an interaction)."""
        shapes = []
        for mask in sets:
            for bit in set_bits(mask):
                prop = self.props_by_bit[bit]
                for index in prop.predicates:
                    shape = self.abstraction.predicates[index].shape
                    if not (isinstance(shape, Disk) and shape.inside):
                        return None
                    shapes.append(shape)
        return shapes

    def _may_interact(self, left: int, right: int, left_disks: list[Disk] | None,
                      right_disks: list[Disk] | None) -> bool:
        """Whether two goal sets can conflict: they share a robot, or a separation ties their
        robots and their disks lie closer together than it (or are not all disks)."""
        if not self._windows_meet(left, right):
            return False
        left_robots, right_robots = self._robots(left), self._robots(right)
        if left_robots & right_robots:
            return True
        if not self._ties(left | right):
            return False
        if left_disks is None or right_disks is None:
            return True
        return any(_crowds(a, b, self.separation) for a in left_disks for b in right_disks)

    def _windows_meet(self, left: int, right: int) -> bool:
        """False when the clock alone decides every window of both sets (`Abstraction.span`)
        and each of `left`'s spans (s) ends before each of `right`'s begins, or the other way
        round: the planner never asks for such goals at the same time."""
        left_spans = [self.abstraction.span(self.props_by_bit[bit]) for bit in set_bits(left)]
        right_spans = [self.abstraction.span(self.props_by_bit[bit]) for bit in set_bits(right)]
        if None in left_spans or None in right_spans:
            return True
        return any(first[0] <= second[1] and second[0] <= first[1]
                   for first in left_spans for second in right_spans)

    def _crowded_groups(self, disks: list[list[Disk] | None]) -> list[tuple[int, ...]]:
        """Sets of 3..MAX_JOINT_ITEMS components, connected by goal disks of different robots
        that lie closer together than a separation those robots must keep."""
        neighbours: dict[int, set[int]] = {number: set() for number in range(len(disks))}
        for first, second in itertools.combinations(range(len(disks)), 2):
            if any(_crowds(a, b, self.separation) for a in disks[first] or ()
                   for b in disks[second] or ()):
                neighbours[first].add(second)
                neighbours[second].add(first)
        groups: set[tuple[int, ...]] = set()
        frontier = [(number,) for number in neighbours if neighbours[number]]
        while frontier:
            group = frontier.pop()
            if len(group) >= 3:
                groups.add(group)
            if len(group) == MAX_JOINT_ITEMS:
                continue
            for member in group:
                for other in neighbours[member]:
                    if other > max(group):
                        frontier.append(group + (other,))
        return sorted(groups)

    def _group(self, items: tuple[str, ...], conflicts: list[Conflict]) -> ConflictGroup:
        numbers = _components_of(self.product, conflicts)
        masks = [self.product.mask(conflict.propositions) for conflict in conflicts]
        within = len(numbers) == 1
        transitions = of = 0
        for number in numbers:
            automaton = self.components[number]
            of += automaton.num_edges
            for out in automaton.edges:
                for edge in out:
                    cubes = [positive & automaton.controllable_mask for positive, _ in edge.cubes]
                    if within:
                        asks = any(cube & mask == mask for cube in cubes for mask in masks)
                    else:
                        asks = any(cube & mask for cube in cubes for mask in masks)
                    transitions += asks
        avoidable = within and self._accepts_without_conflicts(self.components[numbers[0]])
        return ConflictGroup(items, tuple(conflicts), transitions, of, within, avoidable)

    def _accepts_without_conflicts(self, automaton: Automaton) -> bool:
        """Whether an accepting cycle is reachable over edges with a cube that can hold."""
        def usable(edge: Edge) -> bool:
            return any(self.checker(automaton.names(positive & automaton.controllable_mask))
                       for positive, _ in edge.cubes)

        return automaton.distance_to_accepting_cycle(usable)[automaton.initial] is not None


def _components_of(product: ProductAutomaton, conflicts: list[Conflict]) -> list[int]:
    """The components whose propositions take part in the conflicts (an item split into parts
    has several components; a conflict may lie inside one of them or span them)."""
    names = {name for conflict in conflicts for name in conflict.propositions}
    return [number for number, component in enumerate(product.components)
            if component.propositions & names]


def _crowds(first: Disk, second: Disk, separation: dict[frozenset[str], float]) -> bool:
    """Whether two robots' goal disks lie closer together than the robots must stay apart."""
    if first.robot == second.robot:
        return False
    distance = separation.get(frozenset((first.robot, second.robot)))
    if distance is None:
        return False
    gap = math.dist(first.center, second.center) - first.radius - second.radius
    return gap < distance


def conflict_feedback(abstraction: Abstraction, group: ConflictGroup) -> Feedback:
    props = [
        abstraction.proposition(name)
        for name in dict.fromkeys(n for c in group.conflicts for n in c.propositions)
    ]
    reasons = "; ".join(dict.fromkeys(conflict.reason for conflict in group.conflicts))
    exact = all(conflict.exact for conflict in group.conflicts)
    severity = Severity.WARNING
    if len(group.items) == 1 and group.avoidable:
        severity = Severity.INFO
        head = (f"{group.items[0]} asks on some transitions for what cannot hold together "
                f"({reasons}); its other transitions avoid it and the planner keeps to them")
    elif len(group.items) == 1 and group.within_item:
        head = f"{group.items[0]} {'can never hold' if exact else 'may never hold'}: {reasons}"
    elif len(group.items) == 1:
        head = f"the parts of {group.items[0]} joined by '&' may conflict: {reasons}"
    else:
        head = f"{join_words(list(group.items), 'and')} may conflict: {reasons}"
    if group.within_item:
        noun = "it" if len(group.items) == 1 else "them together"
        share = f"{group.transitions} of {group.of} transitions ask for {noun}"
    else:
        share = (f"{group.transitions} of the {group.of} transitions of their automata ask for "
                 "a part of it")
    arises = _when_it_arises(abstraction, props, group.items, group.within_item)
    message = f"{head}; {arises} ({share})"
    return Feedback(
        kind=FeedbackKind.CONFLICT,
        severity=severity,
        items=group.items,
        robots=tuple(dict.fromkeys(r for c in group.conflicts for r in c.robots)),
        propositions=tuple(prop.name for prop in props),
        events=_trigger_events(abstraction, props),
        message=message,
        data={"exact": exact, "transitions": group.transitions, "of": group.of},
    )


def _when_it_arises(abstraction: Abstraction, props: list[Proposition],
                    items: tuple[str, ...], one_automaton: bool) -> str:
    """When the automata can ask for these propositions together, from their items' shapes
    (`one_automaton`: one component asks for them all on one edge)."""
    antecedents = [abstraction.antecedent(prop) for prop in props]  # None: opened by the clock
    triggered = [cond for cond in antecedents if cond is not None]
    reach = list(dict.fromkeys(p.item for p, cond in zip(props, antecedents, strict=True)
                               if cond is None and p.kind == REACH))
    hold = list(dict.fromkeys(p.item for p, cond in zip(props, antecedents, strict=True)
                              if cond is None and p.kind != REACH))
    if triggered:
        triggers = list(dict.fromkeys(_trigger_phrase(cond) for cond in triggered))
        text = f"this arises if {join_words(triggers, 'and')}"
        if reach:
            text += f" before {join_words(reach, 'or')} is met"
        if hold:
            text += f" while {join_words(hold, 'and')} must hold"
        return text
    if len(items) == 1 and one_automaton:
        return "it is asked for from the start"
    if reach and hold:
        return (
            f"this arises whenever {join_words(reach, 'or')} is pursued while "
            f"{join_words(hold, 'and')} must hold"
        )
    if reach:
        return (
            "this arises only if they are pursued at the same time; meeting them one after "
            "the other avoids it"
        )
    return "this arises whenever their windows overlap"


def _trigger_phrase(trigger: Antecedent | None) -> str:
    if isinstance(trigger, Conj):
        return f"{condition_text(trigger)} holds"
    if isinstance(trigger, EventRef):
        return f"{trigger.name} is sensed"
    return f"{condition_text(trigger)} is sensed" if trigger is not None else ""


def _trigger_events(abstraction: Abstraction, props: list[Proposition]) -> tuple[str, ...]:
    names: list[str] = []
    for prop in props:
        antecedent = abstraction.antecedent(prop)
        conditions = ((*antecedent.outer, antecedent.cond) if isinstance(antecedent, Once)
                      else (antecedent,))
        for condition in conditions:
            if isinstance(condition, EventExpr):
                names += event_names(condition)
    return tuple(dict.fromkeys(names))


# --- (2) inadmissible environment behaviours ------------------------------------------------


def inadmissible_feedback(
    abstraction: Abstraction,
    product: ProductAutomaton,
    checker: CompatibilityChecker,
    conflicts: list[ConflictGroup],
) -> list[Feedback]:
    """Input combinations some reachable state cannot follow (module docstring, check 2): per
    component, and on the product of each pair of components that conflict."""
    parts = [(component.items, component.automaton) for component in product.components]
    pairs = set()
    for group in conflicts:
        involved = _components_of(product, list(group.conflicts))
        pairs.update(itertools.combinations(involved, 2))
    for first, second in sorted(pairs):
        automata = [product.components[first].automaton, product.components[second].automaton]
        items = tuple(dict.fromkeys(product.components[first].items
                                    + product.components[second].items))
        parts.append((items, explicit_product(automata)))
    feedback: list[Feedback] = []
    seen: set[tuple[object, ...]] = set()
    for items, automaton in parts:
        for entry in _inadmissible_in(abstraction, automaton, checker, items):
            key = (entry.data.get("inputs"), entry.items, entry.severity)
            if key not in seen:
                seen.add(key)
                feedback.append(entry)
    return feedback


def _inadmissible_in(
    abstraction: Abstraction, automaton: Automaton, checker: CompatibilityChecker,
    items: tuple[str, ...],
) -> list[Feedback]:
    """Check 2 on one automaton (a component, or the product of two) over the inputs its
    labels mention."""
    mentioned = 0
    for out in automaton.edges:
        for edge in out:
            for positive, negative in edge.cubes:
                mentioned |= positive | negative
    inputs = [automaton.ap_bit[name] for name in abstraction.uncontrollable
              if mentioned >> automaton.ap_bit[name] & 1]
    if len(inputs) > MAX_INPUTS_ENUMERATED:
        return [
            Feedback(
                kind=FeedbackKind.INADMISSIBLE_EVENTS,
                severity=Severity.INFO,
                items=(),
                robots=(),
                propositions=(),
                events=abstraction.events,
                message=f"inadmissible events not checked for {join_words(list(items), 'and')}: "
                f"{len(inputs)} inputs are more than the {MAX_INPUTS_ENUMERATED} this check "
                "enumerates",
            )
        ]
    input_mask = sum(1 << bit for bit in inputs)
    valuations = [
        sum(1 << bit for bit, on in zip(inputs, values, strict=True) if on)
        for values in itertools.product((False, True), repeat=len(inputs))
    ]
    compatible: dict[int, bool] = {}

    def usable_cube(positive: int) -> bool:
        required = positive & automaton.controllable_mask
        if required not in compatible:
            compatible[required] = checker(automaton.names(required))
        return compatible[required]

    def cube_allows(cube: tuple[int, int], valuation: int) -> bool:
        positive, negative = cube
        return positive & input_mask & ~valuation == 0 and negative & input_mask & valuation == 0

    reachable = automaton.reachable_states(
        lambda edge: any(usable_cube(positive) for positive, _ in edge.cubes)
    )
    by_disallowed: dict[frozenset[int], list[int]] = {}
    blocked_by: dict[frozenset[int], set[tuple[str, ...]]] = {}
    for state in sorted(reachable):
        cubes = [cube for edge in automaton.edges_from(state) for cube in edge.cubes]
        disallowed = frozenset(
            valuation
            for valuation in valuations
            if not any(usable_cube(cube[0]) and cube_allows(cube, valuation) for cube in cubes)
        )
        if not disallowed:
            continue
        by_disallowed.setdefault(disallowed, []).append(state)
        blockers = blocked_by.setdefault(disallowed, set())
        for cube in cubes:
            if not usable_cube(cube[0]) and any(cube_allows(cube, v) for v in disallowed):
                for conflict in checker.conflicts_in(
                    automaton.names(cube[0] & automaton.controllable_mask)
                ):
                    blockers.add(conflict.items)
    names = [automaton.ap_names[bit] for bit in inputs]
    feedback = []
    for disallowed, states in by_disallowed.items():
        formula = _valuations_text(disallowed, inputs, names)
        where = _states_text(states, len(reachable), items)
        if formula == "1":
            what = f"{where}, no transition can be taken whatever the events do"
        else:
            what = f"if {_input_phrase(formula, names)} {where}, no transition allows it"
        blockers = sorted(blocked_by[disallowed])
        if blockers:
            needs = " or ".join(join_words(list(items), "and") + " together" for items in blockers)
            why = f"only transitions that need {needs}, which conflict, would allow it"
        else:
            why = "the spec itself forbids it"
        feedback.append(
            Feedback(
                kind=FeedbackKind.INADMISSIBLE_EVENTS,
                severity=Severity.WARNING,
                items=tuple(dict.fromkeys(item for items in blockers for item in items)),
                robots=(),
                propositions=(),
                events=tuple(name for name in names if name in abstraction.events),
                message=f"{what}: the spec is then violated whatever the robots do ({why})",
                data={"inputs": formula, "states": states, "reachable": len(reachable)},
            )
        )
    return feedback


def _valuations_text(valuations: frozenset[int], inputs: list[int], names: list[str]) -> str:
    """A small Boolean formula (Spot syntax) true exactly on these input valuations."""
    bdd_dict = spot.make_bdd_dict()
    owner = spot.make_twa_graph(bdd_dict)
    variables = [buddy.bdd_ithvar(owner.register_ap(name)) for name in names]
    union = buddy.bddfalse
    for valuation in valuations:
        point = buddy.bddtrue
        for bit, variable in zip(inputs, variables, strict=True):
            point &= variable if valuation >> bit & 1 else buddy.bdd_not(variable)
        union |= point
    return spot.bdd_format_formula(bdd_dict, union)


def _input_phrase(formula: str, names: list[str]) -> str:
    if formula in names:
        return f"{formula} is sensed"
    if formula.startswith("!") and formula[1:] in names:
        return f"{formula[1:]} is off"
    return f"{formula} holds"


def _states_text(states: list[int], reachable: int, items: tuple[str, ...]) -> str:
    shown = ", ".join(str(state) for state in states[:5])
    more = ", ..." if len(states) > 5 else ""
    noun = "state" if len(states) == 1 else "states"
    return (f"in automaton {noun} {shown}{more} of {join_words(list(items), 'and')} "
            f"({len(states)} of {reachable} reachable)")


# --- (3) realizability -------------------------------------------------------------------------


def realizability_feedback(
    abstraction: Abstraction, product: ProductAutomaton, conflicts: list[Conflict]
) -> Feedback:
    """Spot's game per group of items tied by conflicts (module docstring, check 3)."""
    start = time.perf_counter()
    groups = _game_groups(product, conflicts)
    formulas, skipped, defeated = [], [], []
    for items, ltl, names in groups:
        forbidden = [
            "G !(" + " & ".join(spot_ap(name) for name in conflict.propositions) + ")"
            for conflict in conflicts
            if conflict.propositions and set(conflict.propositions) <= names
        ]
        if len(items) > MAX_GAME_ITEMS:
            skipped.append(items)
            continue
        formula = " & ".join([*(f"({part})" for part in ltl), *forbidden])
        formulas.append(formula)
        outputs = [prop.name for prop in abstraction.propositions
                   if prop.name in names and prop.kind != COND]
        game = spot.ltl_to_game(spot.formula(formula), outputs, spot.synthesis_info())
        if not spot.solve_game(game):
            defeated.append(items)
    seconds = time.perf_counter() - start
    realizable = None if skipped and not defeated else not defeated
    inputs = join_words(list(abstraction.uncontrollable), "and")
    inputs = f"{inputs} as input{'s' if len(abstraction.uncontrollable) > 1 else ''}"
    if not abstraction.uncontrollable:
        inputs = "no inputs"
    constraints = ""
    if conflicts:
        noun = "conflict" if len(conflicts) == 1 else f"{len(conflicts)} conflicts"
        constraints = f", with the {noun} above forbidden"
    if defeated:
        which = "; ".join(join_words(list(items), "and") for items in defeated)
        verdict = (
            f"the abstract spec is not realizable with {inputs}{constraints}: some "
            f"sequence of events defeats every strategy of the robots (items {which})"
        )
    elif skipped:
        which = "; ".join(f"{join_words(list(items[:3]), 'and')}{' ...' if len(items) > 3 else ''}"
                          for items in skipped)
        verdict = (
            f"realizability not checked for {len(skipped)} group(s) of more than "
            f"{MAX_GAME_ITEMS} items tied together by conflicts ({which}); every other group "
            f"is realizable with {inputs}{constraints}"
        )
    else:
        verdict = (
            f"the abstract spec is realizable with {inputs}{constraints}: some order of "
            "the goals meets it whatever the events do"
        )
    return Feedback(
        kind=FeedbackKind.REALIZABILITY,
        severity=Severity.WARNING if defeated else Severity.INFO,
        items=tuple(item for items in defeated for item in items),
        robots=(),
        propositions=tuple(abstraction.controllable),
        events=abstraction.events,
        message=f"{verdict} (Spot, {len(formulas)} game(s), {seconds:.2f} s; deadlines and "
        "dynamics are not part of this check)",
        data={"realizable": realizable, "time_s": seconds, "formula": " & ".join(formulas),
              "games": len(formulas), "skipped": [list(items) for items in skipped]},
    )


def _game_groups(
    product: ProductAutomaton, conflicts: list[Conflict]
) -> list[tuple[tuple[str, ...], list[str], frozenset[str]]]:
    """Components joined when a conflict spans them: (items, their LTL formulas, their
    propositions) per group."""
    parent = list(range(len(product.components)))

    def root(number: int) -> int:
        while parent[number] != number:
            parent[number] = parent[parent[number]]
            number = parent[number]
        return number

    for conflict in conflicts:
        numbers = _components_of(product, [conflict])
        for other in numbers[1:]:
            parent[root(other)] = root(numbers[0])
    groups: dict[int, list[int]] = {}
    for number in range(len(product.components)):
        groups.setdefault(root(number), []).append(number)
    return [
        (tuple(dict.fromkeys(item for n in members for item in product.components[n].items)),
         [product.components[n].ltl for n in members],
         frozenset().union(*(product.components[n].propositions for n in members)))
        for members in groups.values()
    ]


# --- (4) timing --------------------------------------------------------------------------------


def timing_feedback(mission: Mission, abstraction: Abstraction) -> list[Feedback]:
    """REACH goals that cannot be met before their deadlines at top speed (module docstring)."""
    feedback = []
    for prop in abstraction.propositions:
        if prop.kind != REACH:
            continue
        for index in prop.predicates:
            compiled = abstraction.predicates[index]
            if isinstance(compiled.shape, Disk):
                late = _disk_lateness(mission, abstraction, prop, compiled.shape)
            else:
                late = _heading_lateness(mission, prop, compiled)
            if late is not None:
                robot, needed_s, explanation = late
                feedback.append(
                    Feedback(
                        kind=FeedbackKind.TIMING,
                        severity=Severity.WARNING,
                        items=(prop.item,),
                        robots=(robot,),
                        propositions=(prop.name,),
                        events=_trigger_events(abstraction, [prop]),
                        message=f"{prop.item} cannot be met in time: {explanation}",
                        data={"needed_s": needed_s, "deadline_s": prop.b},
                    )
                )
    return feedback


def _disk_lateness(
    mission: Mission, abstraction: Abstraction, prop: Proposition, disk: Disk
) -> tuple[str, float, str] | None:
    robot = mission.robot(disk.robot)
    speed = robot.max_linear_speed_m_s()
    origins = [("from its start", (robot.start[0], robot.start[1]))]
    if prop.trigger is not None:
        for other in abstraction.propositions:
            if other.name == prop.name or other.kind == COND:
                continue
            for index in other.predicates:
                shape = abstraction.predicates[index].shape
                if isinstance(shape, Disk) and shape.robot == disk.robot and shape.inside:
                    origins.append(
                        (
                            f"from the far side of {other.item}'s region",
                            _far_point(shape, disk.center),
                        )
                    )
    worst = max(origins, key=lambda origin: disk_travel_m(origin[1], disk))
    distance = disk_travel_m(worst[1], disk)
    needed_s = distance / speed
    if needed_s <= prop.b + GEOMETRY_TOLERANCE:
        return None
    after = _after_trigger(prop)
    explanation = (
        f"{disk.robot} needs at least {needed_s:.1f} s to get {disk_phrase(disk)} {worst[0]} "
        f"({number_text(distance)} m at {number_text(speed)} m/s), but has "
        f"{number_text(prop.b)} s{after}"
    )
    return disk.robot, needed_s, explanation


def _heading_lateness(
    mission: Mission, prop: Proposition, compiled: CompiledPredicate
) -> tuple[str, float, str] | None:
    """Lateness of a predicate on one robot's heading only, by turn rate; None if not one.

    h is sampled every HEADING_GRID_STEP_RAD over every heading the robot could turn to in
    time; the turn needed is the distance to the nearest sample that holds, less one step.
    """
    indices = compiled.state_indices
    if len(indices) != 1 or indices[0] % 3 != 2:
        return None
    number = indices[0] // 3
    robot = mission.robots[number]
    rate = robot.max_turn_rate_rad_s()
    if prop.trigger is None:
        origins = np.array([robot.start[2]])
        where = "from its start heading"
    else:
        origins = np.arange(-math.pi, math.pi, 0.01)
        where = "from the worst heading it may have"
    span = math.pi + rate * prop.b
    headings = np.arange(origins[0] - span, origins[-1] + span, HEADING_GRID_STEP_RAD)
    trace = np.tile([value for r in mission.robots for value in r.start], (len(headings), 1))
    trace[:, 3 * number + 2] = headings
    holds = headings[compiled.values(trace) >= 0.0]
    if len(holds) == 0:
        return None  # never holds in reach: the conflict check reports it
    after = np.clip(np.searchsorted(holds, origins), 0, len(holds) - 1)
    before = np.clip(after - 1, 0, len(holds) - 1)
    nearest = np.minimum(np.abs(holds[after] - origins), np.abs(holds[before] - origins))
    needed_rad = max(0.0, float(np.max(nearest)) - HEADING_GRID_STEP_RAD)
    needed_s = needed_rad / rate
    if needed_s <= prop.b + GEOMETRY_TOLERANCE:
        return None
    explanation = (
        f"{robot.name} needs at least {needed_s:.1f} s to turn until {compiled.predicate.text} "
        f"{where} ({needed_rad:.2f} rad at {number_text(rate)} rad/s), but has "
        f"{number_text(prop.b)} s{_after_trigger(prop)}"
    )
    return robot.name, needed_s, explanation


def _after_trigger(prop: Proposition) -> str:
    return "" if prop.trigger is None else f" after {condition_text(prop.trigger)}"


def _far_point(disk: Disk, away_from: tuple[float, float]) -> tuple[float, float]:
    """The point of `disk` farthest from `away_from`."""
    dx, dy = disk.center[0] - away_from[0], disk.center[1] - away_from[1]
    length = math.hypot(dx, dy)
    if length == 0.0:
        dx, dy, length = 1.0, 0.0, 1.0
    return (disk.center[0] + disk.radius * dx / length, disk.center[1] + disk.radius * dy / length)

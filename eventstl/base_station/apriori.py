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

`CompatibilityChecker` is also the planner's oracle: `checker(names)` says whether a set of
propositions can hold together, so the planner never aims for an edge that needs a conflict.
"""

from __future__ import annotations

import itertools
import math
import time
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field

import numpy as np
import spot
from spot import buddy

from eventstl.base_station.automaton import (
    Automaton,
    ProductAutomaton,
    explicit_product,
    set_bits,
)
from eventstl.spec.abstraction import (
    COND,
    HOLD,
    REACH,
    Abstraction,
    AfterReach,
    EveryInstant,
    Proposition,
    condition_text,
    spot_ap,
)
from eventstl.spec.ast import Conj, EventAnd, EventExpr, EventNot, EventOr, EventRef, Mission
from eventstl.spec.predicates import CompiledPredicate, Disk, Separation

WARNING = "warning"
INFO = "info"

SEARCH_RANDOM_STARTS = 6
SEARCH_SWEEPS = 60
SEARCH_MARGIN = 1e-4
"""Projections aim this far (m or rad) inside each predicate's set, so the witness is robust."""
GEOMETRY_TOLERANCE = 1e-9
"""Touching disks count as meeting (h >= 0 is a closed set)."""
MAX_INPUTS_ENUMERATED = 10
"""Inadmissible-input enumeration covers 2^inputs combinations per state; more is skipped."""
HEADING_GRID_STEP_RAD = 1e-3
MAX_JOINT_ITEMS = 4
"""Groups of at most this many items crowding one place are checked jointly (module doc)."""
MAX_GAME_ITEMS = 12
"""Realizability games over more items tied by conflicts than this are skipped."""


@dataclass(frozen=True)
class Feedback:
    """One piece of a-priori feedback, in plain words and as data.

    `kind` is conflict, inadmissible_events, realizability or timing; `severity` warning or
    info; `data` holds the numbers behind the message (JSON-ready).
    """

    kind: str
    severity: str
    items: tuple[str, ...]
    robots: tuple[str, ...]
    propositions: tuple[str, ...]
    events: tuple[str, ...]
    message: str
    data: Mapping[str, object] = field(default_factory=dict)

    def to_dict(self) -> dict[str, object]:
        return {
            "kind": self.kind,
            "severity": self.severity,
            "items": list(self.items),
            "robots": list(self.robots),
            "propositions": list(self.propositions),
            "events": list(self.events),
            "message": self.message,
            "data": dict(self.data),
        }


@dataclass(frozen=True)
class Conflict:
    """A minimal set of propositions whose predicates cannot (exact) or may not hold together."""

    propositions: tuple[str, ...]
    items: tuple[str, ...]
    robots: tuple[str, ...]
    exact: bool
    reason: str


@dataclass(frozen=True)
class _PredicateConflict:
    mask: int  # bit i: abstraction.predicates[i]
    exact: bool
    reason: str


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


class CompatibilityChecker:
    """Whether sets of propositions can hold together at one state x (all their h(x) >= 0).

    Results are cached: every witness state found and every minimal conflict proven, so a set
    inside a known witness's satisfied set or around a known conflict is answered at once.
    Robots that no predicate couples are decided separately.
    """

    def __init__(self, mission: Mission, abstraction: Abstraction, seed: int = 0) -> None:
        self._abstraction = abstraction
        self._predicates = abstraction.predicates
        self._props = {prop.name: prop for prop in abstraction.propositions}
        self._order = {prop.name: number for number, prop in enumerate(abstraction.propositions)}
        self._start = np.array([value for robot in mission.robots for value in robot.start])
        robot_number = {name: number for number, name in enumerate(mission.robot_names)}
        self._robot_names = mission.robot_names
        self._predicate_robots = [
            frozenset(robot_number[name] for name in compiled.robots)
            for compiled in self._predicates
        ]
        self._robot_predicates: list[list[int]] = [[] for _ in mission.robots]
        for index, robots in enumerate(self._predicate_robots):
            for robot in robots:
                self._robot_predicates[robot].append(index)
        self._low, self._high = self._search_box(mission)
        self._seed = seed
        self._witness_masks: list[int] = []
        self._conflicts: list[_PredicateConflict] = []
        self._decided: dict[int, bool] = {}

    def __call__(self, names: Iterable[str]) -> bool:
        return self.predicates_compatible(self.predicate_mask(names))

    def predicate_mask(self, names: Iterable[str]) -> int:
        mask = 0
        for name in names:
            for index in self._props[name].predicates:
                mask |= 1 << index
        return mask

    def predicates_compatible(self, mask: int) -> bool:
        """Whether the predicates with bits in `mask` can all hold at one state."""
        return all(self._component_compatible(part) for part in self._components(mask))

    def conflicts_in(self, names: Iterable[str]) -> list[Conflict]:
        """The minimal conflicts inside a set of propositions; empty iff they are compatible.

        Every conflict found is reported; conflicts that overlap one already found are found
        only if no other proposition of theirs is involved in it.
        """
        names = tuple(names)
        rest = self.predicate_mask(names)
        found: list[_PredicateConflict] = []
        while not self.predicates_compatible(rest):
            inside = [c for c in self._conflicts if c.mask & rest == c.mask]
            if not inside:
                break
            found += [c for c in inside if c not in found]
            for conflict in inside:
                rest &= ~(1 << (conflict.mask.bit_length() - 1))
        return [self._conflict(conflict, names) for conflict in found]

    # -- decisions per independent group of robots

    def _components(self, mask: int) -> list[int]:
        """Split the predicates into groups that share no robot."""
        groups: list[tuple[set[int], int]] = []
        for index in set_bits(mask):
            robots = set(self._predicate_robots[index])
            merged_mask = 1 << index
            keep = []
            for group_robots, group_mask in groups:
                if group_robots & robots:
                    robots |= group_robots
                    merged_mask |= group_mask
                else:
                    keep.append((group_robots, group_mask))
            groups = keep + [(robots, merged_mask)]
        return [group_mask for _, group_mask in groups]

    def _component_compatible(self, mask: int) -> bool:
        decided = self._decided.get(mask)
        if decided is not None:
            return decided
        if any(witness & mask == mask for witness in self._witness_masks):
            result = True
        elif any(conflict.mask & mask == conflict.mask for conflict in self._conflicts):
            result = False
        else:
            result = self._decide(mask)
        self._decided[mask] = result
        return result

    def _decide(self, mask: int) -> bool:
        exact = self._exact_conflicts(mask)
        if exact:
            self._conflicts += [c for c in exact if c not in self._conflicts]
            return False
        witness = self._search(mask)
        if witness is not None:
            self._witness_masks.append(self._satisfied_mask(witness, mask))
            return True
        # no witness: shrink to a minimal set with none (a subset found infeasible records
        # its own conflict on the way)
        for index in set_bits(mask):
            smaller = mask & ~(1 << index)
            if smaller and not self.predicates_compatible(smaller):
                return False
        texts = [self._predicates[index].predicate.text for index in set_bits(mask)]
        if len(texts) == 1:
            reason = f"no state was found where {texts[0]} holds"
        else:
            reason = f"no state was found where {_join(texts, 'and')} all hold"
        self._conflicts.append(_PredicateConflict(mask, exact=False, reason=reason))
        return False

    def _satisfied_mask(self, x: np.ndarray, mask: int) -> int:
        """The predicates a witness for `mask` satisfies, among those of the robots it moved
        (the others are as at the start: evaluating them too would cost O(all) per witness)."""
        robots = set().union(*(self._predicate_robots[i] for i in set_bits(mask)))
        indices = {index for robot in robots for index in self._robot_predicates[robot]}
        return mask | sum(
            1 << index for index in indices if self._predicates[index].value(x) >= 0.0
        )

    # -- exact geometry of disks and separations

    def _exact_conflicts(self, mask: int) -> list[_PredicateConflict]:
        disks: dict[str, list[tuple[int, Disk]]] = {}
        separations: list[tuple[int, Separation]] = []
        for index in set_bits(mask):
            shape = self._predicates[index].shape
            if isinstance(shape, Disk):
                disks.setdefault(shape.robot, []).append((index, shape))
            elif isinstance(shape, Separation):
                separations.append((index, shape))
        found = []
        for robot, robot_disks in disks.items():
            if _disk_region_point([disk for _, disk in robot_disks]) is None:
                for subset in _minimal_empty_disk_sets(robot_disks):
                    phrases = [_disk_phrase(disk) for _, disk in subset]
                    reason = f"{robot} cannot be {_join(phrases, 'and')} at once"
                    subset_mask = sum(1 << index for index, _ in subset)
                    found.append(_PredicateConflict(subset_mask, exact=True, reason=reason))
        if found:
            return found
        for index, separation in separations:
            first, second = separation.robots
            for (index_a, disk_a), (index_b, disk_b) in itertools.product(
                [(i, d) for i, d in disks.get(first, []) if d.inside],
                [(i, d) for i, d in disks.get(second, []) if d.inside],
            ):
                farthest = math.dist(disk_a.center, disk_b.center) + disk_a.radius + disk_b.radius
                if farthest < separation.distance - GEOMETRY_TOLERANCE:
                    reason = (
                        f"{first} {_disk_phrase(disk_a)} and {second} {_disk_phrase(disk_b)} "
                        f"are at most {_number(farthest)} apart, so they cannot stay more than "
                        f"{_number(separation.distance)} apart"
                    )
                    subset_mask = (1 << index) | (1 << index_a) | (1 << index_b)
                    found.append(_PredicateConflict(subset_mask, exact=True, reason=reason))
        return found

    # -- witness search

    def _search_box(self, mission: Mission) -> tuple[np.ndarray, np.ndarray]:
        """Bounds of the witness search: around the starts and every disk, theta in [-pi, pi]."""
        xs = [robot.start[0] for robot in mission.robots]
        ys = [robot.start[1] for robot in mission.robots]
        reach = 1.0
        for compiled in self._predicates:
            if isinstance(compiled.shape, Disk):
                xs.append(compiled.shape.center[0])
                ys.append(compiled.shape.center[1])
                reach = max(reach, compiled.shape.radius + 1.0)
            elif isinstance(compiled.shape, Separation):
                reach = max(reach, compiled.shape.distance + 1.0)
        count = len(mission.robots)
        low = np.tile([min(xs) - reach, min(ys) - reach, -math.pi], count)
        high = np.tile([max(xs) + reach, max(ys) + reach, math.pi], count)
        return low, high

    def _search(self, mask: int) -> np.ndarray | None:
        """A state where every predicate in `mask` holds, by multistart projected ascent.

        Each sweep takes the predicates in turn and, for each that does not hold (h < 0),
        projects x onto its linearisation at level SEARCH_MARGIN (x += (margin - h) g / |g|^2
        over the group's robots, g the exact gradient), then clips x to the search box:
        Kaczmarz's method for min_i h_i(x) >= 0, exact for half-planes and fast for disks. A
        sweep that changes nothing has found a witness. Starts: the mission's start, each
        robot at a point of its own disks, and random points, seeded by the set so the
        answer does not depend on the order of questions.
        """
        indices = list(set_bits(mask))
        robots = sorted(set().union(*(self._predicate_robots[i] for i in indices)))
        if not robots:  # constant predicates: true or false everywhere
            holds = all(self._predicates[i].value(self._start) >= 0.0 for i in indices)
            return self._start if holds else None
        free = np.array([3 * robot + offset for robot in robots for offset in range(3)])
        low, high = self._low[free], self._high[free]
        rng = np.random.default_rng([self._seed, mask])
        starts = [self._goal_start(indices, robots, rng), self._start.copy()]
        for _ in range(SEARCH_RANDOM_STARTS):
            start = self._start.copy()
            start[free] = rng.uniform(low, high)
            starts.append(start)
        for x in starts:
            for _ in range(SEARCH_SWEEPS):
                satisfied = True
                for index in indices:
                    value, gradient = self._predicates[index].value_and_gradient(x)
                    if value >= 0.0:
                        continue
                    satisfied = False
                    local = gradient[free]
                    norm_squared = float(local @ local)
                    if norm_squared > 1e-18:
                        x[free] = np.clip(
                            x[free] + (SEARCH_MARGIN - value) / norm_squared * local, low, high
                        )
                if satisfied:
                    return x
        return None

    def _goal_start(
        self, indices: list[int], robots: list[int], rng: np.random.Generator
    ) -> np.ndarray:
        """Each robot at a point of its own disks (jittered so robots sharing a goal differ)."""
        start = self._start.copy()
        for robot in robots:
            disks = [
                shape
                for index in indices
                if isinstance(shape := self._predicates[index].shape, Disk)
                and shape.robot == self._robot_names[robot]
            ]
            point = _disk_region_point(disks) if disks else None
            if point is not None:
                radius = min((disk.radius for disk in disks if disk.inside), default=1.0)
                start[3 * robot : 3 * robot + 2] = np.asarray(point) + rng.normal(
                    0.0, 0.1 * radius, 2
                )
        return start

    def _conflict(self, conflict: _PredicateConflict, names: tuple[str, ...]) -> Conflict:
        """The propositions of `names` that cover the conflict's predicates."""
        chosen: list[Proposition] = []
        for index in set_bits(conflict.mask):
            if any(index in prop.predicates for prop in chosen):
                continue
            for prop in self._abstraction.propositions:
                if prop.name in names and index in prop.predicates:
                    chosen.append(prop)
                    break
        chosen.sort(key=lambda prop: self._order[prop.name])
        items = tuple(dict.fromkeys(prop.item for prop in chosen))
        mentioned = set().union(*(self._predicate_robots[i] for i in set_bits(conflict.mask)))
        robots = tuple(self._robot_names[number] for number in sorted(mentioned))
        return Conflict(
            tuple(prop.name for prop in chosen), items, robots, conflict.exact, conflict.reason
        )


def compatibility_oracle(mission: Mission, abstraction: Abstraction) -> CompatibilityChecker:
    """The planner's `compatible(names) -> bool` (see CompatibilityChecker)."""
    return CompatibilityChecker(mission, abstraction)


@dataclass(frozen=True)
class ConflictGroup:
    """The conflicts found between one set of items, with how many transitions ask for them.

    `transitions` counts the edges of the items' automata that ask for the conflict (all of it
    within one item; a part of it when it spans items), out of `of` edges of those automata;
    `within_item` is whether a single component automaton asks for it all on one edge.
    """

    items: tuple[str, ...]
    conflicts: tuple[Conflict, ...]
    transitions: int
    of: int
    within_item: bool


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
        numbers = [number for number, component in enumerate(self.product.components)
                   if set(component.items) & set(items)]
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
        return ConflictGroup(items, tuple(conflicts), transitions, of, within)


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
    if len(group.items) == 1:
        head = f"{group.items[0]} {'can never hold' if exact else 'may never hold'}: {reasons}"
    else:
        head = f"{_join(list(group.items), 'and')} may conflict: {reasons}"
    if group.within_item:
        noun = "it" if len(group.items) == 1 else "them together"
        share = f"{group.transitions} of {group.of} transitions ask for {noun}"
    else:
        share = (f"{group.transitions} of the {group.of} transitions of their automata ask for "
                 "a part of it")
    message = f"{head}; {_when_it_arises(props, group.items)} ({share})"
    return Feedback(
        kind="conflict",
        severity=WARNING,
        items=group.items,
        robots=tuple(dict.fromkeys(r for c in group.conflicts for r in c.robots)),
        propositions=tuple(prop.name for prop in props),
        events=_trigger_events(props),
        message=message,
        data={"exact": exact, "transitions": group.transitions, "of": group.of},
    )


def _when_it_arises(props: list[Proposition], items: tuple[str, ...]) -> str:
    """When the automaton can ask for these propositions together, from their items' shapes."""
    timed = (type(None), EveryInstant, AfterReach)  # opened by the clock, not by the inputs
    triggered = [prop for prop in props if not isinstance(prop.trigger, timed)]
    reach = list(dict.fromkeys(p.item for p in props
                               if isinstance(p.trigger, timed) and p.kind == REACH))
    hold = list(dict.fromkeys(p.item for p in props
                              if isinstance(p.trigger, timed) and p.kind != REACH))
    if triggered:
        triggers = list(dict.fromkeys(_trigger_phrase(prop.trigger) for prop in triggered))
        text = f"this arises if {_join(triggers, 'and')}"
        if reach:
            text += f" before {_join(reach, 'or')} is met"
        if hold:
            text += f" while {_join(hold, 'and')} must hold"
        return text
    if len(items) == 1:
        return "it is asked for from the start"
    if reach and hold:
        return (
            f"this arises whenever {_join(reach, 'or')} is pursued while "
            f"{_join(hold, 'and')} must hold"
        )
    if reach:
        return (
            "this arises only if they are pursued at the same time; meeting them one after "
            "the other avoids it"
        )
    return "this arises whenever their windows overlap"


def _trigger_phrase(trigger: EventExpr | Conj | None) -> str:
    if isinstance(trigger, Conj):
        return f"{condition_text(trigger)} holds"
    if isinstance(trigger, EventRef):
        return f"{trigger.name} is sensed"
    return f"{condition_text(trigger)} is sensed" if trigger is not None else ""


def _trigger_events(props: list[Proposition]) -> tuple[str, ...]:
    names: list[str] = []
    for prop in props:
        if isinstance(prop.trigger, EventExpr):
            names += _event_names(prop.trigger)
    return tuple(dict.fromkeys(names))


def _event_names(expr: EventExpr) -> list[str]:
    if isinstance(expr, EventRef):
        return [expr.name]
    if isinstance(expr, EventNot):
        return _event_names(expr.arg)
    if isinstance(expr, (EventAnd, EventOr)):
        return _event_names(expr.left) + _event_names(expr.right)
    raise TypeError(f"not an event expression: {expr!r}")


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
    numbers = {item: number for number, component in enumerate(product.components)
               for item in component.items}
    pairs = set()
    for group in conflicts:
        involved = sorted({numbers[item] for item in group.items})
        pairs.update(itertools.combinations(involved, 2))
    for first, second in sorted(pairs):
        automata = [product.components[first].automaton, product.components[second].automaton]
        items = product.components[first].items + product.components[second].items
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
                kind="inadmissible_events",
                severity=INFO,
                items=(),
                robots=(),
                propositions=(),
                events=abstraction.events,
                message=f"inadmissible events not checked for {_join(list(items), 'and')}: "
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
            needs = " or ".join(_join(list(items), "and") + " together" for items in blockers)
            why = f"only transitions that need {needs}, which conflict, would allow it"
        else:
            why = "the spec itself forbids it"
        feedback.append(
            Feedback(
                kind="inadmissible_events",
                severity=WARNING,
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
    return (f"in automaton {noun} {shown}{more} of {_join(list(items), 'and')} "
            f"({len(states)} of {reachable} reachable)")


# --- (3) realizability -------------------------------------------------------------------------


def realizability_feedback(
    abstraction: Abstraction, product: ProductAutomaton, conflicts: list[Conflict]
) -> Feedback:
    """Spot's game per group of items tied by conflicts (module docstring, check 3)."""
    start = time.perf_counter()
    groups = _game_groups(product, conflicts)
    formulas, skipped, defeated = [], [], []
    for items, ltl in groups:
        forbidden = [
            "G !(" + " & ".join(spot_ap(name) for name in conflict.propositions) + ")"
            for conflict in conflicts
            if conflict.propositions and set(conflict.items) <= set(items)
        ]
        if len(items) > MAX_GAME_ITEMS:
            skipped.append(items)
            continue
        formula = " & ".join([*(f"({part})" for part in ltl), *forbidden])
        formulas.append(formula)
        outputs = [prop.name for prop in abstraction.propositions
                   if prop.item in items and prop.kind != COND]
        game = spot.ltl_to_game(spot.formula(formula), outputs, spot.synthesis_info())
        if not spot.solve_game(game):
            defeated.append(items)
    seconds = time.perf_counter() - start
    realizable = None if skipped and not defeated else not defeated
    inputs = _join(list(abstraction.uncontrollable), "and")
    inputs = f"{inputs} as input{'s' if len(abstraction.uncontrollable) > 1 else ''}"
    if not abstraction.uncontrollable:
        inputs = "no inputs"
    constraints = ""
    if conflicts:
        noun = "conflict" if len(conflicts) == 1 else f"{len(conflicts)} conflicts"
        constraints = f", with the {noun} above forbidden"
    if defeated:
        which = "; ".join(_join(list(items), "and") for items in defeated)
        verdict = (
            f"the abstract spec is not realizable with {inputs}{constraints}: some "
            f"sequence of events defeats every strategy of the robots (items {which})"
        )
    elif skipped:
        which = "; ".join(f"{_join(list(items[:3]), 'and')}{' ...' if len(items) > 3 else ''}"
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
        kind="realizability",
        severity=WARNING if defeated else INFO,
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
) -> list[tuple[tuple[str, ...], list[str]]]:
    """Components joined when a conflict spans them: (items, their LTL formulas) per group."""
    number_of = {item: number for number, component in enumerate(product.components)
                 for item in component.items}
    parent = list(range(len(product.components)))

    def root(number: int) -> int:
        while parent[number] != number:
            parent[number] = parent[parent[number]]
            number = parent[number]
        return number

    for conflict in conflicts:
        numbers = [number_of[item] for item in conflict.items]
        for other in numbers[1:]:
            parent[root(other)] = root(numbers[0])
    groups: dict[int, list[int]] = {}
    for number in range(len(product.components)):
        groups.setdefault(root(number), []).append(number)
    return [
        (tuple(item for n in members for item in product.components[n].items),
         [product.components[n].ltl for n in members])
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
                        kind="timing",
                        severity=WARNING,
                        items=(prop.item,),
                        robots=(robot,),
                        propositions=(prop.name,),
                        events=_trigger_events([prop]),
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
    worst = max(origins, key=lambda origin: _distance_to_disk(origin[1], disk))
    distance = _distance_to_disk(worst[1], disk)
    needed_s = distance / speed
    if needed_s <= prop.b + GEOMETRY_TOLERANCE:
        return None
    after = _after_trigger(prop)
    explanation = (
        f"{disk.robot} needs at least {needed_s:.1f} s to get {_disk_phrase(disk)} {worst[0]} "
        f"({_number(distance)} m at {_number(speed)} m/s), but has {_number(prop.b)} s{after}"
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
        f"{where} ({needed_rad:.2f} rad at {_number(rate)} rad/s), but has "
        f"{_number(prop.b)} s{_after_trigger(prop)}"
    )
    return robot.name, needed_s, explanation


def _after_trigger(prop: Proposition) -> str:
    return "" if prop.trigger is None else f" after {condition_text(prop.trigger)}"


def _distance_to_disk(point: tuple[float, float], disk: Disk) -> float:
    gap = math.dist(point, disk.center) - disk.radius
    return max(0.0, gap if disk.inside else -gap)


def _far_point(disk: Disk, away_from: tuple[float, float]) -> tuple[float, float]:
    """The point of `disk` farthest from `away_from`."""
    dx, dy = disk.center[0] - away_from[0], disk.center[1] - away_from[1]
    length = math.hypot(dx, dy)
    if length == 0.0:
        dx, dy, length = 1.0, 0.0, 1.0
    return (disk.center[0] + disk.radius * dx / length, disk.center[1] + disk.radius * dy / length)


# --- disk geometry --------------------------------------------------------------------------


def _disk_region_point(disks: list[Disk]) -> tuple[float, float] | None:
    """A point inside every inside-disk and outside every outside-disk, or None if none exists.

    Exact: with an inside disk the region is compact, so if it is not empty its lowest point
    exists; there only one circle (then it is that inside circle's bottom point) or two
    circles (then it is one of their intersection points) bound it. Checking those finitely
    many candidates decides emptiness. Outside-disks alone never cover the plane.
    """
    if not any(disk.inside for disk in disks):
        right = max(disk.center[0] + disk.radius for disk in disks) + 1.0
        return (right, disks[0].center[1])
    candidates = []
    for disk in disks:
        candidates.append((disk.center[0], disk.center[1] - disk.radius))
        candidates.append(disk.center)
    for first, second in itertools.combinations(disks, 2):
        candidates += _circle_intersections(first, second)
    for point in candidates:
        if all(_disk_contains(disk, point) for disk in disks):
            return point
    return None


def _disk_contains(disk: Disk, point: tuple[float, float]) -> bool:
    distance = math.dist(point, disk.center)
    tolerance = GEOMETRY_TOLERANCE * (1.0 + disk.radius)
    if disk.inside:
        return distance <= disk.radius + tolerance
    return distance >= disk.radius - tolerance


def _circle_intersections(first: Disk, second: Disk) -> list[tuple[float, float]]:
    (x1, y1), (x2, y2) = first.center, second.center
    r1, r2 = first.radius, second.radius
    d = math.hypot(x2 - x1, y2 - y1)
    if d == 0.0 or d > r1 + r2 + GEOMETRY_TOLERANCE or d < abs(r1 - r2) - GEOMETRY_TOLERANCE:
        return []
    along = (d * d + r1 * r1 - r2 * r2) / (2.0 * d)
    across = math.sqrt(max(0.0, r1 * r1 - along * along))
    ux, uy = (x2 - x1) / d, (y2 - y1) / d
    mx, my = x1 + along * ux, y1 + along * uy
    return [(mx - across * uy, my + across * ux), (mx + across * uy, my - across * ux)]


def _minimal_empty_disk_sets(disks: list[tuple[int, Disk]]) -> list[list[tuple[int, Disk]]]:
    """Every conflicting pair, or else one minimal conflicting subset (by deletion)."""
    pairs = [
        [first, second]
        for first, second in itertools.combinations(disks, 2)
        if _disk_region_point([first[1], second[1]]) is None
    ]
    if pairs:
        return pairs
    subset = list(disks)
    for entry in list(subset):
        smaller = [other for other in subset if other is not entry]
        if smaller and _disk_region_point([disk for _, disk in smaller]) is None:
            subset = smaller
    return [subset]


def _disk_phrase(disk: Disk) -> str:
    point = f"[{_number(disk.center[0])}, {_number(disk.center[1])}]"
    if disk.inside:
        return f"within {_number(disk.radius)} of {point}"
    return f"farther than {_number(disk.radius)} from {point}"


# --- small text helpers -------------------------------------------------------------------


def _number(value: float) -> str:
    return f"{value:.3g}" if abs(value) < 1000 else f"{value:.0f}"


def _join(words: list[str], conjunction: str) -> str:
    if len(words) <= 1:
        return "".join(words)
    return ", ".join(words[:-1]) + f" {conjunction} " + words[-1]

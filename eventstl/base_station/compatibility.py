"""Whether sets of propositions can hold together: the planner's run-time oracle.

`CompatibilityChecker(names)` says whether the predicates of a set of propositions can all hold
at one state (every h(x) >= 0), so the planner never aims for an edge that needs a conflict; the
a-priori conflict check (`apriori.py`, check 1) asks it for the minimal conflicts it reports.
One robot's disks (inside or outside) are decided exactly both ways; two robots held in disks
too close together for a required separation are proven to conflict exactly; anything else
(general predicates, several robots coupled by separations) is compatible iff a search finds a
witness state where every h >= 0, and reported as "possibly conflicting" when it finds none.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np

from eventstl.base_station.automaton import set_bits
from eventstl.geometry import (
    GEOMETRY_TOLERANCE,
    Disk,
    disk_region_point,
    minimal_empty_disk_sets,
)
from eventstl.spec.abstraction import Abstraction, Proposition
from eventstl.spec.ast import Mission
from eventstl.spec.predicates import Separation

SEARCH_RANDOM_STARTS = 6
SEARCH_SWEEPS = 60
SEARCH_MARGIN = 1e-4
"""Projections aim this far (m or rad) inside each predicate's set, so the witness is robust."""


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
            if self._predicates[index].reads_battery:
                continue  # a charge is no place to be: never part of a witness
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
            reason = f"no state was found where {join_words(texts, 'and')} all hold"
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
            if disk_region_point([disk for _, disk in robot_disks]) is None:
                for subset in minimal_empty_disk_sets(robot_disks):
                    phrases = [disk_phrase(disk) for _, disk in subset]
                    reason = f"{robot} cannot be {join_words(phrases, 'and')} at once"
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
                        f"{first} {disk_phrase(disk_a)} and {second} {disk_phrase(disk_b)} "
                        f"are at most {number_text(farthest)} apart, so they cannot stay more than "
                        f"{number_text(separation.distance)} apart"
                    )
                    subset_mask = (1 << index) | (1 << index_a) | (1 << index_b)
                    found.append(_PredicateConflict(subset_mask, exact=True, reason=reason))
        return found

    # -- witness search

    def _search_box(self, mission: Mission) -> tuple[np.ndarray, np.ndarray]:
        """Bounds of the witness search: around the starts, every disk and the nearest point
        of every other predicate's set (a half-plane `r3.y > 2` lies beyond the disks), theta
        in [-pi, pi]."""
        xs = [robot.start[0] for robot in mission.robots]
        ys = [robot.start[1] for robot in mission.robots]
        reach = 1.0
        for index, compiled in enumerate(self._predicates):
            if isinstance(compiled.shape, Disk):
                xs.append(compiled.shape.center[0])
                ys.append(compiled.shape.center[1])
                reach = max(reach, compiled.shape.radius + 1.0)
            elif isinstance(compiled.shape, Separation):
                reach = max(reach, compiled.shape.distance + 1.0)
            elif not compiled.reads_battery:
                # one projection of the start onto the linearised set: exact for half-planes
                value, gradient = compiled.value_and_gradient(self._start)
                norm_squared = float(gradient @ gradient)
                if value < 0.0 and norm_squared > 1e-18:
                    point = self._start + (SEARCH_MARGIN - value) / norm_squared * gradient
                    for robot in self._predicate_robots[index]:
                        xs.append(float(point[3 * robot]))
                        ys.append(float(point[3 * robot + 1]))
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
            point = disk_region_point(disks) if disks else None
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


def disk_phrase(disk: Disk) -> str:
    point = f"[{number_text(disk.center[0])}, {number_text(disk.center[1])}]"
    if disk.inside:
        return f"within {number_text(disk.radius)} of {point}"
    return f"farther than {number_text(disk.radius)} from {point}"


# --- words for the reasons (shared with apriori.py) ---------------------------------------


def number_text(value: float) -> str:
    return f"{value:.3g}" if abs(value) < 1000 else f"{value:.0f}"


def join_words(words: list[str], conjunction: str) -> str:
    if len(words) <= 1:
        return "".join(words)
    return ", ".join(words[:-1]) + f" {conjunction} " + words[-1]

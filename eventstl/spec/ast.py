"""The mission and its spec as plain data.

The parser and the mission loader produce these; every later stage (abstraction, automaton,
planner, CBFs, monitor, plot) consumes them. Frozen so a compiled mission can be shared
between threads and hashed for caching.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import TypeVar

from eventstl.geometry import CREATE2_MAX_WHEEL_SPEED_M_S, CREATE2_WHEELBASE_M


@dataclass(frozen=True)
class Pos:
    """A 1-based line and column in the mission file (not in the spec block)."""

    line: int
    col: int


# --- expressions -------------------------------------------------------------------------


@dataclass(frozen=True)
class Num:
    value: float


@dataclass(frozen=True)
class StateVar:
    """`ROBOT.x` (m), `ROBOT.y` (m) or `ROBOT.theta` (rad)."""

    robot: str
    field: str


@dataclass(frozen=True)
class Point:
    """A fixed point `[x, y]` in the world frame, m."""

    x: float
    y: float


@dataclass(frozen=True)
class RobotPos:
    """A robot's position (x, y) used as a point argument of `dist`."""

    robot: str


@dataclass(frozen=True)
class Dist:
    """Euclidean distance between two points, m."""

    a: Point | RobotPos
    b: Point | RobotPos


@dataclass(frozen=True)
class Call:
    """`abs`, `sqrt`, `sin`, `cos` (one argument) or `min`, `max` (two)."""

    fn: str
    args: tuple[Expr, ...]


@dataclass(frozen=True)
class BinOp:
    """`+ - * / ^`."""

    op: str
    left: Expr
    right: Expr


@dataclass(frozen=True)
class Neg:
    operand: Expr


@dataclass(frozen=True)
class Battery:
    """`ROBOT.battery`: its charge as a fraction 0-1 of capacity (Create 2 packets 25/26).

    Observed, never steered: the parser admits it only in the condition of G(cond -> ...),
    so no CBF ever targets it; the planner and the monitor read it from the robot's states.
    """

    robot: str


Expr = Num | StateVar | Battery | Dist | Call | BinOp | Neg


# --- predicates and their conjunctions ----------------------------------------------------


@dataclass(frozen=True)
class Predicate:
    """`lhs op rhs`, possibly negated; holds iff h(x) >= 0.

    h = rhs - lhs for `<`/`<=`, lhs - rhs for `>`/`>=`, and the sign flips when negated.
    Strict and non-strict comparisons share h: the boundary has measure zero.
    """

    lhs: Expr
    op: str
    rhs: Expr
    negated: bool
    text: str
    pos: Pos


@dataclass(frozen=True)
class Conj:
    """A conjunction of predicates (phi in the grammar)."""

    preds: tuple[Predicate, ...]


# --- environment-event conditions ---------------------------------------------------------


@dataclass(frozen=True)
class EventRef:
    name: str


@dataclass(frozen=True)
class EventNot:
    arg: EventExpr


@dataclass(frozen=True)
class EventAnd:
    left: EventExpr
    right: EventExpr


@dataclass(frozen=True)
class EventOr:
    left: EventExpr
    right: EventExpr


EventExpr = EventRef | EventNot | EventAnd | EventOr

T = TypeVar("T")


def fold_events(
    expr: EventExpr,
    ref: Callable[[str], T],
    not_: Callable[[T], T],
    and_: Callable[[T, T], T],
    or_: Callable[[T, T], T],
) -> T:
    """An event expression evaluated bottom-up: `ref(name)` at each event, then `not_`,
    `and_`, `or_` on the children's results. The one walk of this tree, so a new operator is
    added here and every reader (text, truth values, signals, robustness) must handle it."""
    if isinstance(expr, EventRef):
        return ref(expr.name)
    if isinstance(expr, EventNot):
        return not_(fold_events(expr.arg, ref, not_, and_, or_))
    if isinstance(expr, EventAnd):
        return and_(fold_events(expr.left, ref, not_, and_, or_),
                    fold_events(expr.right, ref, not_, and_, or_))
    if isinstance(expr, EventOr):
        return or_(fold_events(expr.left, ref, not_, and_, or_),
                   fold_events(expr.right, ref, not_, and_, or_))
    raise TypeError(f"not an event expression: {expr!r}")


def event_names(expr: EventExpr) -> tuple[str, ...]:
    """The events an expression mentions, in order of first mention, each once."""
    names = fold_events(expr, lambda name: (name,), lambda arg: arg,
                        lambda left, right: left + right, lambda left, right: left + right)
    return tuple(dict.fromkeys(names))


# --- temporal formulas --------------------------------------------------------------------


@dataclass(frozen=True)
class Eventually:
    """`F[a,b] phi`; a, b in s relative to the item's activation."""

    phi: Conj
    a: float
    b: float
    pos: Pos


@dataclass(frozen=True)
class Always:
    """`G[a,b] phi`; b may be math.inf (plain `G phi`)."""

    phi: Conj
    a: float
    b: float
    pos: Pos


@dataclass(frozen=True)
class AlwaysEither:
    """`G[a,b] (phi1 | phi2 | ...)`: at every instant of [a,b] one of the `alternatives` holds.

    Monitored exactly; planned as `G[a,b] phi1 | G[a,b] phi2 | ...` (one alternative kept all
    through the window: a stronger formula, so a plan that meets it meets this one)."""

    alternatives: tuple[Conj, ...]
    a: float
    b: float
    pos: Pos


@dataclass(frozen=True)
class Until:
    """`hold U[a,b] goal`; with `other_holds`, `(hold | other | ...) U[a,b] goal`: at each
    instant before the goal one of `holds` holds (monitored so; planned keeping one of them)."""

    hold: Conj
    goal: Conj
    a: float
    b: float
    pos: Pos
    other_holds: tuple[Conj, ...] = ()

    @property
    def holds(self) -> tuple[Conj, ...]:
        """The alternatives of what must hold until the goal (one without '|')."""
        return (self.hold, *self.other_holds)


@dataclass(frozen=True)
class AlwaysEventually:
    """`G[a,b] F[c,d] phi` (a patrol): at every instant t of [a,b], phi (or one of `others`)
    holds at some instant of [t+c, t+d]; a, b, c, d in s, b may be math.inf (`G F[c,d] phi`)."""

    phi: Conj
    a: float
    b: float
    c: float
    d: float
    pos: Pos
    others: tuple[Conj, ...] = ()

    @property
    def alternatives(self) -> tuple[Conj, ...]:
        """`phi` and `others`: `G[a,b] F[c,d] (phi | other | ...)` asks for any of them."""
        return (self.phi, *self.others)


@dataclass(frozen=True)
class EventuallyAlways:
    """`F[a,b] G[c,d] phi` (reach, then stay): at some instant t of [a,b], phi holds all
    through [t+c, t+d]; a, b, c, d in s, d may be math.inf (`F[a,b] G phi`)."""

    phi: Conj
    a: float
    b: float
    c: float
    d: float
    pos: Pos
    others: tuple[Conj, ...] = ()

    @property
    def alternatives(self) -> tuple[Conj, ...]:
        """`phi` and `others`: `F[a,b] G[c,d] (phi | other | ...)` stays in any of them at
        each instant of the stay."""
        return (self.phi, *self.others)


@dataclass(frozen=True)
class Implies:
    """`G(cond -> body)`: whenever cond holds, body must hold from that instant."""

    cond: EventExpr | Conj
    body: Temporal
    pos: Pos


@dataclass(frozen=True)
class And:
    left: Temporal
    right: Temporal


@dataclass(frozen=True)
class Or:
    left: Temporal
    right: Temporal


Temporal = (Eventually | Always | AlwaysEither | Until | AlwaysEventually | EventuallyAlways
            | Implies | And | Or)


@dataclass(frozen=True)
class Item:
    """One line of the spec: a named conjunct of the mission."""

    name: str
    formula: Temporal
    text: str
    pos: Pos


@dataclass(frozen=True)
class Spec:
    items: tuple[Item, ...]

    def item(self, name: str) -> Item:
        for item in self.items:
            if item.name == name:
                return item
        raise KeyError(name)


# --- the mission file ---------------------------------------------------------------------


@dataclass(frozen=True)
class RobotGroup:
    """A named list of robots (`groups:` in the mission file), for `separated(GROUP, d)`."""

    name: str
    robots: tuple[str, ...]


@dataclass(frozen=True)
class RobotSpec:
    """A robot of the mission; its state is (x m, y m, theta rad).

    `max_speed` bounds |vx| m/s, |vy| m/s, |omega| rad/s of a holonomic robot; a create2 is
    bounded by its wheels (each at most CREATE2_MAX_WHEEL_SPEED_M_S) and has max_speed None.
    """

    name: str
    model: str
    start: tuple[float, float, float]
    max_speed: tuple[float, float, float] | None

    def max_linear_speed_m_s(self) -> float:
        """The fastest the robot's centre can move, for reachability checks."""
        if self.max_speed is None:
            return CREATE2_MAX_WHEEL_SPEED_M_S
        return math.hypot(self.max_speed[0], self.max_speed[1])

    def max_turn_rate_rad_s(self) -> float:
        if self.max_speed is None:
            return 2.0 * CREATE2_MAX_WHEEL_SPEED_M_S / CREATE2_WHEELBASE_M
        return self.max_speed[2]


@dataclass(frozen=True)
class ScheduledEvent:
    """At mission time `t` (s) the simulated environment sets these events."""

    t: float
    values: tuple[tuple[str, bool], ...]


DEFAULT_SIM_BATTERY = 0.9
"""A simulated robot's charge at the start (fraction 0-1) unless `sim: battery:` says."""


@dataclass(frozen=True)
class SimSettings:
    """`sim:` of the mission file; `battery` is (robot, start charge 0-1) for the robots it
    names, so a test can start a robot near a threshold."""

    duration_s: float
    rate_hz: float
    events: tuple[ScheduledEvent, ...]
    battery: tuple[tuple[str, float], ...] = ()

    def start_battery(self, robot: str) -> float:
        """The charge (fraction 0-1) both simulators start `robot` with."""
        return dict(self.battery).get(robot, DEFAULT_SIM_BATTERY)


@dataclass(frozen=True)
class Mission:
    """A validated mission file. Robot order is file order: robot i owns x[3i:3i+3]."""

    name: str
    events: tuple[str, ...]
    robots: tuple[RobotSpec, ...]
    spec: Spec
    sim: SimSettings
    source_path: str
    source_text: str

    def robot_index(self, name: str) -> int:
        for index, robot in enumerate(self.robots):
            if robot.name == name:
                return index
        raise KeyError(name)

    def robot(self, name: str) -> RobotSpec:
        return self.robots[self.robot_index(name)]

    @property
    def robot_names(self) -> tuple[str, ...]:
        return tuple(robot.name for robot in self.robots)

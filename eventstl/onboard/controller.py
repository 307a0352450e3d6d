"""One robot's control step: active CBFs -> QP -> command, plus run-time feedback.

The fast simulator (virtual time) and the onboard agent (wall clock) call `step` every control
tick with the mission time, the stacked state of all robots and the plan's activations; there
are no clocks and no I/O here. Each robot solves only for its own command, knowing the others'
positions but not their commands (paper Sec. IV).
"""

from __future__ import annotations

import math
from bisect import bisect_left, bisect_right
from collections.abc import Sequence
from dataclasses import dataclass, field
from functools import cached_property

import numpy as np

from eventstl.activation import Activation
from eventstl.feedback import FeedbackKind, FeedbackRecord
from eventstl.geometry import REACH_MARGIN_M, Disk, disk_travel_m
from eventstl.onboard.cbf import (
    TemplateSettings,
    compose_lse,
    compose_rows,
    hold_barrier,
    reach_barrier,
)
from eventstl.onboard.deadlock import CLEAR, DeadlockMonitor, DeadlockSettings, DeadlockVerdict
from eventstl.onboard.models import CREATE2_LOOK_AHEAD_M, Create2Model, make_model
from eventstl.onboard.nominal import NominalController, NominalSettings
from eventstl.onboard.qp import (
    HOLD_SLACK_PENALTY,
    MAX_ITERATIONS,
    REACH_SLACK_PENALTY,
    SOLVED,
    CbfQp,
)
from eventstl.onboard.team import ControlPoints, TeamPoints
from eventstl.spec.abstraction import HOLD, REACH, Abstraction
from eventstl.spec.ast import Mission
from eventstl.spec.predicates import CompiledPredicate, Separation

MIN_LOOK_AHEAD_M = 0.02
"""The shortest control-point lead a Create 2 gets (m); see _look_ahead_for."""

STATUS_OK = "ok"
"""Every active CBF row is met."""
STATUS_IDLE = "idle"
"""No active CBF: the robot stands still."""
STATUS_RELAXED = "relaxed"
"""The CBF rows could not all be met; the command is the least-violating one."""
STATUS_STOPPED = "stopped"
"""The state was not finite or the solver failed: zero command."""

COMPOSITIONS = ("rows", "lse")

COMMAND_GAP_S = 0.5
"""A tick this long after the last one follows a hold (the wheels were stopped), s."""
FIRST_PERIOD_S = 0.1
"""The control period assumed for the first command from a standstill (s): the default
10 Hz; at a higher rate the wheels catch up with it in the next periods."""

InputColumns = tuple[tuple[float, ...], ...]
"""How each input of a robot moves its control point's (x, y, theta), as plain floats
(`RobotModel.control_point_input_columns`)."""

SEPARATION_SHARE = 0.5
"""Each robot of a pair takes half of a separation's CBF condition."""

SCREEN_SLACK_M = 1e-6
"""Added to a neighbour screen's radius (m) so float rounding cannot drop a robot the exact
test keeps (`_Separations.screen_m`)."""

KINK_PROBE = 1e-6
"""Where h has a kink the predicates report a zero subgradient (abs'(0) = 0: the paper's
`abs(abs(r.theta) - pi)` at theta = 0, a robot exactly on a disk's centre). A zero gradient
gives a CBF row that nothing can satisfy, so the gradient is taken this far (m, rad) off."""


@dataclass(frozen=True)
class ControllerSettings:
    templates: TemplateSettings = field(default_factory=TemplateSettings)
    nominal: NominalSettings = field(default_factory=NominalSettings)
    lse_sharpness: float = 10.0
    """Sharpness of the log-sum-exp composition (the paper uses 1)."""
    slack_tolerance: float = 1e-4
    """A CBF row counts as violated when its slack (units of db/dt) exceeds this."""
    max_qp_iterations: int = MAX_ITERATIONS
    """PIQP gives up (and the robot stops) after this many iterations."""
    prune_neighbours: bool = True
    """Leave out separation rows that cannot bind this tick (see `_Separations`; "rows"
    composition only); False gives every pair its row, for comparison."""
    deadlock: DeadlockSettings | None = field(default_factory=DeadlockSettings)
    """When a stalled robot detours and is reported; None: never (for comparison)."""
    wheel_accel_m_s2: float | None = None
    """A Create 2's largest wheel acceleration (m/s^2): each command stays within what the
    wheels reach from the previous one (`Create2Model.wheel_row_bounds`); None: no limit."""


@dataclass
class ControlResult:
    """What one control tick decided for one robot.

    u: the model command (holonomic (vx m/s, vy m/s, omega rad/s), create2 (v m/s, omega
    rad/s)); wheel_mm_s: (right, left) for a Create 2's Drive Direct, else None; slack: the
    largest CBF-row violation; safety_slack: the largest violation of a HOLD (safety) row
    when the rows were relaxed, else 0;
    feedback: records new this tick; active_items: items whose CBFs were in the QP; detour:
    the nominal command was turned right to get out of a deadlock; rows: CBFs in the QP.
    """

    u: np.ndarray
    wheel_mm_s: tuple[int, int] | None
    status: str
    slack: float
    feedback: list[FeedbackRecord]
    active_items: tuple[str, ...]
    safety_slack: float = 0.0
    detour: bool = False
    rows: int = 0


@dataclass(frozen=True)
class _Term:
    """One predicate of one proposition, as this robot sees it."""

    predicate: CompiledPredicate
    share: float
    disk: Disk | None
    """When h is a disk around a point for this robot."""
    robot_slices: tuple[slice, ...]
    leads_m: tuple[float, ...]
    """Control-point lead of each robot of the predicate (0 for holonomic robots)."""
    own_slots: tuple[int | None, int | None, int | None]
    """Where this robot's x, y, theta are in the predicate's local gradient (None: not read)."""
    lead_slots: tuple[tuple[float, int | None, int | None], ...]
    """(lead m, local slot of x, of y) of each robot with a control-point lead."""


@dataclass(frozen=True)
class _Separations:
    """The `dist(self, other) > d` predicates of one HOLD proposition, as arrays.

    Only rows that can bind go into the QP. A separation row of robot i with robot j reads
    g . B_i u_i >= -share * gain * b, g the unit vector from j to i, b = |c_i - c_j| - d -
    margins, c the control points; robot i's own command changes g . c_i by at most s_i, the
    fastest its control point moves (`_point_speed_m_s`). So when b >= s_i / (share * gain),
    every command the input bounds allow meets the row with zero slack: the row cannot change
    the QP's answer and is left out. This is exact at every tick (the test is redone each
    tick with the current positions), not an approximation. In terms of distance: rows are
    kept for neighbours closer than d + margins + (s_i + s_j) * T with T = 1 / gain = 0.5 s
    (five 10 Hz control periods) for robots of equal speed, share 1/2: a pruned barrier can
    fall by at most (s_i + s_j) * dt per period, so it takes more than T to reach 0, and
    every tick before then re-tests it. The keep-right nominal rule still sees neighbours
    within `NominalSettings.pass_distance_m`.

    Each tick only the robots within `screen_m` of this one (`ControlPoints.neighbours_within`,
    one array pass per state for the whole team) are tested: a robot farther away has
    b = gap - clearance_m >= screen_m - max(clearance_m) > the reach the test asks for, so
    the test would drop it anyway; the screen changes no row.
    """

    other_indices: tuple[int, ...]
    """Robot index (mission order) of the other robot of each predicate."""
    clearances_m: tuple[float, ...]
    """d + hold_margin + lead_i + lead_j, so b = |c_i - c_j| - clearance (the leads because
    |p_i - p_j| >= |c_i - c_j| - lead_i - lead_j)."""
    terms: tuple[_Term, ...]
    """The same predicates as terms, for points so close that the direction is undefined."""
    items: tuple[str, ...]
    """The item each predicate belongs to."""
    screen_m: float
    """Robots at least this far (m) from this one's control point can neither bind nor steer."""

    @cached_property
    def by_other(self) -> dict[int, tuple[tuple[int, float], ...]]:
        """The predicates each other robot has with this one: (position here, clearance m)."""
        found: dict[int, list[tuple[int, float]]] = {}
        for k, (other, clearance) in enumerate(zip(self.other_indices, self.clearances_m,
                                                   strict=True)):
            found.setdefault(other, []).append((k, clearance))
        return {other: tuple(pairs) for other, pairs in found.items()}


def _join_separations(parts: Sequence[_Separations]) -> _Separations:
    """The separations of several HOLD propositions as one set of arrays."""
    return _Separations(
        other_indices=tuple(index for part in parts for index in part.other_indices),
        clearances_m=tuple(clearance for part in parts for clearance in part.clearances_m),
        terms=tuple(term for part in parts for term in part.terms),
        items=tuple(item for part in parts for item in part.items),
        screen_m=max(part.screen_m for part in parts),
    )


@dataclass(frozen=True)
class _Open:
    """What one robot's plan switches on between two of its window edges (s).

    terms: (activation, its proposition's terms, whether it is a REACH) in plan order, for
    the predicates that get a row each; separations: every open separation as one array set.
    """

    items: tuple[str, ...]
    terms: tuple[tuple[Activation, tuple[_Term, ...], bool], ...]
    separations: _Separations | None
    has_reach: bool


class _Rows:
    """This tick's CBF rows as plain floats, one entry per row.

    A robot has a handful of rows a tick, where a numpy call costs more than the arithmetic
    it does; the QP turns them into arrays only when it calls PIQP (`CbfQp.solve`).
    values: b; rates: db/dt; shares: the robot's part of the condition; penalties: the
    slack's price; gradients: grad_i b . B_i (how this robot's command moves b); items: the
    item each row belongs to.
    """

    def __init__(self) -> None:
        self.values: list[float] = []
        self.rates: list[float] = []
        self.shares: list[float] = []
        self.penalties: list[float] = []
        self.gradients: list[tuple[float, ...]] = []
        self.items: list[str] = []

    def __len__(self) -> int:
        return len(self.values)

    def clear(self) -> None:
        self.values.clear()
        self.rates.clear()
        self.shares.clear()
        self.penalties.clear()
        self.gradients.clear()
        self.items.clear()

    def add(self, value: float, rate: float, share: float, penalty: float,
            gradient: tuple[float, ...], item: str) -> None:
        self.values.append(value)
        self.rates.append(rate)
        self.shares.append(share)
        self.penalties.append(penalty)
        self.gradients.append(gradient)
        self.items.append(item)


def _input_gradient(gradient: tuple[float, float, float], input_columns: InputColumns
                    ) -> tuple[float, ...]:
    """How each input moves a function with this gradient over the control point's (x, y,
    theta): gradient . B in plain floats, summed in order as numpy's own loop does."""
    gx, gy, gtheta = gradient
    return tuple([gx * cx + gy * cy + gtheta * ctheta for cx, cy, ctheta in input_columns])


def _commanded_point_speed_m_s(input_columns: InputColumns, u: np.ndarray) -> float:
    """How fast command u moves the control point (m/s)."""
    vx = vy = 0.0
    for (column_x, column_y, _), command in zip(input_columns, u.tolist(), strict=True):
        vx += column_x * command
        vy += column_y * command
    return math.hypot(vx, vy)


class _PlanWindows:
    """One robot's activations of one plan and what is open when.

    Which activations are open at t (t_int + a <= t <= t_int + b) changes only at their
    window edges: it is fixed by how many windows have started (a start <= t) and how many
    have ended (an end < t), so each such pair is worked out once per plan, not every tick.
    """

    def __init__(self, own: tuple[Activation, ...]) -> None:
        self.own = own
        self._starts = sorted(activation.t_int + activation.a for activation in own)
        self._ends = sorted(activation.t_int + activation.b for activation in own)
        self.open: dict[tuple[int, int], _Open] = {}

    def key(self, t: float) -> tuple[int, int]:
        """The same for every mission time t (s) at which the same activations are open."""
        return bisect_right(self._starts, t), bisect_left(self._ends, t)


def _entry(local_gradient: list[float], slot: int | None) -> float:
    """One entry of a predicate's local gradient; 0.0 for a variable h does not read (None)."""
    return 0.0 if slot is None else local_gradient[slot]


def activations_by_robot(activations: Sequence[Activation]) -> dict[str, list[Activation]]:
    """A plan's activations grouped by robot: a simulator stepping every robot hands each its
    own instead of letting every controller scan the whole plan (N x the plan per tick)."""
    grouped: dict[str, list[Activation]] = {}
    for activation in activations:
        grouped.setdefault(activation.robot, []).append(activation)
    return grouped


def _own_disk(predicate: CompiledPredicate, robot: str) -> Disk | None:
    shape = predicate.shape
    if not isinstance(shape, Disk) or shape.robot != robot:
        return None
    return shape


def team_points(mission: Mission, abstraction: Abstraction) -> TeamPoints:
    """The control points of `mission`'s robots, for every controller of one process to share
    (`RobotController(..., team=)`): `sim --fast` computes them once per tick, not N times."""
    return TeamPoints(np.array([
        make_model(robot, _look_ahead_for(abstraction, robot.name)).look_ahead_m
        for robot in mission.robots
    ]))


def _look_ahead_for(abstraction: Abstraction, robot: str) -> float:
    """A Create 2 control-point distance (m) that still fits the robot's smallest goal disk.

    The REACH template asks the control point to be REACH_MARGIN_M + l inside a goal disk, so
    the default l = 0.1 m cannot meet a disk of radius 0.15 m or less and the QP would fight
    it at full wheel speed. Smaller goals get a shorter lead (slower sideways corrections),
    kept to 70% of what the disk allows and at least MIN_LOOK_AHEAD_M.
    """
    radii = [
        predicate.shape.radius
        for prop in abstraction.propositions
        if prop.kind == REACH and robot in prop.robots
        for predicate in (abstraction.predicates[index] for index in prop.predicates)
        if isinstance(predicate.shape, Disk) and predicate.shape.inside
        and predicate.shape.robot == robot
    ]
    if not radii:
        return CREATE2_LOOK_AHEAD_M
    fitting = 0.7 * min(radii) - REACH_MARGIN_M
    return min(CREATE2_LOOK_AHEAD_M, max(MIN_LOOK_AHEAD_M, fitting))


class RobotController:
    """The CBF-QP controller of robot `robot_name` of `mission`.

    Every robot's CBFs are evaluated at the control points of all robots (the axle for a
    holonomic robot, `look_ahead_m` ahead of it for a Create 2), so the robots of a shared
    barrier see the same function and their halves of the CBF condition add up to the
    pair's; the margin grows by each robot's lead times its gradient. Controllers of one
    process that see the same states share `team` (`team_points`), so those points are
    computed once per state; without it the controller has its own.
    """

    def __init__(
        self,
        mission: Mission,
        abstraction: Abstraction,
        robot_name: str,
        composition: str = "rows",
        settings: ControllerSettings | None = None,
        team: TeamPoints | None = None,
    ) -> None:
        if composition not in COMPOSITIONS:
            raise ValueError(f"composition must be one of {COMPOSITIONS}, not {composition!r}")
        self.robot_name = robot_name
        self.composition = composition
        self.settings = settings or ControllerSettings()
        self._index = mission.robot_index(robot_name)
        self._slice = slice(3 * self._index, 3 * self._index + 3)
        self._state_size = 3 * len(mission.robots)
        self._models = {
            robot.name: make_model(robot, _look_ahead_for(abstraction, robot.name))
            for robot in mission.robots
        }
        self.model = self._models[robot_name]
        leads_m = np.array([self._models[robot.name].look_ahead_m for robot in mission.robots])
        if team is not None and not np.array_equal(team.leads_m, leads_m):
            raise ValueError("team: its control-point leads are not this mission's")
        self._team = team or TeamPoints(leads_m)
        self._slices = {
            robot.name: slice(3 * k, 3 * k + 3) for k, robot in enumerate(mission.robots)
        }
        self._nominal = NominalController(self.model, self.settings.nominal)
        self.qp = CbfQp(self.model, self.settings.max_qp_iterations)
        self._terms: dict[str, tuple[_Term, ...]] = {}
        self._separations: dict[str, _Separations] = {}
        self._joined_separations: dict[tuple[str, ...], _Separations] = {}
        self._plan_source: tuple[Activation, ...] | None = None
        """The activations last passed to `step`, as they came (every robot's)."""
        self._plan = _PlanWindows(())
        self._kinds: dict[str, str] = {}
        self._separation_row_reach = self._row_reach(SEPARATION_SHARE)
        self._separation_reach = max(
            self._separation_row_reach, self.settings.nominal.pass_distance_m
        )
        """Separations with b beyond this neither bind nor steer the nominal command (m)."""
        # Log-sum-exp mixes every CBF into one row, far ones too: nothing to leave out there.
        prune = self.settings.prune_neighbours and composition == "rows"
        for prop in abstraction.propositions:
            if prop.kind not in (REACH, HOLD) or robot_name not in prop.robots:
                continue
            terms = []
            separations = []
            for index in prop.predicates:
                predicate = abstraction.predicates[index]
                if robot_name not in predicate.robots:
                    continue
                term = self._term(predicate)
                is_separation = isinstance(predicate.shape, Separation)
                if prop.kind == HOLD and is_separation and prune:
                    separations.append(term)
                else:
                    terms.append(term)
            self._terms[prop.name] = tuple(terms)
            if separations:
                self._separations[prop.name] = self._separation_arrays(separations, prop.item)
            self._kinds[prop.name] = prop.kind
        self._rows = _Rows()
        self._lse_rows = np.zeros((1, self.model.input_size))
        self._lse_lower = np.zeros(1)
        self._own_xy = (0.0, 0.0)
        """This tick's axle position (m), as floats."""
        self._point_xy = (0.0, 0.0)
        """This tick's control-point position (m), as floats."""
        self._control_list: list[float] = []
        """This tick's control points, stacked like the state, as floats
        (`ControlPoints.state_list`)."""
        self._zero = np.zeros(self.model.input_size)
        self._reported_deadlines: set[tuple[str, str]] = set()
        self._violated_items: tuple[str, ...] = ()
        self._stopped_reason: str | None = None
        self._robot_names = mission.robot_names
        self._deadlock = (
            DeadlockMonitor(self.settings.deadlock) if self.settings.deadlock else None
        )
        self._goals: list[tuple[str, str]] = []
        """(item, proposition) of each REACH predicate not yet met this tick."""
        self._progress = 0.0
        """Sum of h over those predicates."""
        self._spare_s = math.inf
        """Least time left to a deadline minus the time needed at full speed, this tick."""
        self._speed_m_s = 0.0
        """How fast the previous command moved the control point."""
        self._blockers: set[int] = set()
        """Robots (mission index) with a separation row that binds this tick."""
        self._last_command = (-math.inf, self._zero)
        """(mission time s, command) of the previous tick, for the wheel rate limit."""

    def _term(self, predicate: CompiledPredicate) -> _Term:
        """`predicate` as this robot's controller evaluates it every tick."""
        slots = {index: slot for slot, index in enumerate(predicate.state_indices)}
        robot_slices = tuple(self._slices[r] for r in predicate.robots)
        leads_m = tuple(self._models[r].look_ahead_m for r in predicate.robots)
        start = self._slice.start
        return _Term(
            predicate=predicate,
            share=1.0 / len(predicate.robots),
            disk=_own_disk(predicate, self.robot_name),
            robot_slices=robot_slices,
            leads_m=leads_m,
            own_slots=(slots.get(start), slots.get(start + 1), slots.get(start + 2)),
            lead_slots=tuple((lead, slots.get(part.start), slots.get(part.start + 1))
                             for lead, part in zip(leads_m, robot_slices, strict=True) if lead),
        )

    def _separation_arrays(self, terms: list[_Term], item: str) -> _Separations:
        others, clearances = [], []
        hold_margin = self.settings.templates.hold_margin
        for term in terms:
            shape = term.predicate.shape
            assert isinstance(shape, Separation)
            other = next(name for name in shape.robots if name != self.robot_name)
            others.append(self._slices[other].start // 3)
            clearances.append(shape.distance + (hold_margin + sum(term.leads_m)))
        return _Separations(
            other_indices=tuple(others),
            clearances_m=tuple(clearances),
            terms=tuple(terms),
            items=(item,) * len(terms),
            # Past the largest clearance plus the reach, with room for the rounding of gap -
            # clearance.
            screen_m=max(clearances) + self._separation_reach + SCREEN_SLACK_M,
        )

    def _point_speed_m_s(self) -> float:
        """The fastest this robot's control point moves within its input bounds (m/s)."""
        model = self.model
        return max(model.max_speed_m_s, model.look_ahead_m * model.max_turn_rate_rad_s)

    def step(self, t: float, x: np.ndarray, activations: Sequence[Activation]) -> ControlResult:
        """The command for mission time t (s) and stacked state x (3N,) under `activations`.

        Activations of other robots, and those whose window [t_int + a, t_int + b] does not
        contain t, are ignored.
        """
        x = np.asarray(x, dtype=float)
        if x.shape != (self._state_size,):
            raise ValueError(f"state has shape {x.shape}, expected ({self._state_size},)")
        feedback: list[FeedbackRecord] = []
        points = self._team.at(x)
        if not points.finite:
            return self._stop(t, "state is not finite", feedback, ())
        self._control_list = points.state_list
        self._point_xy = (self._control_list[self._slice.start],
                          self._control_list[self._slice.start + 1])
        own = x[self._slice]
        own_x, own_y, own_theta = own.tolist()
        self._own_xy = (own_x, own_y)
        model = self.model
        input_columns = model.control_point_input_columns(own_theta)
        nominal = self._nominal
        nominal.begin()
        self._rows.clear()
        self._goals.clear()
        self._progress = 0.0
        self._spare_s = math.inf
        self._blockers.clear()
        opened = self._open_at(t, activations)
        for activation, terms, is_reach in opened.terms:
            if is_reach:
                for term in terms:
                    self._add_reach_term(t, x, activation, term, input_columns, feedback)
            else:
                for term in terms:
                    self._add_hold_term(term, activation.item, input_columns)
        if opened.separations is not None:
            self._add_separations(points, opened.separations, input_columns)
        items = opened.items
        count = len(self._rows)
        # With no reach open the robot settles into the goal it met (`NominalController`),
        # while its plan still has CBFs for it (a separation) to keep that safe.
        settle = not opened.has_reach and bool(items)
        if count == 0:
            # No CBF at all, or only separations too far away to bind (so that any command
            # meets them): no goal, so stand, or settle.
            if self._deadlock is not None:
                self._deadlock.clear()
            self._violated_items = ()
            self._stopped_reason = None
            u = self._settle_command(t, own, settle) if nominal.settling else self._zero
            self._last_command = (t, u)
            self._speed_m_s = _commanded_point_speed_m_s(input_columns, u)
            return ControlResult(
                u=u.copy(),
                wheel_mm_s=model.wheel_mm_s(u),
                status=STATUS_OK if items else STATUS_IDLE,
                slack=0.0,
                feedback=feedback,
                active_items=items,
            )
        verdict = self._deadlock_verdict(t, feedback)
        detour_rad = self.settings.deadlock.detour_rad if verdict.detour else 0.0
        u_nominal = nominal.command(own, self._point_xy, detour_rad, settle=settle)
        rows, lower, penalties = self._compose()
        # One sum instead of an isfinite test each: NaN and inf propagate into it (a sum past
        # 1.8e308 also counts, rows no solver could use either).
        if not math.isfinite(sum(lower) + sum(map(sum, rows))):
            return self._stop(t, "a CBF row is not finite", feedback, items)
        solution = self.qp.solve(u_nominal, rows, lower, penalties, self._wheel_bounds(t))
        if solution.status != SOLVED or not all(map(math.isfinite, solution.u.tolist())):
            return self._stop(t, f"QP solver: {solution.status}", feedback, items)
        self._stopped_reason = None
        u = solution.u.copy()
        slack = solution.largest_slack
        safety_slack = 0.0
        status = STATUS_OK
        if slack > self.settings.slack_tolerance:
            status = STATUS_RELAXED
            safety_slack = max((slack for slack, penalty in
                                zip(solution.slack.tolist(), penalties, strict=True)
                                if penalty == HOLD_SLACK_PENALTY), default=0.0)
            self._report_violation(t, solution.slack, feedback)
            if safety_slack <= self.settings.slack_tolerance:
                u = self._late_command(u, u_nominal, rows, lower, penalties, t)
        else:
            self._violated_items = ()
        self._last_command = (t, u)
        self._speed_m_s = _commanded_point_speed_m_s(input_columns, u)
        return ControlResult(
            u=u,
            wheel_mm_s=model.wheel_mm_s(u),
            status=status,
            slack=max(slack, 0.0),
            feedback=feedback,
            active_items=items,
            safety_slack=max(safety_slack, 0.0),
            detour=verdict.detour,
            rows=count,
        )

    def _settle_command(self, t: float, own: np.ndarray, settle: bool) -> np.ndarray:
        """Towards the goal point met (`NominalController`) within this tick's wheel bounds;
        no CBF row can bind (every command the input bounds allow meets them)."""
        u_nominal = self._nominal.command(own, self._point_xy, settle=settle)
        solution = self.qp.solve(u_nominal, (), (), (), self._wheel_bounds(t))
        if solution.status != SOLVED or not np.isfinite(solution.u).all():
            return self._zero
        return solution.u.copy()

    def _open_at(self, t: float, activations: Sequence[Activation]) -> _Open:
        """This robot's activations open at mission time t (s), worked out once per plan and
        window edge (`_PlanWindows`)."""
        source = tuple(activations)  # the same object for a tuple: a steady plan costs nothing
        plan = self._plan
        if source is not self._plan_source:
            # A simulator hands each robot only its own activations, anew every tick.
            if len(source) != len(plan.own) or source != plan.own:
                name = self.robot_name
                own = tuple([activation for activation in source if activation.robot == name])
                if own != plan.own:  # a plan re-sent unchanged keeps what was worked out
                    plan = self._plan = _PlanWindows(own)
            self._plan_source = source
        key = plan.key(t)
        opened = plan.open.get(key)
        if opened is None:
            opened = plan.open[key] = self._open(t, plan.own)
        return opened

    def _open(self, t: float, own: tuple[Activation, ...]) -> _Open:
        items: dict[str, None] = {}  # dicts as ordered sets
        terms = []
        separated: dict[str, None] = {}
        for activation in own:
            if not activation.t_int + activation.a <= t <= activation.t_int + activation.b:
                continue
            prop = activation.prop
            prop_terms = self._terms.get(prop)
            if prop_terms is None:
                raise ValueError(f"{self.robot_name}: activation of proposition {prop!r}, which "
                                 "is not one of this robot's")
            items[activation.item] = None
            if prop_terms:
                terms.append((activation, prop_terms, self._kinds[prop] == REACH))
            if prop in self._separations:
                separated[prop] = None
        separations = None
        if separated:
            props = tuple(separated)
            separations = self._joined_separations.get(props)
            if separations is None:
                separations = _join_separations([self._separations[prop] for prop in props])
                self._joined_separations[props] = separations
        has_reach = any(is_reach for _, _, is_reach in terms)
        return _Open(tuple(items), tuple(terms), separations, has_reach)

    def _late_command(self, u: np.ndarray, u_nominal: np.ndarray,
                      rows: Sequence[tuple[float, ...]], lower: Sequence[float],
                      penalties: Sequence[float], t: float) -> np.ndarray:
        """The command of a robot behind schedule: only goal (REACH) rows gave way, so no
        command meets them; the least-violating one is a corner of the input bounds chosen one
        tick at a time (full reverse, then a full spin, then full ahead) that a unicycle pays
        for in turns. The nominal command (turn towards the goal, then drive at full speed)
        gets there sooner, so it is kept as close as the safety rows allow."""
        if self.composition != "rows":
            return u
        safety = [k for k, penalty in enumerate(penalties) if penalty == HOLD_SLACK_PENALTY]
        solution = self.qp.solve(u_nominal, [rows[k] for k in safety],
                                 [lower[k] for k in safety], [penalties[k] for k in safety],
                                 self._wheel_bounds(t))
        if solution.status != SOLVED or not np.isfinite(solution.u).all() or \
                float(solution.slack.max(initial=0.0)) > self.settings.slack_tolerance:
            return u
        return solution.u.copy()

    def _wheel_bounds(self, t: float) -> tuple[np.ndarray, np.ndarray] | None:
        """This tick's wheel-row bounds under the acceleration limit, None without one."""
        accel = self.settings.wheel_accel_m_s2
        if accel is None or not isinstance(self.model, Create2Model):
            return None
        last_t, last_u = self._last_command
        if not 0.0 <= t - last_t <= COMMAND_GAP_S:
            # The first tick, or the first after a hold: the wheels stand still.
            return self.model.wheel_row_bounds(self._zero, accel, FIRST_PERIOD_S)
        return self.model.wheel_row_bounds(last_u, accel, t - last_t)

    def _deadlock_verdict(self, t: float, feedback: list[FeedbackRecord]) -> DeadlockVerdict:
        """Whether to detour this tick, with a `deadlock` record when a detour has failed."""
        if self._deadlock is None:
            return CLEAR
        if not self._goals:
            return self._deadlock.clear()
        verdict = self._deadlock.update(
            t, tuple(self._goals), self._progress, self._spare_s, self._speed_m_s
        )
        if verdict.report:
            items = sorted({item for item, _ in self._goals})
            blockers = [self._robot_names[k] for k in sorted(self._blockers)]
            feedback.append(FeedbackRecord(
                t, FeedbackKind.DEADLOCK, tuple(items),
                f"{self.robot_name} has made no progress towards {', '.join(items)} for "
                f"{verdict.stalled_s:.1f} s, held back by "
                f"{', '.join(blockers) or 'its safety constraints'}, and has "
                f"{max(self._spare_s, 0.0):.1f} s to spare before its deadline",
                robots=(self.robot_name, *blockers),
            ))
        return verdict

    def _row_reach(self, share: float) -> float:
        """Barrier value (m) beyond which a separation row of this share cannot bind."""
        gain = self.settings.templates.class_k_gain_per_s
        return self._point_speed_m_s() / (share * gain)

    def _evaluate(self, term: _Term) -> tuple[float, list[float], tuple[float, ...], float]:
        """(h, gradient over the predicate's `state_indices`, this robot's part of it (x, y,
        theta), margin offset m) of one predicate at this tick's control points, in plain
        floats: numpy calls on three numbers cost more than the arithmetic."""
        predicate = term.predicate
        h, local = predicate.value_and_local_gradient(self._control_list)
        x_slot, y_slot, theta_slot = term.own_slots
        own_gradient = (_entry(local, x_slot), _entry(local, y_slot), _entry(local, theta_slot))
        if not any(own_gradient):
            local = predicate.value_and_local_gradient(self._probe_list())[1]
            own_gradient = (_entry(local, x_slot), _entry(local, y_slot),
                            _entry(local, theta_slot))
        offset = 0.0
        for lead, lead_x, lead_y in term.lead_slots:
            offset += lead * math.hypot(_entry(local, lead_x), _entry(local, lead_y))
        return h, local, own_gradient, offset

    def _add_reach_term(
        self,
        t: float,
        x: np.ndarray,
        activation: Activation,
        term: _Term,
        input_columns: InputColumns,
        feedback: list[FeedbackRecord],
    ) -> None:
        """One REACH predicate's row, its goal for the nominal command and its deadline check."""
        h, local, own_gradient, offset = self._evaluate(term)
        value, rate = reach_barrier(
            h,
            t,
            activation.t_int,
            activation.a,
            activation.b,
            activation.h0,
            offset,
            self.settings.templates,
        )
        self._add_goal(term, h, own_gradient, offset)
        self._check_deadline(t, x, activation, term, h, local, offset, feedback)
        if h < REACH_MARGIN_M:
            self._goals.append((activation.item, activation.prop))
            self._progress += h
        self._rows.add(value, rate, term.share, REACH_SLACK_PENALTY,
                       _input_gradient(own_gradient, input_columns), activation.item)

    def _add_hold_term(self, term: _Term, item: str,
                       input_columns: InputColumns) -> None:
        """One HOLD predicate's row; a shared one also steers the nominal command (keep right)."""
        h, _, own_gradient, offset = self._evaluate(term)
        value, rate = hold_barrier(h, offset, self.settings.templates)
        if len(term.predicate.robots) > 1:
            self._nominal.add_neighbour(value, own_gradient)
            if value < self._row_reach(term.share):
                self._blockers.update(
                    part.start // 3 for part in term.robot_slices if part != self._slice
                )
        self._rows.add(value, rate, term.share, HOLD_SLACK_PENALTY,
                       _input_gradient(own_gradient, input_columns), item)

    def _add_separations(
        self, points: ControlPoints, separations: _Separations,
        input_columns: InputColumns,
    ) -> None:
        """The separation rows that can bind (see `_Separations`): the team's near pairs
        (worked out once per state for every controller) give the few neighbours to test, as
        plain floats."""
        i = self._index
        gaps = points.neighbours_within(separations.screen_m)[i]
        reach = self._separation_reach
        by_other = separations.by_other
        near = sorted([
            (k, value)
            for other, gap in gaps.items()
            for k, clearance in by_other.get(other, ())
            if (value := gap - clearance) < reach
        ])
        if not near:
            return
        xs, ys = points.coordinates_m
        own_x, own_y = xs[i], ys[i]
        others = separations.other_indices
        row_reach = self._separation_row_reach
        add_neighbour = self._nominal.add_neighbour
        rows = self._rows
        for k, value in near:
            other = others[k]
            gap = gaps[other]
            if gap < 1e-9:
                # The direction is undefined: the predicate's own (probed) subgradient.
                self._add_hold_term(separations.terms[k], separations.items[k], input_columns)
                continue
            gradient = ((own_x - xs[other]) / gap, (own_y - ys[other]) / gap, 0.0)
            add_neighbour(value, gradient)
            if value < row_reach:
                rows.add(value, 0.0, SEPARATION_SHARE, HOLD_SLACK_PENALTY,
                         _input_gradient(gradient, input_columns), separations.items[k])
                self._blockers.add(other)

    def _probe_list(self) -> list[float]:
        """This tick's control points with this robot's moved KINK_PROBE off (m, rad)."""
        probe = list(self._control_list)
        for index in range(self._slice.start, self._slice.stop):
            probe[index] += KINK_PROBE
        return probe

    def _compose(self) -> tuple[Sequence[tuple[float, ...]], list[float], list[float]]:
        """The QP's rows, lower bounds and slack penalties from this tick's CBF rows."""
        gain = self.settings.templates.class_k_gain_per_s
        rows = self._rows
        if self.composition == "rows":
            return rows.gradients, compose_rows(rows.values, rows.rates, rows.shares, gain), \
                rows.penalties
        compose_lse(
            np.array(rows.values),
            np.array(rows.rates),
            np.array(rows.gradients),
            np.array(rows.shares),
            gain,
            self.settings.lse_sharpness,
            self._lse_rows,
            self._lse_lower,
        )
        return self._lse_rows.tolist(), self._lse_lower.tolist(), [max(rows.penalties)]

    def _add_goal(
        self, term: _Term, h: float, own_gradient: tuple[float, float, float], offset: float
    ) -> None:
        margin = self.settings.templates.reach_margin
        if term.disk is not None and term.disk.inside:
            self._nominal.add_disk(term.disk.center, term.disk.radius - margin - offset)
        else:
            self._nominal.add_gradient_goal(h, own_gradient, 2.0 * margin + offset)

    def _check_deadline(
        self,
        t: float,
        x: np.ndarray,
        activation: Activation,
        term: _Term,
        h: float,
        local_gradient: list[float],
        offset: float,
        feedback: list[FeedbackRecord],
    ) -> None:
        """Feedback when the predicate's set is farther than the robot can go before t_int + b.

        Disks use the geometric distance of the axle to where the disk counts as met; other
        predicates the first-order estimate |h| / (fastest rate of h the robots involved can
        produce).
        """
        key = (activation.item, activation.prop)
        remaining = activation.t_int + activation.b - t
        if math.isinf(remaining):
            return
        if term.disk is not None:
            travel_m = disk_travel_m(self._own_xy, term.disk)
            needed = travel_m / self.model.max_speed_m_s
        else:
            shortfall = -(h + offset)
            if shortfall <= 0.0:
                return
            gradient = term.predicate.full_gradient(local_gradient, self._state_size)
            fastest = sum(
                self._models[robot].max_rate(gradient[part], x[part])
                for robot, part in zip(term.predicate.robots, term.robot_slices, strict=True)
            )
            needed = math.inf if fastest <= 0.0 else shortfall / fastest
        self._spare_s = min(self._spare_s, remaining - needed)
        if needed <= remaining:
            self._reported_deadlines.discard(key)
            return
        if key in self._reported_deadlines:
            return
        # Reported once until the deadline is reachable again, not once per re-anchored window.
        self._reported_deadlines.add(key)
        feedback.append(FeedbackRecord(
            t, FeedbackKind.DEADLINE_UNREACHABLE, (activation.item,),
            f"{self.robot_name} needs at least {needed:.2f} s to satisfy {activation.item} "
            f"({activation.prop}) but only {max(remaining, 0.0):.2f} s remain at its bounded "
            "speed",
            robots=(self.robot_name,),
        ))

    def _report_violation(
        self, t: float, slack: np.ndarray, feedback: list[FeedbackRecord]
    ) -> None:
        tolerance = self.settings.slack_tolerance
        row_items = self._rows.items
        if self.composition == "rows":
            violated = sorted({item for item, row_slack in
                               zip(row_items, slack.tolist(), strict=True)
                               if row_slack > tolerance})
        else:
            violated = sorted(set(row_items))
        violated_items = tuple(violated)
        if violated_items == self._violated_items:
            return
        self._violated_items = violated_items
        feedback.append(FeedbackRecord(
            t, FeedbackKind.QP_INFEASIBLE, violated_items,
            f"{self.robot_name} cannot satisfy the CBFs of {', '.join(violated_items)} within "
            f"its input bounds (largest violation {float(slack.max()):.3g}); using the "
            "least-violating command",
            robots=(self.robot_name,),
        ))

    def _stop(
        self, t: float, reason: str, feedback: list[FeedbackRecord], items: tuple[str, ...]
    ) -> ControlResult:
        self._speed_m_s = 0.0
        self._last_command = (t, self._zero)
        if reason != self._stopped_reason:
            self._stopped_reason = reason
            feedback.append(FeedbackRecord(
                t, FeedbackKind.CONTROLLER_STOPPED, items, f"{self.robot_name} stopped: {reason}",
                robots=(self.robot_name,),
            ))
        return ControlResult(
            u=self._zero.copy(),
            wheel_mm_s=self.model.wheel_mm_s(self._zero),
            status=STATUS_STOPPED,
            slack=0.0,
            feedback=feedback,
            active_items=items,
        )

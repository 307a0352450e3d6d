"""The base station's decisions without its transport: events in, robot states in, payloads out.

The Zenoh base station and the fast simulator both drive one `BaseStationCore`, so a plan
recorded in virtual time is the plan the real base station would have broadcast; only the
clock and the transport differ (the Crazyswarm sim/real switch).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from eventstl.base_station.automaton import ProductAutomaton, build_product
from eventstl.base_station.compatibility import compatibility_oracle
from eventstl.base_station.planner import Plan, Planner
from eventstl.feedback import FeedbackKind, FeedbackRecord
from eventstl.spec.abstraction import COND, Abstraction, abstract
from eventstl.spec.ast import Mission
from eventstl.wire.messages import (
    ActivationPayload,
    EstopStatePayload,
    EventsPayload,
    FeedbackPayload,
    MissionPayload,
    PlanPayload,
    activation_to_payload,
    estop_state_payload,
    events_payload,
    feedback_from_record,
    plan_payload,
)
from eventstl.wire.mission import mission_payload

PLAN_HEARTBEAT_S = 0.2
"""The plan is re-sent at least this often (5 Hz) so robots can tell the base is alive."""
HEARTBEAT_SLACK_S = 0.05
"""A heartbeat is due this much early: a tick a hair short of 0.2 s after the last plan must
not push the next one a whole period later (0.3 s at 10 Hz, against the robots' 0.4 s)."""
EVENTS_HEARTBEAT_S = 1.0
ESTOP_HEARTBEAT_S = 1.0
"""The estop latch is broadcast at least this often (s), so an agent or console that missed a
change, or joined since, learns it within a second."""


@dataclass(frozen=True)
class CompiledMission:
    """A mission with everything derived from it before the run starts: its automaton is one
    component per item (see `build_product`)."""

    mission: Mission
    abstraction: Abstraction
    automaton: ProductAutomaton


def compile_mission(mission: Mission, cache_dir: str | None = None,
                    monolithic: bool = False) -> CompiledMission:
    """Abstract and translate the mission; `monolithic` builds the paper's one automaton."""
    abstraction = abstract(mission)
    return CompiledMission(mission, abstraction,
                           build_product(abstraction, cache_dir=cache_dir, monolithic=monolithic))


@dataclass
class BaseTick:
    """What the base station publishes after one tick (None: nothing due on that key)."""

    plan: PlanPayload | None
    events: EventsPayload | None
    feedback: list[FeedbackPayload] = field(default_factory=list)
    decision: Plan | None = None


class FleetEstop:
    """The fleet's estop latch as the base station holds and broadcasts it.

    Operators' estop and resume commands change it; `due()` hands out the `estop_state`
    broadcast on every change and every ESTOP_HEARTBEAT_S (s) between. `seq` counts the
    changes since this base station started; `by` is who sent the last change, as the sender
    says (a sample does not name its identity).
    """

    def __init__(self, latched: bool = False) -> None:
        self.stop = latched
        self.seq = 0
        self.since_ns: int | None = None
        self.by: str | None = None
        self._changed = True
        self._last_sent_s: float | None = None

    def command(self, stop: bool, by: str | None, now_ns: int) -> bool:
        """An operator's estop (True) or resume (False) at Unix time `now_ns`; True if it
        changed the latch (a second estop while latched changes nothing)."""
        if stop == self.stop:
            return False
        self.stop, self.by, self.since_ns = stop, by, now_ns
        self.seq += 1
        self._changed = True
        return True

    def payload(self) -> EstopStatePayload:
        return estop_state_payload(self.stop, self.seq, self.since_ns, self.by)

    def due(self, now_s: float) -> EstopStatePayload | None:
        """The broadcast due at monotonic time `now_s` (s), or None."""
        if not (self._changed or self._last_sent_s is None
                or now_s - self._last_sent_s >= ESTOP_HEARTBEAT_S - HEARTBEAT_SLACK_S):
            return None
        self._changed, self._last_sent_s = False, now_s
        return self.payload()


class BaseStationCore:
    """Holds the environment events and the robots' last poses and charges, and runs the
    planner."""

    def __init__(self, compiled: CompiledMission, t0_ns: int) -> None:
        self.compiled = compiled
        self.mission = compiled.mission
        self.t0_ns = t0_ns
        self.planner = Planner(
            compiled.mission,
            compiled.abstraction,
            compiled.automaton,
            compatibility_oracle(compiled.mission, compiled.abstraction),
        )
        self.events = {name: False for name in self.mission.events}
        self.poses = np.array([value for robot in self.mission.robots for value in robot.start])
        self.battery = np.full(len(self.mission.robots), np.nan)  # fraction 0-1, NaN unknown
        self._battery_items = _battery_items(compiled.abstraction)
        self._battery_unknown: dict[str, bool] = {}  # robot -> reported yet (once per run)
        self._pose_slices = {robot.name: slice(3 * k, 3 * k + 3)
                             for k, robot in enumerate(self.mission.robots)}
        self.pose_t: dict[str, float] = {}
        """Mission time (s) each robot's pose was taken, where its state said."""
        self._echo: dict[str, tuple[float, float]] = {}
        """Per robot, (t of its last state, mission time s it arrived here): echoed in plans
        so each agent measures its clock skew over a round trip (`onboard.safety.ClockSkew`)."""
        self._events_changed = True
        self.held: frozenset[str] = frozenset()
        self._held_changed = False
        self._last_plan_t: float | None = None
        self._last_plan_seq = -1
        self._last_events_t: float | None = None
        self._encoded_for: tuple | None = None
        self._encoded_active: list[ActivationPayload] = []

    def mission_payload(self) -> MissionPayload:
        return mission_payload(
            self.mission, self.compiled.abstraction.propositions, self.t0_ns,
            self.mission.sim.rate_hz, abstraction=self.compiled.abstraction,
        )

    def set_event(self, name: str, value: bool) -> bool:
        """Record an event's value; False if the mission has no such event (caller counts it)."""
        if name not in self.events:
            return False
        if self.events[name] != value:
            self.events[name] = value
            self._events_changed = True
        return True

    def robot_state(self, robot: str, x_m: float, y_m: float, theta_rad: float,
                    t_s: float | None = None, battery: float | None = None,
                    received_s: float | None = None) -> bool:
        """Record a robot's latest pose, taken at mission time `t_s` (s; None: now), and its
        charge (fraction 0-1, None: unknown), received at mission time `received_s` on this
        clock (None: not echoed); False for a robot not in the mission."""
        where = self._pose_slices.get(robot)
        if where is None:
            return False
        self.poses[where] = (x_m, y_m, theta_rad)
        if t_s is not None and math.isfinite(t_s):
            self.pose_t[robot] = t_s
            if received_s is not None and math.isfinite(received_s):
                self._echo[robot] = (t_s, received_s)
        self.battery[where.start // 3] = np.nan if battery is None else battery
        if battery is None and robot in self._battery_items:
            self._battery_unknown.setdefault(robot, False)
        return True

    def hold_robot(self, robot: str, held: bool) -> None:
        """Hold `robot` still (no CBF of it in the plan, so its agent drives nothing) or
        release it; the plan goes out at the next tick."""
        now_held = self.held | {robot} if held else self.held - {robot}
        if now_held != self.held:
            self.held, self._held_changed = frozenset(now_held), True

    def tick(self, t: float) -> BaseTick:
        """Plan at mission time t (s) and return the payloads due now."""
        decision = self.planner.step(t, self.poses, self.events, self.pose_t or None,
                                     battery=self.battery)
        plan = None
        if (decision.seq != self._last_plan_seq or self._last_plan_t is None or self._held_changed
                or t - self._last_plan_t >= PLAN_HEARTBEAT_S - HEARTBEAT_SLACK_S):
            key = (decision.active, self.held)
            if key != self._encoded_for:
                self._encoded_for = key
                self._encoded_active = [activation_to_payload(a) for a in decision.active
                                        if a.robot not in self.held]
            plan = plan_payload(t, decision.seq, decision.state, decision.next, decision.active,
                                encoded_active=self._encoded_active, echo=self._echo)
            self._last_plan_t, self._last_plan_seq = t, decision.seq
            self._held_changed = False
        events = None
        if (self._events_changed or self._last_events_t is None
                or t - self._last_events_t >= EVENTS_HEARTBEAT_S - 1e-9):
            events = events_payload(t, self.events)
            self._last_events_t, self._events_changed = t, False
        feedback = [feedback_from_record(record) for record in decision.feedback]
        feedback.extend(self._battery_unknown_feedback(t))
        return BaseTick(plan=plan, events=events, feedback=feedback, decision=decision)

    def _battery_unknown_feedback(self, t: float) -> list[FeedbackPayload]:
        """One record per robot whose charge a condition reads but which reports none: the
        condition cannot hold, so its items never trigger (never a silent default)."""
        records = []
        for robot, reported in self._battery_unknown.items():
            if reported:
                continue
            items = self._battery_items[robot]
            records.append(feedback_from_record(FeedbackRecord(
                t, FeedbackKind.BATTERY_UNKNOWN, items,
                f"{robot} reports no battery charge, so the {robot}.battery conditions of "
                f"{', '.join(items)} cannot hold until it does",
                robots=(robot,),
            )))
            self._battery_unknown[robot] = True
        return records

    def snapshot(self) -> dict[str, Any]:
        """The run's decisions so far as JSON data, for the base station's journal."""
        return {"events": dict(self.events), "planner": self.planner.snapshot()}

    def restore(self, snapshot: dict[str, Any]) -> None:
        """Continue a journaled run: its events and the planner's state. ValueError (saying
        why) for a snapshot that is not of this mission; nothing is changed then."""
        events = snapshot.get("events") if isinstance(snapshot, dict) else None
        if not (isinstance(events, dict) and set(events) == set(self.events)
                and all(isinstance(value, bool) for value in events.values())):
            raise ValueError("the journaled events are not this mission's")
        self.planner.restore(snapshot.get("planner"))
        self.events = dict(events)
        self._events_changed = True


def _battery_items(abstraction: Abstraction) -> dict[str, tuple[str, ...]]:
    """Robot -> the items with a condition on its charge."""
    items: dict[str, dict[str, None]] = {}
    for prop in abstraction.propositions:
        if prop.kind == COND and any(abstraction.predicates[index].reads_battery
                                     for index in prop.predicates):
            for robot in prop.robots:
                items.setdefault(robot, {})[prop.item] = None
    return {robot: tuple(names) for robot, names in items.items()}

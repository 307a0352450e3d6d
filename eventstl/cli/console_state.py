"""The fleet as the operator console sees it, without transport or screen (tested alone).

`ConsoleLink` (console.py) feeds it what the fleet broadcasts, from Zenoh threads, and the
screen reads `snapshot()` on a timer; so every method takes the lock, and time is passed in
(monotonic s) rather than read here.

A robot is lost when its liveliness token went away or its state is older than
`lost_after_s`; the base station is lost when its token went away or its plan (a 5 Hz
heartbeat) is older than that. An estop (or resume) the operator sent is confirmed by the
base station's `estop/state` broadcast saying the fleet's latch is so; until then it shows
as sent. The latch shown is the base's, whoever set it; how many robots report mode `estop`
(their own word that their wheels are held) is shown beside it.
"""

from __future__ import annotations

import threading
from collections import deque
from dataclasses import dataclass, field, replace
from datetime import datetime
from enum import Enum

from eventstl.wire.messages import (
    EstopStatePayload,
    EventsPayload,
    FeedbackPayload,
    MissionPayload,
    PlanPayload,
    RobotStatePayload,
)

LOST_AFTER_S = 1.0
"""As the agents' Zenoh lease: a robot or base silent this long is shown lost."""
FEEDBACK_SHOWN = 200
EVENT_KEYS = "123456789"
"""Keys that toggle the mission's first nine events, in mission order."""
MODE_ESTOP = "estop"


def estop_origin(estop: EstopStatePayload | None) -> str:
    """" by alice at 14:02:07" of an estop_state broadcast (local time), as much as it knows."""
    if estop is None:
        return ""
    by = f" by {estop.by}" if estop.by else ""
    at = (f" at {datetime.fromtimestamp(estop.since / 1e9):%H:%M:%S}"
          if estop.since is not None else "")
    return by + at


class StopState(Enum):
    """Where the fleet's estop stands, as the base station broadcasts it."""

    RUNNING = "running"
    SENT = "estop sent, not yet confirmed by the base station"
    CONFIRMED = "estopped, confirmed by the base station"
    RESUME_SENT = "resume sent, not yet confirmed by the base station"


@dataclass(frozen=True)
class RobotView:
    robot: str
    alive: bool = False
    state: RobotStatePayload | None = None
    seen_s: float | None = None  # monotonic time of its last state


@dataclass(frozen=True)
class ConsoleView:
    """One consistent picture for the screen."""

    now_s: float
    mission: MissionPayload | None
    base_alive: bool
    base_lost: bool
    robots: tuple[RobotView, ...]
    lost_robots: tuple[str, ...]
    plan: PlanPayload | None
    events: dict[str, bool]
    event_keys: tuple[tuple[str, str], ...]
    feedback: tuple[FeedbackPayload, ...]
    feedback_total: int  # feedback records received so far; `feedback` holds the newest
    stop: StopState
    estop: EstopStatePayload | None  # the base's latest estop_state broadcast
    robots_held: int  # live robots reporting mode estop


@dataclass
class _Fleet:
    mission: MissionPayload | None = None
    base_alive: bool = False
    plan: PlanPayload | None = None
    plan_seen_s: float | None = None
    events: dict[str, bool] = field(default_factory=dict)
    robots: dict[str, RobotView] = field(default_factory=dict)
    feedback: deque = field(default_factory=lambda: deque(maxlen=FEEDBACK_SHOWN))
    feedback_total: int = 0
    estop: EstopStatePayload | None = None
    estop_pending: bool | None = None  # the estop (True) or resume sent, not yet confirmed


class ConsoleState:
    """What the fleet broadcast, and what the operator asked for."""

    def __init__(self, lost_after_s: float = LOST_AFTER_S) -> None:
        self._lost_after_s = lost_after_s
        self._lock = threading.Lock()
        self._fleet = _Fleet()

    # ---- from the fleet (Zenoh threads) -----------------------------------------------------

    def on_mission(self, payload: MissionPayload) -> None:
        with self._lock:
            self._fleet.mission = payload
            for robot in payload.robots:
                self._fleet.robots.setdefault(robot.id, RobotView(robot.id))

    def on_base_token(self, alive: bool) -> None:
        with self._lock:
            self._fleet.base_alive = alive

    def on_robot_token(self, robot: str, alive: bool) -> None:
        with self._lock:
            view = self._fleet.robots.get(robot, RobotView(robot))
            self._fleet.robots[robot] = replace(view, alive=alive)

    def on_state(self, robot: str, payload: RobotStatePayload, now_s: float) -> None:
        with self._lock:
            view = self._fleet.robots.get(robot, RobotView(robot, alive=True))
            self._fleet.robots[robot] = replace(view, state=payload, seen_s=now_s)

    def on_plan(self, payload: PlanPayload, now_s: float) -> None:
        with self._lock:
            self._fleet.plan, self._fleet.plan_seen_s = payload, now_s

    def on_events(self, payload: EventsPayload) -> None:
        with self._lock:
            self._fleet.events = dict(payload.values)

    def on_estop_state(self, payload: EstopStatePayload) -> None:
        """The base station's broadcast of the fleet's latch: it confirms what was sent."""
        with self._lock:
            self._fleet.estop = payload
            if payload.stop == self._fleet.estop_pending:
                self._fleet.estop_pending = None

    def on_feedback(self, payload: FeedbackPayload) -> None:
        with self._lock:
            self._fleet.feedback.append(payload)
            self._fleet.feedback_total += 1

    # ---- from the operator ---------------------------------------------------------------------

    def requested_stop(self, stop: bool) -> None:
        """The operator sent estop (True) or resume (False)."""
        with self._lock:
            self._fleet.estop_pending = stop

    def event_value(self, name: str) -> bool:
        """The event's value as the base last broadcast it (False before any broadcast)."""
        with self._lock:
            return self._fleet.events.get(name, False)

    # ---- to the screen ---------------------------------------------------------------------------

    def snapshot(self, now_s: float) -> ConsoleView:
        with self._lock:
            fleet = self._fleet
            robots = tuple(sorted(fleet.robots.values(), key=lambda view: view.robot))
            lost = tuple(view.robot for view in robots if self._lost(view, now_s))
            base_lost = not fleet.base_alive or (
                fleet.plan_seen_s is not None and now_s - fleet.plan_seen_s > self._lost_after_s)
            names = tuple(fleet.mission.events) if fleet.mission else tuple(fleet.events)
            return ConsoleView(
                now_s=now_s, mission=fleet.mission, base_alive=fleet.base_alive,
                base_lost=base_lost, robots=robots, lost_robots=lost, plan=fleet.plan,
                events={name: fleet.events.get(name, False) for name in names},
                event_keys=tuple(zip(EVENT_KEYS, names, strict=False)),
                feedback=tuple(fleet.feedback), feedback_total=fleet.feedback_total,
                stop=self._stop_state(), estop=fleet.estop,
                robots_held=sum(1 for view in robots if view.robot not in lost and view.state
                                and view.state.mode == MODE_ESTOP),
            )

    def _lost(self, view: RobotView, now_s: float) -> bool:
        if not view.alive:
            return True
        return view.seen_s is not None and now_s - view.seen_s > self._lost_after_s

    def _stop_state(self) -> StopState:
        pending = self._fleet.estop_pending
        if pending is not None:
            return StopState.SENT if pending else StopState.RESUME_SENT
        latched = self._fleet.estop is not None and self._fleet.estop.stop
        return StopState.CONFIRMED if latched else StopState.RUNNING

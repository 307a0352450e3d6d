"""The onboard agent: one robot's control loop between the base station's plan and its Create 2.

Every tick (default 20 Hz, up to 66 Hz, the OI's 15 ms sensor period): read the Create 2's
newest sensor frame (no request round trip), take the pose (encoder odometry, or the latest
`mocap/{id}` fix), stack it with the other robots' last reported poses (their mission start
poses until heard from), run `RobotController.step(mission time, x, activations of the latest
plan)`, send the wheel speeds, and publish `robot/{id}/state` (plus new feedback on
`robot/{id}/feedback`), each with its Zenoh session id. Other robots' states are taken from
their own keys only (rate-limited per key, dropped unread beyond it); states on keys of no
mission robot are only sampled and counted, never decoded, so a flood of them cannot slow the
loop. Mission time is (Unix time - t0) / 1 s, so the clocks must be synchronised (chrony/NTP),
as the base station's docstring says.

Safety: the wheels are stopped (and feedback says why, once when it starts and once when it
ends) while any reason of `safety.Hold` holds; the published `mode` is the first of them in
this order (the rules themselves are in `safety.RobotSafety`, tested without Zenoh or ptys):

- `asleep`: the Create 2 went silent after the OI's five minutes in Passive mode (a Safe-mode
  trip by a wheel drop that lasted that long, with no BRC wired): it ignores the port until
  its Clean button is pressed or BRC is pulsed; reconnect attempts every REPAIR_PERIOD_S.
- `not_answering`: no sensor frame from the Create 2 (or the port failed); reconnect attempts
  every REPAIR_PERIOD_S.
- `tripped`: the robot left the commanded OI mode (a Safe-mode trip to Passive); re-entering
  the mode is tried every REPAIR_PERIOD_S unless a wheel drop is sensed (which the OI refuses
  Safe mode for), also while a cliff is sensed: the OI trips on a cliff only while driving
  toward it, the `hazard` hold keeps the wheels stopped, and Safe mode never sleeps, where
  Passive sleeps after five minutes.
- `hazard`: a bump, cliff or wheel drop is sensed; it lasts until the sensor clears.
- `estop`: an operator's `estop` with stop=true latched it (the callback also stops the wheels
  at once, without waiting for the tick); a `resume` (stop=false) releases it. The base
  station's `estop/state` broadcast latches it too, never releases it (`estop.EstopLatch`).
- `deadman`: the deadman watchdog (`drivers.deadman`, a process of its own holding the serial
  port) stopped the wheels because this loop did not beat for its timeout (frozen, overrun,
  blocked); held until a plan arrives after that, so a resumed loop never drives on a stale
  plan. Also while the watchdog process is gone (it is restarted every REPAIR_PERIOD_S).
- `duplicate`: another live Zenoh session's liveliness token claims this robot id (a second
  computer configured as it, an orphaned agent of an earlier run). Agents already running
  are asked for before this one's token goes up, so a second agent never drives a tick, and
  the first holds too (as the base station's plan holds both) until only one is left.
- `base_lost`: no plan for PLAN_TIMEOUT_S (the base sends one at >= 5 Hz) or the base
  station's liveliness token went away; control resumes when both are back. A base station
  whose token comes back after all were gone is asked for its mission first, because a
  restarted base is a new run with a new t0: the same mission is followed on the new run's
  mission time; another mission (or none that parses) keeps the robot stopped.
- `clock_skew`: the mission clock differs from the base station's (measured on every plan)
  by more than the skew limit (default 0.1 s); above 20 ms a `clock_skew_warning` is sent.
- `no_pose`: with `--pose mocap`, no motion-capture fix for MOCAP_TIMEOUT_S.
- `pose_unknown`: with `--pose odometry`, the agent was restarted during a run it had joined
  (its `journal` says so) or its serial link was re-connected: the pose it had is lost, and it
  is never reset to the mission start silently. Held until an operator tells the pose
  (`eventstl pose ID X Y THETA`, on `robot/{id}/pose`); meanwhile no `robot/{id}/state` is
  published, so no log holds a made-up pose (the feedback says why).
- `waiting`: no plan yet, mission time before 0, (with `--pose mocap`) no first fix yet, or
  the one tick that holds the wheels while it releases the deadman's own hold (at start-up
  and after a trip): not a fault, so no feedback.

Otherwise `mode` is the controller's status (ok, idle, relaxed, stopped). The loop beats the
deadman once per tick, after the tick's wheel command.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import replace
from typing import Any

import msgspec
import numpy as np
import zenoh

from eventstl.activation import Activation
from eventstl.drivers.create2 import (
    Create2Driver,
    Create2Error,
    Create2State,
    RobotAsleep,
    RobotNotAnswering,
    RobotTripped,
)
from eventstl.drivers.deadman import Deadman, DeadmanError, DeadmanStatus
from eventstl.feedback import FeedbackKind
from eventstl.onboard.controller import ControllerSettings, RobotController
from eventstl.onboard.estop import EstopLatch
from eventstl.onboard.journal import RunJournal
from eventstl.onboard.limits import (
    DEFAULT_RATE_HZ,
    DEFAULT_SKEW_LIMIT_S,
    MAX_RATE_HZ,
    MIN_RATE_HZ,
    POSE_SOURCES,
)
from eventstl.onboard.margins import PoseErrorBounds, template_settings
from eventstl.onboard.nominal import NominalSettings
from eventstl.onboard.prediction import CommandHistory
from eventstl.onboard.safety import (
    WAITING_MODE,
    ClockSkew,
    Hold,
    RobotSafety,
    SafetyInputs,
)
from eventstl.spec.abstraction import HOLD, REACH, abstract
from eventstl.spec.ast import Mission
from eventstl.spec.errors import MissionError
from eventstl.ticker import Ticker
from eventstl.wire.keys import ROLE_BASE, ROLE_ROBOT, FleetKeys
from eventstl.wire.messages import (
    DropCounter,
    EstopPayload,
    EstopStatePayload,
    FeedbackPayload,
    MissionPayload,
    MocapPayload,
    PlanPayload,
    RobotStatePayload,
    SetPosePayload,
    encode,
    feedback_from_record,
    feedback_payload,
    plan_activations,
    robot_state_payload,
)
from eventstl.wire.mission import PlanBounds, mission_from_payload
from eventstl.wire.ratelimit import RateLimit
from eventstl.wire.session import (
    MISSION_QUERY_TIMEOUT_S,
    declare_json_subscriber,
    declare_publisher,
    query_mission,
)
from eventstl.wire.watch import declare_alive_subscriber

log = logging.getLogger(__name__)

REPAIR_PERIOD_S = 1.0
ESTOP_LOCK_WAIT_S = 0.2
"""How long the estop callback waits for the loop to release the robot (it may be busy
reconnecting); if it cannot, the latched estop stops the wheels on the next tick."""
TICK_HISTORY = 4096
STATE_RATE_HZ, STATE_BURST = 2 * MAX_RATE_HZ, 64
"""Another robot's states decoded per second (it publishes at most MAX_RATE_HZ); more are
dropped unread."""
STRAY_SAMPLES = 256
"""States on keys of no mission robot counted per drain; Zenoh's ring drops the rest unread."""
STRAY_DRAIN_PERIOD_S = 1.0
OTHER_SESSIONS_KEPT = 8
"""Other live sessions claiming this robot id that are tracked: more are still a duplicate."""


def robot_mission(payload: MissionPayload, robot_id: str) -> Mission:
    """The mission of a mission payload, checked to be one this robot can run.

    Raises MissionError if the source does not parse, `robot_id` is not one of its robots,
    or the robot is not a Create 2.
    """
    mission = mission_from_payload(payload)
    if robot_id not in mission.robot_names:
        raise MissionError(
            f"robot {robot_id!r} is not in mission {mission.name!r} "
            f"(its robots: {', '.join(mission.robot_names)})"
        )
    model = mission.robot(robot_id).model
    if model != "create2":
        raise MissionError(
            f"robot {robot_id} of mission {mission.name!r} is {model}: `eventstl robot` drives "
            "Create 2s only; simulate this mission with `eventstl sim --fast`"
        )
    return mission


def hazards(state: Create2State) -> list[str]:
    """What the robot's sensors report that must stop it (bumps, cliffs, wheel drops)."""
    sensed = [
        ("bump left", state.bump_left), ("bump right", state.bump_right),
        ("cliff left", state.cliff_left), ("cliff front-left", state.cliff_front_left),
        ("cliff front-right", state.cliff_front_right), ("cliff right", state.cliff_right),
        ("wheel drop left", state.wheel_drop_left), ("wheel drop right", state.wheel_drop_right),
    ]
    return [name for name, present in sensed if present]


class RobotAgent:
    """The onboard agent of robot `robot_id` on an open Zenoh session and a connected driver.

    Construction declares everything on the session (the liveliness token last, once the
    agent can act); `run()` ticks until `stop()`; `close()`, after `run()` returned, stops the
    wheels, leaves the robot in Passive, withdraws the token and ends the `deadman` watchdog
    (the session stays the caller's). Zenoh callbacks update state under a lock and wake the
    loop; only the estop callback touches the robot, to stop it at once. Without a `deadman`
    nothing stops the wheels if this process dies or hangs: only for in-process tests.
    """

    def __init__(
        self,
        session: zenoh.Session,
        mission: Mission,
        t0_ns: int,
        robot_id: str,
        driver: Create2Driver,
        *,
        keys: FleetKeys | None = None,
        rate_hz: float = DEFAULT_RATE_HZ,
        pose_source: str = "odometry",
        deadman: Deadman | None = None,
        journal: RunJournal | None = None,
        skew_limit_s: float = DEFAULT_SKEW_LIMIT_S,
        on_feedback: Callable[[FeedbackPayload], None] | None = None,
        pose_error: PoseErrorBounds | None = None,
        wheel_accel_m_s2: float | None = None,
        motor_lag_s: float = 0.0,
        reverse: bool = True,
        network: Callable[[Callable[..., None]], Callable[..., None]] | None = None,
    ) -> None:
        if not MIN_RATE_HZ <= rate_hz <= MAX_RATE_HZ:
            raise MissionError(f"control rate must be within {MIN_RATE_HZ:g}..{MAX_RATE_HZ:g} "
                               f"Hz, got {rate_hz:g}")
        if pose_source not in POSE_SOURCES:
            raise MissionError(f"pose source must be one of {', '.join(POSE_SOURCES)}, "
                               f"got {pose_source!r}")
        self.mission = mission
        self.t0_ns = int(t0_ns)
        self._session = session
        self.robot_id = robot_id
        self.driver = driver
        self.keys = keys or FleetKeys()
        self.rate_hz = float(rate_hz)
        self.pose_source = pose_source
        self.drops = DropCounter()
        self.tick_durations_s: deque[float] = deque(maxlen=TICK_HISTORY)
        self.mode = WAITING_MODE
        self.safety = RobotSafety(robot_id, skew_limit_s=skew_limit_s)
        self.deadman = deadman
        self._deadman_holding = deadman is not None  # it holds the wheels until released
        self._journal = journal
        # Why the odometry pose is unknown, for the next tick (None: it is not, or mocap).
        self._pose_lost: str | None = None
        if journal is not None:
            if pose_source == "odometry" and journal.was_in(self.t0_ns):
                self._pose_lost = ("its agent was restarted during the run (the odometry it "
                                   "had, and any motion since, is lost)")
            journal.joined(self.t0_ns)
        abstraction = abstract(mission)
        self.controller = RobotController(mission, abstraction, robot_id,
                                          settings=ControllerSettings(templates=template_settings(
                                              pose_error or PoseErrorBounds()),
                                              nominal=NominalSettings(reverse=reverse),
                                              wheel_accel_m_s2=wheel_accel_m_s2))
        self._plan_bounds = PlanBounds.of(abstraction.propositions)
        self._own_props = {
            prop.name for prop in abstraction.propositions
            if robot_id in prop.robots and prop.kind in (REACH, HOLD)
        }
        self._items = sorted({prop.item for prop in abstraction.propositions
                              if robot_id in prop.robots})
        index = mission.robot_index(robot_id)
        self._own = slice(3 * index, 3 * index + 3)
        self._slices = {robot.name: slice(3 * k, 3 * k + 3)
                        for k, robot in enumerate(mission.robots)}
        self._on_feedback = on_feedback
        self._lock = threading.Lock()
        self._driver_lock = threading.Lock()
        self._ticker = Ticker(self.rate_hz)
        # Written by callbacks under _lock:
        self._others = np.array([value for robot in mission.robots for value in robot.start])
        self._activations: tuple[Activation, ...] = ()
        self._plan_seq: int | None = None
        self._plan_received_s: float | None = None
        self._skew = ClockSkew()
        self._bases: set[str] = set()
        self._bases_gone = False  # every base token went away since the mission was fetched
        self._run_ended = False  # the base said it ended its run (FeedbackKind.RUN_ENDED)
        self._mission_check_due = False  # a base came back: which run does it serve?
        self._base_run: MissionPayload | MissionError | None = None  # its answer
        self._estop = EstopLatch()
        self._other_sessions: set[str] = set()  # other agents' Zenoh sessions running as robot_id
        # Sessions whose token went away: a session id is never reused, so a late reply to the
        # start-up query cannot bring one back.
        self._gone_sessions: deque[str] = deque(maxlen=4 * OTHER_SESSIONS_KEPT)
        self._mocap: tuple[float, float, float] | None = None
        self._mocap_received_s: float | None = None
        self._mocap_t = 0.0  # the fix's capture time, mission s
        self._told_pose: tuple[float, float, float] | None = None
        # Owned by the loop:
        self._commands = CommandHistory(motor_lag_s)  # for predicting a fix forward to now
        self._x = self._others.copy()
        self._pose = tuple(mission.robot(robot_id).start)
        self._battery: float | None = None
        self._sensed: tuple[str, ...] = ()  # hazards of the last state the robot sent
        self._next_repair_s = -math.inf
        self._next_deadman_start_s = -math.inf
        self._deadman_lost = False  # its process died and is not restarted yet
        self._mission_query: threading.Thread | None = None
        self._next_mission_query_s = -math.inf
        self._foreign_run: str | None = None  # why the base's run is not one this agent can join
        self._closed = False
        self._next_stray_drain_s = -math.inf
        self._state_publisher = declare_publisher(session, self.keys.robot_state(robot_id),
                                                  droppable=True)
        # Simulation only: the plans it hears and the states it sends cross a simulated
        # network (`eventstl.sim.disturbances.DelayStage.delayed`) on top of the real one.
        delayed = network or (lambda deliver: deliver)
        self._put_state = delayed(self._state_publisher.put)
        self._feedback_publisher = declare_publisher(
            session, self.keys.robot_feedback(robot_id), droppable=False)
        self._session_id = str(session.info.zid())
        liveliness = session.liveliness()
        other_states = [self.keys.robot_state(name) for name in mission.robot_names
                        if name != robot_id]
        state_limit = RateLimit(other_states, STATE_RATE_HZ, STATE_BURST)
        self._known_state_keys = frozenset(
            [*other_states, self.keys.robot_state(robot_id)])
        self._declared: list[Any] = [
            declare_json_subscriber(session, self.keys.plan, "plan", delayed(self._on_plan),
                                    self.drops),
            *(declare_json_subscriber(session, key, "robot_state", self._on_robot_state,
                                      self.drops, state_limit) for key in other_states),
            declare_json_subscriber(session, self.keys.estop, "estop", self._on_estop,
                                    self.drops),
            declare_json_subscriber(session, self.keys.feedback, "feedback",
                                    self._on_fleet_feedback, self.drops),
            declare_json_subscriber(session, self.keys.estop_state, "estop_state",
                                    self._on_estop_state, self.drops),
            declare_alive_subscriber(session, self.keys, ROLE_BASE, self._on_base_token),
        ]
        if pose_source == "mocap":
            self._declared.append(declare_json_subscriber(
                session, self.keys.mocap(robot_id), "mocap", self._on_mocap, self.drops))
        else:
            self._declared.append(declare_json_subscriber(
                session, self.keys.robot_pose(robot_id), "set_pose", self._on_told_pose,
                self.drops))
        # Read by the loop once a second, never by a callback: a flood of states on keys of no
        # mission robot costs Zenoh's ring buffer, not a decode per payload.
        self._stray = session.declare_subscriber(self.keys.any_robot_state,
                                                 zenoh.handlers.RingChannel(STRAY_SAMPLES))
        self._declared.append(self._stray)
        # One robot id, one robot: agents already running as robot_id are known before this
        # one's token goes up (so it never drives a tick), later ones through the subscriber.
        self._session_id = str(session.info.zid())
        claims = f"{self.keys.alive(ROLE_ROBOT, robot_id)}/*"
        self._declared.append(liveliness.declare_subscriber(claims, self._on_robot_token,
                                                            history=True))
        for reply in liveliness.get(claims, timeout=MISSION_QUERY_TIMEOUT_S):
            if reply.ok is not None:
                self._on_robot_token(reply.ok)
        self._declared.append(liveliness.declare_token(
            self.keys.alive(ROLE_ROBOT, robot_id, self._session_id)))

    # ---- clock -------------------------------------------------------------------------------

    def mission_time(self) -> float:
        return (time.time_ns() - self.t0_ns) / 1e9

    @property
    def activations(self) -> tuple[Activation, ...]:
        """The activations of the latest plan (every robot's; the controller picks its own)."""
        with self._lock:
            return self._activations

    # ---- Zenoh callbacks (Zenoh threads) --------------------------------------------------------

    def _on_plan(self, key: str, payload: PlanPayload) -> None:
        if self.drops.refuse(key, self._plan_bounds.problem(payload)):
            return
        activations = plan_activations(payload)
        unknown = sorted({activation.prop for activation in activations
                          if activation.robot == self.robot_id
                          and activation.prop not in self._own_props})
        if unknown:
            self.drops.drop(key, f"activates {', '.join(unknown)}, which {self.robot_id} does "
                                 "not have: is the base station running another mission?")
            return
        received_t = self.mission_time()
        with self._lock:
            changed = payload.seq != self._plan_seq
            self._plan_seq = payload.seq
            self._activations = activations
            self._plan_received_s = time.monotonic()
            echo = payload.echo.get(self.robot_id)
            self._skew.add(received_t, payload.t, None if echo is None else tuple(echo))
        if changed:
            self._ticker.wake()

    def _on_robot_state(self, key: str, payload: RobotStatePayload) -> None:
        where = self._slices[self.keys.chunk_after(key, "robot")]  # subscribed per robot
        with self._lock:
            self._others[where] = (payload.x, payload.y, payload.theta)

    def _on_estop(self, _key: str, payload: EstopPayload) -> None:
        stop = payload.stop
        with self._lock:
            self._estop.command(stop, time.monotonic())
        self._stop_at_once(stop)

    def _on_estop_state(self, _key: str, payload: EstopStatePayload) -> None:
        with self._lock:
            stop = self._estop.broadcast(payload.stop, time.monotonic())
        if stop:
            self._stop_at_once(True)

    def _stop_at_once(self, stop: bool) -> None:
        """Stop the wheels from this callback (if `stop`) and wake the loop."""
        if stop and self._driver_lock.acquire(timeout=ESTOP_LOCK_WAIT_S):
            try:
                self.driver.stop()
            except Create2Error as error:
                log.warning("estop could not reach the robot now (%s); the loop keeps it "
                            "stopped", error)
            finally:
                self._driver_lock.release()
        self._ticker.wake()

    def _on_fleet_feedback(self, _key: str, payload: FeedbackPayload) -> None:
        if payload.kind == FeedbackKind.RUN_ENDED:
            with self._lock:
                self._run_ended = True

    def _on_base_token(self, base: str, alive: bool) -> None:
        with self._lock:
            if alive:
                self._run_ended = False
                if self._bases_gone:
                    self._bases_gone = False
                    self._mission_check_due = True
                    self._base_run = None
                self._bases.add(base)
            else:
                self._bases.discard(base)
                self._bases_gone = not self._bases
        self._ticker.wake()

    def _on_robot_token(self, sample: zenoh.Sample) -> None:
        robot, session_id = self.keys.alive_session(str(sample.key_expr), ROLE_ROBOT)
        if robot != self.robot_id or session_id == self._session_id:
            return
        with self._lock:
            if sample.kind != zenoh.SampleKind.PUT:
                self._other_sessions.discard(session_id)
                self._gone_sessions.append(session_id)
            elif (len(self._other_sessions) < OTHER_SESSIONS_KEPT
                  and session_id not in self._gone_sessions):
                self._other_sessions.add(session_id)
        self._ticker.wake()

    def _on_mocap(self, _key: str, payload: MocapPayload) -> None:
        with self._lock:
            self._mocap = (payload.x, payload.y, payload.theta)
            self._mocap_received_s = time.monotonic()
            self._mocap_t = payload.t

    def _on_told_pose(self, _key: str, payload: SetPosePayload) -> None:
        with self._lock:
            self._told_pose = (payload.x, payload.y, payload.theta)
        self._ticker.wake()

    # ---- the loop (one thread) -------------------------------------------------------------

    def run(self) -> None:
        """Tick at `rate_hz` until `stop()`; a new plan wakes the loop for a tick at once."""
        while self._ticker.wait():
            self.tick()

    def stop(self) -> None:
        """Make `run()` return (from any thread, e.g. a signal's callback)."""
        self._ticker.stop()

    def tick(self) -> None:
        """One control step: sense, decide, drive, beat the deadman, publish."""
        started_s = time.perf_counter()
        now_s = time.monotonic()
        checking_run = self._follow_base_run(now_s)
        t = self.mission_time()
        deadman = self._deadman_status(now_s)
        if deadman.tripped:
            # A loop frozen after reading the clock sees the trip only now: a plan that came
            # before this (while it froze, or before) must not count as the fresh one.
            now_s = time.monotonic()
        with self._driver_lock:
            state, faults = self._read_robot(now_s)
            told_pose = self._take_told_pose()
            pose_lost, self._pose_lost = self._pose_lost, None
            if state is not None:
                self._battery = state.battery_fraction if state.capacity_mah else None
                self._sensed = tuple(hazards(state))
            elif Hold.TRIPPED in self.safety.holds:  # silent: not seen back in its mode yet
                faults.setdefault(Hold.TRIPPED, self.safety.holds[Hold.TRIPPED])
            with self._lock:
                inputs = SafetyInputs(
                    now_s=now_s, t=t,
                    asleep=faults.get(Hold.ASLEEP),
                    not_answering=faults.get(Hold.NOT_ANSWERING),
                    tripped=faults.get(Hold.TRIPPED),
                    hazards=self._sensed,  # a silent robot's last ones: not cleared yet
                    estopped=self._estop.latched, base_present=bool(self._bases),
                    run_ended=self._run_ended,
                    base_problem=self._base_problem(checking_run),
                    plan_received_s=self._plan_received_s,
                    deadman_tripped=deadman.tripped, deadman_alive=deadman.alive,
                    deadman_holding=self._deadman_holding,
                    other_agents=len(self._other_sessions),
                    mocap=self.pose_source == "mocap",
                    mocap_received_s=self._mocap_received_s, skew_s=self._skew.skew_s,
                    pose_lost=pose_lost, pose_set=told_pose is not None)
                activations = self._activations
                self._x[:] = self._others
                mocap, mocap_t = self._mocap, self._mocap_t
            decision = self.safety.decide(inputs)
            if inputs.mocap:
                if mocap is not None and Hold.NO_POSE not in decision.holds:
                    # the fix is as old as its capture time: predict it forward to now
                    self._pose = tuple(self._commands.predict(
                        self.controller.model, np.array(mocap), mocap_t, t))
            elif told_pose is not None:
                self._pose = told_pose
            elif state is not None:
                self._pose = state.pose
            result = None
            if decision.may_drive:
                self._x[self._own] = self._pose
                result = self.controller.step(t, self._x, activations)
                wheels = result.wheel_mm_s
                self._commands.record(t, result.u)
            else:
                wheels = (0, 0)
                self._commands.record(t, np.zeros(self.controller.model.input_size))
            driven = False
            if state is not None:
                try:
                    self.driver.drive_wheels(*wheels)
                    driven = True
                except Create2Error as error:  # reported when the next read fails too
                    decision = replace(decision, holds={**decision.holds,
                                                        Hold.NOT_ANSWERING: str(error)})
            self._beat(released=driven and wheels == (0, 0))
        feedback = [self._feedback(t, kind, message) for kind, message in decision.feedback]
        if told_pose is not None:
            feedback.append(self._feedback(t, FeedbackKind.POSE_SET, (
                f"{self.robot_id}'s odometry continues from the pose it was told: "
                f"({told_pose[0]:.3f} m, {told_pose[1]:.3f} m, {told_pose[2]:.3f} rad)")))
        if result is not None:
            feedback.extend(feedback_from_record(record) for record in result.feedback)
        self.mode = decision.mode(None if result is None else result.status)
        if Hold.POSE_UNKNOWN not in decision.holds:  # no made-up pose in anyone's log
            self._put_state(encode("robot_state", robot_state_payload(
                t, *self._pose, self.mode, self._battery, feedback, self._session_id)))
        for record in feedback:
            self._feedback_publisher.put(encode("feedback", msgspec.structs.replace(
                record, session=self._session_id)))
            log.info("feedback t=%.2f s [%s] %s", record.t, record.kind, record.message)
            if self._on_feedback is not None:
                self._on_feedback(record)
        self._drain_stray(now_s)
        self.tick_durations_s.append(time.perf_counter() - started_s)

    def _drain_stray(self, now_s: float) -> None:
        """Count, once every STRAY_DRAIN_PERIOD_S and at most STRAY_SAMPLES, the states on keys
        of no robot of the mission (undecoded)."""
        if now_s < self._next_stray_drain_s:
            return
        self._next_stray_drain_s = now_s + STRAY_DRAIN_PERIOD_S
        for _ in range(STRAY_SAMPLES):
            sample = self._stray.try_recv()
            if sample is None:
                return
            key = str(sample.key_expr)
            if key not in self._known_state_keys:
                self.drops.drop(key, f"robot {self.keys.chunk_after(key, 'robot')!r} is not in "
                                     f"mission {self.mission.name!r}")

    def _take_told_pose(self) -> tuple[float, float, float] | None:
        """An operator's pose that came since the last tick, now the odometry's (driver lock
        held)."""
        with self._lock:
            told, self._told_pose = self._told_pose, None
        if told is not None:
            self.driver.set_pose(*told)
        return told

    def _deadman_status(self, now_s: float) -> DeadmanStatus:
        """What the watchdog said since the last tick; a dead one is restarted every
        REPAIR_PERIOD_S, the first time one period after it died (the new one holds the
        wheels until released, as at start-up, and the robot waits for a fresh plan)."""
        if self.deadman is None:
            return DeadmanStatus(tripped=False, alive=True)
        status = self.deadman.poll()
        if status.tripped:
            self._deadman_holding = True
        if status.alive:
            return status
        if not self._deadman_lost:
            self._deadman_lost = True
            self._next_deadman_start_s = now_s + REPAIR_PERIOD_S
        if now_s < self._next_deadman_start_s:
            return status
        self._next_deadman_start_s = now_s + REPAIR_PERIOD_S
        self.deadman.close()  # reaps the dead one
        try:
            self.deadman = Deadman.start(self.deadman.port, self.deadman.timeout_s)
        except DeadmanError as error:
            log.warning("%s", error)
            return status
        self._deadman_lost = False
        self._deadman_holding = True
        return DeadmanStatus(tripped=True, alive=True)

    def _beat(self, released: bool) -> None:
        """Tell the watchdog this tick ran; release its stop once this tick held the wheels."""
        if self.deadman is None:
            return
        release = self._deadman_holding and released
        self.deadman.beat(release=release)
        if release:
            self._deadman_holding = False

    def _base_problem(self, checking_run: bool) -> str | None:
        """Why the base station's run cannot be followed now (besides a missing token or a
        stale plan), or None."""
        if checking_run:
            return "the base station is back; asking which run it serves"
        return self._foreign_run

    def _follow_base_run(self, now_s: float) -> bool:
        """After a base station came back: ask for its mission (on a worker thread, every
        MISSION_QUERY_TIMEOUT_S until it answers, so the loop never blocks), then follow its
        run. True while the answer is awaited."""
        with self._lock:
            due, answer = self._mission_check_due, self._base_run
            if answer is not None:
                self._mission_check_due = False
                self._base_run = None
        if not due:
            return False
        if answer is None:
            asking = self._mission_query is not None and self._mission_query.is_alive()
            if not asking and now_s >= self._next_mission_query_s:
                self._next_mission_query_s = now_s + MISSION_QUERY_TIMEOUT_S
                self._mission_query = threading.Thread(
                    target=self._ask_base_run, name=f"{self.robot_id}-mission-query",
                    daemon=True)
                self._mission_query.start()
            return True
        self._join_run(answer)
        return False

    def _ask_base_run(self) -> None:
        """One mission query (worker thread); an answer is left for the loop."""
        answer: MissionPayload | MissionError | None
        try:
            answer = query_mission(self._session, self.keys)
        except MissionError as error:
            answer = error
        if answer is None:
            return
        with self._lock:
            if self._mission_check_due:
                self._base_run = answer
        self._ticker.wake()

    def _join_run(self, answer: MissionPayload | MissionError) -> None:
        """Take the t0 of the base station's run if it runs this agent's mission; otherwise
        note why the robot must stay stopped."""
        if isinstance(answer, MissionError):
            self._foreign_run = answer.message
            return
        if answer.source != self.mission.source_text:
            self._foreign_run = (f"the base station now runs another mission "
                                 f"({answer.name!r}); restart this agent to join it")
            return
        self._foreign_run = None
        t0_ns = int(answer.t0)
        if t0_ns != self.t0_ns:
            with self._lock:
                self._skew = ClockSkew()  # lags against the old t0 say nothing
            log.info("the base station started a new run of %r: mission time now counts "
                     "from t0 = %d ns (was %d ns)", self.mission.name, t0_ns, self.t0_ns)
            self.t0_ns = t0_ns
            if self._journal is not None:
                try:
                    self._journal.joined(t0_ns)
                except MissionError as error:
                    log.warning("%s", error)

    def _read_robot(self, now_s: float) -> tuple[Create2State | None, dict[Hold, str]]:
        """The robot's state (None if it is not answering) and the faults it shows; repairs a
        trip or a dead link every REPAIR_PERIOD_S, the first time one period after it began."""
        try:
            return self.driver.read_state(), {}
        except RobotTripped as trip:
            state, fault = trip.state, {Hold.TRIPPED: self._trip_message(trip)}
            repair = self.driver.recover
            if state.any_wheel_drop:  # the OI refuses Safe mode while a wheel hangs
                return state, fault
        except RobotNotAnswering as error:
            state, fault = None, self._silent_fault(error)
            repair = self.driver.reconnect
        if not any(hold in self.safety.holds for hold in fault):
            self._next_repair_s = now_s + REPAIR_PERIOD_S
        if now_s < self._next_repair_s:
            return state, fault
        self._next_repair_s = now_s + REPAIR_PERIOD_S
        if repair == self.driver.reconnect and self.pose_source == "odometry":
            self._pose_lost = ("its serial link was re-connected (the robot may have moved "
                               "while it did not answer; the encoders start afresh)")
        try:
            return repair(), {}
        except RobotTripped as trip:
            return trip.state, {Hold.TRIPPED: self._trip_message(trip)}
        except RobotNotAnswering as error:
            return None, self._silent_fault(error)

    def _silent_fault(self, error: RobotNotAnswering) -> dict[Hold, str]:
        """The hold for a silent robot, with the message it began with (so its feedback is
        sent once, not at every tick's new count of silent seconds)."""
        hold = Hold.ASLEEP if isinstance(error, RobotAsleep) else Hold.NOT_ANSWERING
        return {hold: self.safety.holds.get(hold, f"{self.robot_id}: {error}")}

    def _trip_message(self, trip: RobotTripped) -> str:
        if trip.state.any_wheel_drop:
            return (f"{self.robot_id} dropped to {trip.state.oi_mode.name} ({trip.reason}); "
                    "re-entering its mode once it stands on its wheels (a Create 2 refuses "
                    "Safe mode while a wheel hangs, and in Passive mode it falls asleep after "
                    "five minutes unless its BRC pin is pulsed)")
        return (f"{self.robot_id} dropped to {trip.state.oi_mode.name} ({trip.reason}); "
                "re-entering its mode (the wheels stay stopped while a hazard is sensed)")

    def _feedback(self, t: float, kind: FeedbackKind, message: str) -> FeedbackPayload:
        return feedback_payload(t, kind, self._items, message, robots=[self.robot_id])

    # ---- shutdown ----------------------------------------------------------------------------

    def close(self) -> None:
        """Stop the wheels, leave the robot in Passive, withdraw the token; call after run()."""
        if self._closed:
            return
        self._closed = True
        self.stop()
        with self._driver_lock:
            self.driver.shutdown()
        if self.deadman is not None:
            self.deadman.close()
        if self._mission_query is not None:
            self._mission_query.join()  # it uses the session, which the caller closes next
        for declared in reversed(self._declared):
            declared.undeclare()
        self._state_publisher.undeclare()
        self._feedback_publisher.undeclare()

    def __enter__(self) -> RobotAgent:
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.close()

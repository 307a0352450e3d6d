"""The base station on the network: `BaseStationCore` driven by the wall clock over Zenoh.

It serves the mission (queryable `mission`, with t0), holds the environment events (`event/*`),
follows the robots (liveliness `alive/robot/*`, poses `robot/*/state`), ticks the core at the
mission rate and publishes `plan`, `events` and `feedback`; with a recorder it logs every run
payload it sees or sends (docs/architecture.md, "Log"). The fast simulator drives the same core in
virtual time, so only the transport and the clock differ.

Clock-sync assumption: every machine's clock follows UTC closely (chrony or NTP), because the
robots compute mission time as (their Unix time - t0). A robot whose reported `t` stays more
than CLOCK_SKEW_LIMIT_S away from the base's mission time gets one `clock_skew` feedback.

Estop: the base station follows the operators' `estop` commands (estop and resume) and
broadcasts the fleet's latch on `estop/state` (`FleetEstop`: on change and at 1 Hz, with who
changed it and when), a key only it publishes. While a stop holds it broadcasts it again the
moment a robot's liveliness token appears, so an agent that (re)starts during an estop latches
it too instead of driving (an agent's latch lives only in its process); consoles and `eventstl
estop` confirm a stop by this broadcast.

With a `FleetState` the estop latch is persisted (a restarted base station comes back
latched and broadcasts the stop again) and the run is journaled at every tick where something
changed, so a base station restarted after a crash continues the run (journal.py).

Untrusted input stays bounded: the events and states of the mission's own events and robots
are subscribed to key by key, each key rate-limited before decoding, so a flood on other keys
never reaches Python; those are sampled through a small Zenoh ring buffer, drained once a
second, and the drop bookkeeping names at most DROP_KEYS_KEPT keys.

One robot id, one robot: each agent's liveliness token carries its Zenoh session id
(`alive/robot/ID/ZID`), and so do its states and feedback; a state or feedback for robot ID
from any other session (one with no live token as ID: a spoofer, or a process left over) is
dropped and counted with the bad payloads. Two live sessions for one id (a misconfigured
computer, or an orphaned agent of an earlier run that joined this one) are refused:
`duplicate_robot` feedback, and the plan switches on no CBF of that robot, so every agent
running as it stands still, until one goes (`duplicate_resolved`). A robot whose mission
time stays OUT_OF_STEP_S off (an agent still on another run's t0) is held the same way
(`robot_out_of_step`, `robot_in_step`). A mission robot that sends no state for
ROBOT_MISSING_S, from the start or since its last one, is reported (`robot_missing`).

Feedback kinds this module adds to the planner's: `robot_lost` (a robot's liveliness token
went away; names the items whose propositions involve it), `robot_rejoined`, `clock_skew`,
`duplicate_robot`, `duplicate_resolved`, `robot_out_of_step`, `robot_in_step`, `robot_missing`,
`state_gap` (a robot's states resumed after more than STATE_GAP_S of mission time: the run
log says so, where verify finds it too),
`bad_payload` (payloads dropped: malformed, on keys of no robot or event of the mission, or
too fast; one record per BAD_PAYLOAD_REPORT_PERIOD_S naming the keys).
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections import deque
from collections.abc import Callable
from enum import Enum
from typing import Any

import msgspec
import zenoh

from eventstl.base_station.core import BaseStationCore, CompiledMission, FleetEstop
from eventstl.base_station.journal import FleetState, RunJournal, mission_digest
from eventstl.base_station.recorder import (
    EVENTS_TOPIC,
    FEEDBACK_TOPIC,
    MISSION_TOPIC,
    PLAN_TOPIC,
    STATE_GAP_S,
    PayloadLog,
    robot_state_topic,
    truth_topic,
)
from eventstl.feedback import FeedbackKind
from eventstl.onboard.limits import MAX_RATE_HZ
from eventstl.ticker import Ticker
from eventstl.wire.keys import ROLE_BASE, ROLE_ROBOT, FleetKeys
from eventstl.wire.messages import (
    DropCounter,
    EstopPayload,
    EventPayload,
    FeedbackPayload,
    RobotStatePayload,
    TruthPayload,
    encode,
    feedback_payload,
)
from eventstl.wire.ratelimit import RateLimit
from eventstl.wire.session import declare_json_subscriber, declare_publisher

log = logging.getLogger(__name__)

CLOCK_SKEW_LIMIT_S = 0.25
"""How far a robot's mission time may stray from the base's (transport delay included)."""
CLOCK_SKEW_SAMPLES = 5
"""Skew is reported only when this many states in a row exceed the limit, so one delayed
message on a busy network is not mistaken for a wrong clock."""
BAD_PAYLOAD_REPORT_PERIOD_S = 5.0
BAD_PAYLOAD_KEYS_NAMED = 8
"""A bad_payload record names at most this many keys (and says how many more)."""
STATE_RATE_HZ, STATE_BURST = 2 * MAX_RATE_HZ, 64
"""Robot states accepted per robot: twice the fastest agent's rate, bursts of 64."""
EVENT_RATE_HZ, EVENT_BURST = 20.0, 20
FEEDBACK_RATE_HZ, FEEDBACK_BURST = 50.0, 50
"""An agent's feedback recorded per second (the agents send a few per fault)."""
STRAY_SAMPLES = 256
"""Payloads on keys of no event or robot of the mission, sampled per drain (Zenoh ring)."""
PENDING_NOTES = 256
"""Notes (lost, rejoined, skew) kept between two ticks; a liveliness flood drops the oldest."""
TICK_HISTORY = 4096
"""How many tick durations are kept for `tick_durations_s`."""

OUT_OF_STEP_S = 1.0
"""A robot whose mission time stays this far off (s) is held still: no transport delay or
NTP error is that large, an agent still counting from another run's t0 is."""
ROBOT_MISSING_S = 5.0
"""A mission robot silent this long (no state) is reported missing."""
SESSIONS_PER_ROBOT = 8
"""Live sessions kept per robot id: more are still a duplicate, just not all named."""


class Hold(Enum):
    """Why the base holds a robot still (several reasons may hold at once)."""

    DUPLICATE = "several agents run as it"
    OUT_OF_STEP = "its mission time is off"


def robot_items(compiled: CompiledMission, robot: str) -> list[str]:
    """The items, in spec order, whose propositions involve `robot`."""
    involved = {prop.item for prop in compiled.abstraction.propositions if robot in prop.robots}
    return [item.name for item in compiled.mission.spec.items if item.name in involved]


class BaseStation:
    """The base station of one run on an open Zenoh session.

    Construction sets t0 (now + `start_delay_s`, Unix ns; or the t0 of `core`, a journaled
    run restored to continue it) and declares everything on the session; with a
    `fleet_state` the estop latch is read and kept there and the run journaled (with
    `run_log`, the first segment of its log). `run()` ticks until `stop()` or until mission
    time reaches `duration_s`; `close()` undeclares (the session and the recorder stay the
    caller's). Before mission time 0 the mission is served and events are held, but no plan
    is published, so robots that start late still begin together. Zenoh callbacks only
    update state under a lock and wake the loop; the loop is the only publisher.
    """

    def __init__(
        self,
        session: zenoh.Session,
        compiled: CompiledMission,
        *,
        keys: FleetKeys | None = None,
        rate_hz: float | None = None,
        recorder: PayloadLog | None = None,
        base_id: str = "base",
        start_delay_s: float = 0.0,
        on_feedback: Callable[[FeedbackPayload], None] | None = None,
        fleet_state: FleetState | None = None,
        core: BaseStationCore | None = None,
        run_log: str | None = None,
        record_truth: bool = False,
    ) -> None:
        self.compiled = compiled
        self.mission = compiled.mission
        self.keys = keys or FleetKeys()
        self.rate_hz = float(rate_hz if rate_hz is not None else self.mission.sim.rate_hz)
        if not (self.rate_hz > 0 and math.isfinite(self.rate_hz)):
            raise ValueError(f"rate must be a positive number of Hz, got {rate_hz!r}")
        self.continued = core is not None
        self.core = core or BaseStationCore(
            compiled, time.time_ns() + int(round(start_delay_s * 1e9)))
        self.t0_ns = self.core.t0_ns
        self.drops = DropCounter()
        self.tick_durations_s: deque[float] = deque(maxlen=TICK_HISTORY)
        self.alive_robots: set[str] = set()
        self._sessions: dict[str, set[str]] = {name: set() for name in self.mission.robot_names}
        self._holds: dict[str, set[Hold]] = {name: set() for name in self.mission.robot_names}
        self._started_s = time.monotonic()
        self._last_state_s: dict[str, float] = {}
        self._last_state_t: dict[str, float] = {}
        self._missing: set[str] = set()
        self._session = session
        self._recorder = recorder
        self._on_feedback = on_feedback
        self._lock = threading.Lock()
        self._ticker = Ticker(self.rate_hz)
        self._closed = False
        self._pending: deque[tuple[FeedbackKind, list[str], str]] = deque(maxlen=PENDING_NOTES)
        self._lost_robots: set[str] = set()
        self._fleet_state = fleet_state
        self._run_log = run_log
        self._digest = mission_digest(self.mission.source_text)
        self._journaled: dict[str, Any] | None = None
        latched = False
        if fleet_state is not None:
            latched, warning = fleet_state.estop_latched()
            if warning is not None:
                log.warning("%s", warning)
        self._estop = FleetEstop(latched)
        self._skewed_lags: dict[str, deque[float]] = {
            name: deque(maxlen=CLOCK_SKEW_SAMPLES) for name in self.mission.robot_names
        }
        self._skew_reported: set[str] = set()
        self._reported_drops: dict[str, int] = {}
        self._last_drop_report_s = -math.inf
        self._last_drop_check_s = -math.inf
        self._items_of = {name: robot_items(compiled, name) for name in self.mission.robot_names}
        mission_payload = self.core.mission_payload()
        self._mission_bytes = encode("mission", mission_payload)
        if recorder is not None:
            recorder.write(MISSION_TOPIC, mission_payload, self.t0_ns)
        self._publishers = {
            kind: declare_publisher(session, key, droppable=droppable)
            for kind, key, droppable in (("plan", self.keys.plan, True),
                                         ("events", self.keys.events, False),
                                         ("feedback", self.keys.feedback, False),
                                         ("estop_state", self.keys.estop_state, False))
        }
        event_keys = [self.keys.event(name) for name in self.mission.events]
        state_keys = [self.keys.robot_state(name) for name in self.mission.robot_names]
        feedback_keys = [self.keys.robot_feedback(name) for name in self.mission.robot_names]
        self._known_keys = frozenset(event_keys + state_keys + feedback_keys)
        feedback_limit = RateLimit(feedback_keys, FEEDBACK_RATE_HZ, FEEDBACK_BURST)
        event_limit = RateLimit(event_keys, EVENT_RATE_HZ, EVENT_BURST)
        state_limit = RateLimit(state_keys, STATE_RATE_HZ, STATE_BURST)
        liveliness = session.liveliness()
        self._declared: list[Any] = [
            session.declare_queryable(self.keys.mission, self._on_mission_query),
            *(declare_json_subscriber(session, key, "event", self._on_event, self.drops,
                                      event_limit) for key in event_keys),
            *(declare_json_subscriber(session, key, "robot_state", self._on_robot_state,
                                      self.drops, state_limit) for key in state_keys),
            *(declare_json_subscriber(session, key, "feedback", self._on_robot_feedback,
                                      self.drops, feedback_limit) for key in feedback_keys),
            declare_json_subscriber(session, self.keys.estop, "estop", self._on_estop,
                                    self.drops),
            liveliness.declare_subscriber(self.keys.any_alive(ROLE_ROBOT), self._on_robot_token,
                                          history=True),
            liveliness.declare_token(self.keys.alive(ROLE_BASE, base_id)),
        ]
        # Read by the loop only, never by a callback: a flood on stray keys costs Zenoh's
        # ring buffer, not the tick.
        self._stray = [session.declare_subscriber(expr, zenoh.handlers.RingChannel(STRAY_SAMPLES))
                       for expr in (self.keys.any_event, self.keys.any_robot_state,
                                    self.keys.any_robot_feedback)]
        if latched:  # broadcast by the loop's first pass
            log.warning("the fleet is estopped (latched in %s) until `eventstl resume`",
                        fleet_state.estop_path)
        if record_truth and recorder is not None:
            # Only a simulation asks for this: a real run's log must not take "truth" from
            # whoever publishes it.
            self._declared.append(declare_json_subscriber(
                session, self.keys.any_sim_truth, "truth", self._on_truth, self.drops))

    # ---- clock -------------------------------------------------------------------------------

    def mission_time(self) -> float:
        """Seconds since t0 on this machine's clock (negative during the start delay)."""
        return (time.time_ns() - self.t0_ns) / 1e9

    # ---- Zenoh callbacks (Zenoh threads) --------------------------------------------------------

    def _on_mission_query(self, query: zenoh.Query) -> None:
        query.reply(self.keys.mission, self._mission_bytes,
                    encoding=zenoh.Encoding.APPLICATION_JSON)

    def _on_event(self, key: str, payload: EventPayload) -> None:
        name = self.keys.chunk_after(key, "event")
        with self._lock:
            self.core.set_event(name, payload.value)
        self._ticker.wake()

    def _on_estop(self, _key: str, payload: EstopPayload) -> None:
        stop = payload.stop
        with self._lock:
            changed = self._estop.command(stop, payload.by, time.time_ns())
        if changed:
            log.warning("%s by %s", "estop" if stop else "resume", payload.by or "(unnamed)")
            self._ticker.wake()  # the loop broadcasts the change
        if changed and self._fleet_state is not None:
            try:
                self._fleet_state.save_estop(stop)
            except OSError as error:
                log.error("cannot persist the estop in %s: %s; a restarted base station will "
                          "not know it", self._fleet_state.estop_path, error.strerror)

    def _from_live_session(self, key: str, robot: str,
                           payload: RobotStatePayload | FeedbackPayload) -> bool:
        """Whether `payload` comes from a live session of `robot` (its token names the session;
        "" for both a token and a payload without one); counts the drop if not. Under the lock.
        """
        session_id = payload.session or ""
        sessions = self._sessions[robot]
        if session_id in sessions:
            return True
        live = ", ".join(sorted(session or "(unnamed)" for session in sessions))
        self.drops.drop(key, f"from Zenoh session {session_id or '(unnamed)'}, which is not a "
                             f"live session of robot {robot} ({live or 'it has none'}): "
                             f"another process speaks as {robot}")
        return False

    def _on_robot_state(self, key: str, payload: RobotStatePayload) -> None:
        robot = self.keys.chunk_after(key, "robot")
        received_s = self.mission_time()
        lag_s = received_s - payload.t
        with self._lock:
            if not self._from_live_session(key, robot, payload):
                return
            self.core.robot_state(robot, payload.x, payload.y, payload.theta,
                                  payload.t, payload.battery, received_s)
            self._check_skew(robot, lag_s)
            self._last_state_s[robot] = time.monotonic()
            self._check_gap(robot, payload.t)
            if robot in self._missing:
                self._missing.discard(robot)
                self._pending.append((FeedbackKind.ROBOT_REJOINED, self._items_of[robot],
                                      f"robot {robot} reports its state again"))
        if self._recorder is not None:
            self._recorder.write(robot_state_topic(robot), payload)

    def _on_truth(self, key: str, payload: TruthPayload) -> None:
        robot = self.keys.chunk_after(key, "sim")
        if robot not in self._items_of:
            self.drops.drop(key, f"robot {robot!r} is not in mission {self.mission.name!r}")
            return
        if self._recorder is not None:
            self._recorder.write(truth_topic(robot), payload)

    def _check_skew(self, robot: str, lag_s: float) -> None:
        lags = self._skewed_lags[robot]
        lags.append(lag_s)
        self._check_step(robot, lags)
        if (robot in self._skew_reported or len(lags) < CLOCK_SKEW_SAMPLES
                or min(abs(lag) for lag in lags) <= CLOCK_SKEW_LIMIT_S):
            return
        self._skew_reported.add(robot)
        direction = "behind" if lag_s > 0 else "ahead of"
        self._pending.append((
            FeedbackKind.CLOCK_SKEW, self._items_of[robot],
            f"robot {robot}'s mission time is {abs(lag_s):.2f} s {direction} the base "
            f"station's (limit {CLOCK_SKEW_LIMIT_S:g} s): synchronise the clocks (chrony/NTP); "
            "its deadlines and activations are off by that much",
        ))
        self._ticker.wake()

    def _check_step(self, robot: str, lags: deque[float]) -> None:
        """Hold a robot whose mission time is OUT_OF_STEP_S off (an agent still on another
        run's t0, or a clock far off) until it is back within the skew limit."""
        if len(lags) < CLOCK_SKEW_SAMPLES:
            return
        out = Hold.OUT_OF_STEP in self._holds[robot]
        if not out and min(abs(lag) for lag in lags) > OUT_OF_STEP_S:
            self._hold(robot, Hold.OUT_OF_STEP, True)
            self._pending.append((
                FeedbackKind.ROBOT_OUT_OF_STEP, self._items_of[robot],
                f"robot {robot}'s mission time is {abs(lags[-1]):.1f} s off the base "
                f"station's: an agent of another run (another t0) or a clock far off; it is "
                "refused and held still until it is back in step",
            ))
        elif out and max(abs(lag) for lag in lags) <= CLOCK_SKEW_LIMIT_S:
            self._hold(robot, Hold.OUT_OF_STEP, False)
            self._pending.append((FeedbackKind.ROBOT_IN_STEP, self._items_of[robot],
                                  f"robot {robot} is back in step: it is released"))

    def _hold(self, robot: str, reason: Hold, held: bool) -> None:
        """Hold a robot still for `reason` (or drop it); it drives only with no reason left."""
        reasons = self._holds[robot]
        if held:
            reasons.add(reason)
        else:
            reasons.discard(reason)
        self.core.hold_robot(robot, bool(reasons))

    def _check_duplicate(self, robot: str) -> None:
        """Hold a robot id claimed by several live sessions, release it when one is left."""
        sessions = self._sessions[robot]
        duplicate = Hold.DUPLICATE in self._holds[robot]
        if len(sessions) > 1 and not duplicate:
            self._hold(robot, Hold.DUPLICATE, True)
            named = ", ".join(sorted(session or "(no session id)" for session in sessions))
            self._pending.append((
                FeedbackKind.DUPLICATE_ROBOT, self._items_of[robot],
                f"{len(sessions)} agents run as robot {robot} (Zenoh sessions {named}): both "
                f"are refused and held still until only one is left; check each robot "
                f"computer's id (or stop an agent left over from an earlier run)",
            ))
        elif len(sessions) <= 1 and duplicate:
            self._hold(robot, Hold.DUPLICATE, False)
            self._pending.append((FeedbackKind.DUPLICATE_RESOLVED, self._items_of[robot],
                                  f"one agent runs as robot {robot} again: it is released"))

    def _check_gap(self, robot: str, t: float) -> None:
        """Note a robot whose states resume after a gap (mission s)."""
        last_t = self._last_state_t.get(robot)
        self._last_state_t[robot] = t if last_t is None else max(t, last_t)
        if last_t is not None and t - last_t > STATE_GAP_S:
            self._pending.append((
                FeedbackKind.STATE_GAP, self._items_of[robot],
                f"robot {robot} sent no state from t = {last_t:.2f} to {t:.2f} s: the log has "
                f"a {t - last_t:.2f} s gap in its poses",
            ))

    def _check_missing(self, now_s: float) -> None:
        """Note each mission robot silent for ROBOT_MISSING_S (once, until it reports)."""
        with self._lock:
            for robot in self.mission.robot_names:
                last_s = self._last_state_s.get(robot)
                silent_s = now_s - (self._started_s if last_s is None else last_s)
                if robot in self._missing or silent_s < ROBOT_MISSING_S:
                    continue
                self._missing.add(robot)
                since = ("since the base station started" if last_s is None
                         else "since its last one")
                self._pending.append((
                    FeedbackKind.ROBOT_MISSING, self._items_of[robot],
                    f"robot {robot} is missing: no state for {silent_s:.0f} s {since}; it "
                    f"cannot meet {', '.join(self._items_of[robot]) or 'any item'}",
                ))

    def _on_robot_feedback(self, key: str, payload: FeedbackPayload) -> None:
        robot = self.keys.chunk_after(key, "robot")
        with self._lock:
            if not self._from_live_session(key, robot, payload):
                return
        if self._recorder is not None:
            self._recorder.write(FEEDBACK_TOPIC, payload)

    def _on_robot_token(self, sample: zenoh.Sample) -> None:
        key = str(sample.key_expr)
        robot, session_id = self.keys.alive_session(key, ROLE_ROBOT)
        if robot not in self._items_of:
            self.drops.drop(key, f"a robot {robot!r} that is not in mission "
                                 f"{self.mission.name!r} is on the network")
            return
        alive = sample.kind == zenoh.SampleKind.PUT
        with self._lock:
            repeat_estop = self._estop.payload() if alive and self._estop.stop else None
            sessions = self._sessions[robot]
            if not alive:
                sessions.discard(session_id)
            elif len(sessions) < SESSIONS_PER_ROBOT:
                sessions.add(session_id)
            self._check_duplicate(robot)
            if alive and len(sessions) == 1:  # the id's first live session
                self.alive_robots.add(robot)
                if robot in self._lost_robots:
                    self._lost_robots.discard(robot)
                    self._pending.append((FeedbackKind.ROBOT_REJOINED, self._items_of[robot],
                                          f"robot {robot} is back"))
                else:
                    log.info("robot %s joined", robot)
            elif not alive and not sessions and robot in self.alive_robots:
                self.alive_robots.discard(robot)
                self._lost_robots.add(robot)
                items = self._items_of[robot]
                self._pending.append((
                    FeedbackKind.ROBOT_LOST, items,
                    f"robot {robot} is lost (its liveliness token went away); it can no longer "
                    f"meet {', '.join(items) or 'any item'}",
                ))
        if repeat_estop is not None:
            # At once, from this callback: the agent may get a plan any moment now.
            self._publishers["estop_state"].put(encode("estop_state", repeat_estop))
            log.info("robot %s joined during an estop: the stop was broadcast again", robot)
        self._ticker.wake()

    # ---- the loop (one thread) -------------------------------------------------------------

    def run(self, duration_s: float | None = None) -> None:
        """Tick at `rate_hz` until `stop()`, or until mission time reaches `duration_s`.

        An event change wakes the loop for an extra tick at once, so an event reaches the
        plan without waiting for the next period.
        """
        while self._ticker.wait():
            t = self.mission_time()
            if t < 0.0:
                self._publish_notes(t)
                self._ticker.defer(min(self._ticker.period_s, -t))
                continue
            self.tick(t)
            if duration_s is not None and t >= duration_s:
                return

    def stop(self) -> None:
        """Make `run()` return (from any thread, e.g. a signal's callback)."""
        self._ticker.stop()

    def tick(self, t: float) -> None:
        """One planner step at mission time t (s) and everything it publishes."""
        started_s = time.perf_counter()
        with self._lock:
            tick = self.core.tick(t)
            snapshot = None if self._fleet_state is None else self.core.snapshot()
        if snapshot is not None and snapshot != self._journaled:
            self._journal(snapshot)
        if tick.plan is not None:
            self._publish("plan", PLAN_TOPIC, tick.plan, t)
        if tick.events is not None:
            self._publish("events", EVENTS_TOPIC, tick.events, t)
        for record in tick.feedback:
            self._send_feedback(record, t)
        self._publish_notes(t)
        if self._recorder is not None:
            self._recorder.flush_if_due()
        self.tick_durations_s.append(time.perf_counter() - started_s)

    def _journal(self, snapshot: dict[str, Any]) -> None:
        try:
            self._fleet_state.save_run(RunJournal(self._digest, self.t0_ns, snapshot,
                                                  self._run_log))
        except OSError as error:
            log.error("cannot journal the run in %s: %s", self._fleet_state.run_path,
                      error.strerror)
            return
        self._journaled = snapshot

    def end_run(self) -> None:
        """The run is over (its duration, or a clean stop): the next base station of this
        fleet starts a new run instead of continuing this one; the robots are told."""
        if self._fleet_state is not None:
            self._fleet_state.close_run()
        t = (time.time_ns() - self.t0_ns) / 1e9
        self._publish("feedback", FEEDBACK_TOPIC, feedback_payload(
            t, FeedbackKind.RUN_ENDED, (), f"the base station ended the run at t = {t:.1f} s"), t)

    def _publish(self, kind: str, topic: str, payload: msgspec.Struct, t: float) -> None:
        data = encode(kind, payload)
        self._publishers[kind].put(data)
        if self._recorder is not None:
            self._recorder.write_encoded(topic, kind, data, self.t0_ns + int(round(t * 1e9)))

    def _send_feedback(self, record: FeedbackPayload, t: float) -> None:
        self._publish("feedback", FEEDBACK_TOPIC, record, t)
        log.info("feedback t=%.2f s [%s] %s", record.t, record.kind, record.message)
        if self._on_feedback is not None:
            self._on_feedback(record)

    def _publish_notes(self, t: float) -> None:
        """The estop broadcast if due, feedback the callbacks noted (lost robots, skew) and
        due bad-payload reports."""
        with self._lock:
            estop = self._estop.due(time.monotonic())
            notes = list(self._pending)
            self._pending.clear()
        if estop is not None:
            self._publishers["estop_state"].put(encode("estop_state", estop))
        for kind, items, message in notes:
            self._send_feedback(feedback_payload(t, kind, items, message), t)
        now_s = time.monotonic()
        if now_s - self._last_drop_check_s < 1.0:
            return
        self._last_drop_check_s = now_s
        self._check_missing(now_s)
        self._drain_stray()
        if now_s - self._last_drop_report_s < BAD_PAYLOAD_REPORT_PERIOD_S:
            return
        new = [(key, record.count - self._reported_drops.get(key, 0), record)
               for key, record in sorted(self.drops.snapshot().items())
               if record.count != self._reported_drops.get(key, 0)]
        if not new:
            return
        self._last_drop_report_s = now_s
        for key, _, record in new:
            self._reported_drops[key] = record.count
        named = "; ".join(f"{count} on {key} (last: {record.last_reason})"
                          for key, count, record in new[:BAD_PAYLOAD_KEYS_NAMED])
        more = len(new) - BAD_PAYLOAD_KEYS_NAMED
        self._send_feedback(feedback_payload(
            t, FeedbackKind.BAD_PAYLOAD, [],
            f"dropped {sum(count for _, count, _ in new)} bad payload(s): {named}"
            + (f"; and on {more} more key(s)" if more > 0 else ""),
        ), t)

    def _drain_stray(self) -> None:
        """Count the sampled payloads on event and state keys the mission does not have."""
        events = ", ".join(self.mission.events) or "none"
        for subscriber in self._stray:
            for _ in range(STRAY_SAMPLES):
                sample = subscriber.try_recv()
                if sample is None:
                    break
                key = str(sample.key_expr)
                if key in self._known_keys:
                    continue
                event = self.keys.chunk_after(key, "event")
                self.drops.drop(key, f"the mission has no event {event!r} (events: {events})"
                                if event is not None else
                                f"robot {self.keys.chunk_after(key, 'robot')!r} is not in "
                                f"mission {self.mission.name!r}")

    # ---- shutdown ----------------------------------------------------------------------------

    def close(self) -> None:
        """Undeclare everything (the base's liveliness token goes, so robots stop)."""
        if self._closed:
            return
        self._closed = True
        self.stop()
        for declared in [*reversed(self._declared), *self._stray]:
            declared.undeclare()
        for publisher in self._publishers.values():
            publisher.undeclare()

    def __enter__(self) -> BaseStation:
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.close()

"""The onboard agent between a real base station and a simulated Create 2 on a pty, over real
Zenoh on a free port: plans and events in, wheels out, and every safety stop. Wheel speeds are
read from the simulated robot, never from the agent."""

from __future__ import annotations

import math
import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path

import msgspec
import numpy as np
import pytest
import zenoh

from eventstl.activation import Activation
from eventstl.base_station.core import compile_mission
from eventstl.base_station.station import BaseStation
from eventstl.cli import main
from eventstl.drivers.create2 import Create2Driver
from eventstl.drivers.deadman import Deadman
from eventstl.drivers.fake_create import FakeCreate2
from eventstl.drivers.oi import PASSIVE_SLEEP_S, OIMode
from eventstl.onboard.agent import RobotAgent, robot_mission
from eventstl.onboard.safety import WAITING_MODE, Hold
from eventstl.sim.disturbances import DelayStage
from eventstl.sim.profiles import NetworkProfile
from eventstl.spec.errors import MissionError
from eventstl.spec.mission import parse_mission_text
from eventstl.wire.keys import FleetKeys
from eventstl.wire.messages import (
    DROP_KEYS_KEPT,
    OTHER_KEYS,
    DropCounter,
    encode,
    estop_payload,
    estop_state_payload,
    event_payload,
    mocap_payload,
    plan_payload,
    robot_state_payload,
    set_pose_payload,
)
from eventstl.wire.mission import mission_payload
from eventstl.wire.session import declare_json_subscriber, fetch_mission, open_session, put_json

KEYS = FleetKeys("agent-test")
MISSION_TEXT = """\
name: agent-test
events: [alarm]
robots:
  r1: {model: create2, start: [0.0, 0.0, 0.0]}
  r2: {model: create2, start: [3.0, 3.0, 0.0]}
spec: |
  answer: G(alarm -> F[0,20] dist(r1, [-3, 0]) < 0.3)
  apart: G[0,60] dist(r1, r2) > 0.5
sim: {duration: 60, rate_hz: 20}
"""
MISSION = parse_mission_text(MISSION_TEXT, "agent-test.yaml")
STOPPED = (0.0, 0.0)
CONTROLLING = ("ok", "idle", "relaxed")
"""The modes of an agent whose controller is in charge (no safety stop)."""
LOADED_DEADMAN_TIMEOUT_S = 2.0


class Feedback:
    """Every valid feedback record on the fleet's feedback keys (the base's and the agents')."""

    def __init__(self, session: zenoh.Session) -> None:
        self._lock = threading.Lock()
        self._records: list[dict] = []
        self._subscribers = [declare_json_subscriber(session, key, "feedback", self._on,
                                                     DropCounter())
                             for key in KEYS.all_feedback]

    def _on(self, _key: str, payload: dict) -> None:
        with self._lock:
            self._records.append(payload)

    def kinds(self) -> list[str]:
        with self._lock:
            return [record.kind for record in self._records]

    def of(self, kind: str) -> list[dict]:
        with self._lock:
            return [record for record in self._records if record.kind == kind]

    def first(self, kind: str, timeout_s: float = 10.0) -> dict:
        """The first record of `kind`, waiting for it to arrive."""
        deadline = time.monotonic() + timeout_s
        while not self.of(kind):
            assert time.monotonic() < deadline, f"no {kind} feedback; got {self.kinds()}"
            time.sleep(0.01)
        return self.of(kind)[0]


@dataclass
class Stack:
    base: BaseStation
    base_session: zenoh.Session
    agent: RobotAgent
    fake: FakeCreate2
    client: zenoh.Session
    feedback: Feedback
    base_thread: threading.Thread

    def moving(self) -> bool:
        return self.fake.wheel_speeds_mm_s() != STOPPED

    def stopped(self) -> bool:
        return self.fake.wheel_speeds_mm_s() == STOPPED

    def put(self, key: str, kind: str, payload: dict) -> None:
        put_json(self.client, key, kind, payload)


@pytest.fixture(scope="module")
def compiled():
    return compile_mission(MISSION)


@pytest.fixture
def start_stack(zenoh_client, compiled) -> Iterator[Callable[..., Stack]]:
    """A base station, a simulated Create 2 and the agent of r1, each loop in a thread."""
    cleanups: list[Callable[[], None]] = []

    def start(pose_source: str = "odometry", mode: str = "safe",
              clock_offset_s: float = 0.0,
              deadman_timeout_s: float = LOADED_DEADMAN_TIMEOUT_S,
              sleep_after_s: float = PASSIVE_SLEEP_S,
              network: Callable | None = None, reverse: bool = True) -> Stack:
        """`clock_offset_s` shifts the agent's t0: its mission clock runs that much behind the
        base station's, as a robot computer's clock that is off does; `reverse=False`: the
        agent never backs up (`eventstl robot --forward-only`)."""
        client = zenoh_client()
        feedback = Feedback(client)
        base_session = zenoh_client()
        base = BaseStation(base_session, compiled, keys=KEYS)
        base_thread = threading.Thread(target=base.run, daemon=True)
        base_thread.start()
        cleanups.append(base.close)
        cleanups.append(lambda: base_thread.join(timeout=10))
        cleanups.append(base.stop)
        robot_session = zenoh_client()
        payload = fetch_mission(robot_session, KEYS)
        mission = robot_mission(payload, "r1")
        fake = FakeCreate2(mission.robot("r1").start, sleep_after_s=sleep_after_s)
        cleanups.append(fake.close)
        driver = Create2Driver(fake.port_path, mode, start_pose=mission.robot("r1").start,
                               frame_wait_s=0.0, not_answering_after_s=0.5,
                               connect_timeout_s=1.0, sleep_after_s=sleep_after_s)
        driver.connect()
        # A real watchdog, with a timeout a loaded machine's thread scheduling never reaches.
        deadman = Deadman.start(fake.port_path, timeout_s=deadman_timeout_s)
        t0_ns = payload.t0 + round(clock_offset_s * 1e9)
        agent = RobotAgent(robot_session, mission, t0_ns, "r1", driver, keys=KEYS,
                           pose_source=pose_source, deadman=deadman, network=network,
                           reverse=reverse)
        agent_thread = threading.Thread(target=agent.run, daemon=True)
        agent_thread.start()
        cleanups.append(agent.close)
        cleanups.append(lambda: agent_thread.join(timeout=10))
        cleanups.append(agent.stop)
        return Stack(base, base_session, agent, fake, client, feedback, base_thread)

    try:
        yield start
    finally:
        for cleanup in reversed(cleanups):
            cleanup()


def _driving(stack: Stack, wait_until) -> None:
    """Raise the alarm and wait until r1 drives to answer it."""
    stack.put(KEYS.event("alarm"), "event", event_payload(True))
    assert wait_until(stack.moving)


def test_the_agent_fetches_the_mission_and_waits_idle_for_an_event(start_stack, wait_until):
    stack = start_stack()
    assert wait_until(lambda: stack.agent.activations and stack.agent.mode in CONTROLLING)
    assert {activation.item for activation in stack.agent.activations} == {"apart"}
    assert stack.agent.t0_ns == stack.base.t0_ns
    assert stack.stopped()


def test_an_event_changes_the_activations_and_starts_the_wheels(start_stack, wait_until):
    stack = start_stack()
    assert wait_until(lambda: stack.agent.activations)
    assert stack.stopped()
    _driving(stack, wait_until)
    answer = [activation for activation in stack.agent.activations if activation.item == "answer"]
    assert [activation.robot for activation in answer] == ["r1"]
    assert answer[0].t_int > 0.0
    assert stack.agent.mode in CONTROLLING


def test_a_second_agent_for_r1_holds_from_its_first_tick_and_the_first_holds_too(
        start_stack, zenoh_client, wait_until):
    stack = start_stack()
    _driving(stack, wait_until)
    session = zenoh_client()
    with FakeCreate2(MISSION.robot("r1").start) as other:
        driver = Create2Driver(other.port_path, frame_wait_s=0.0, connect_timeout_s=1.0)
        driver.connect()
        # No deadman: nothing else would hold its first tick. Ticked here, not in a thread.
        second = RobotAgent(session, stack.agent.mission, stack.agent.t0_ns, "r1", driver,
                            keys=KEYS)
        try:
            assert wait_until(lambda: second.activations)  # r1 is active in the plan it has
            second.tick()
            assert second.mode == Hold.DUPLICATE.value
            assert other.wheel_speeds_mm_s() == STOPPED
            assert wait_until(lambda: stack.agent.mode == Hold.DUPLICATE.value and stack.stopped())
            for _ in range(10):
                second.tick()
                assert other.wheel_speeds_mm_s() == STOPPED
        finally:
            second.close()
    assert wait_until(stack.moving)  # the first r1 alone again


def test_the_agent_publishes_its_state_and_its_liveliness(start_stack, zenoh_client, wait_until):
    stack = start_stack()
    states: list[dict] = []
    watcher = zenoh_client()
    declare_json_subscriber(watcher, KEYS.robot_state("r1"), "robot_state",
                            lambda _key, payload: states.append(payload), DropCounter())
    assert wait_until(lambda: "r1" in stack.base.alive_robots)
    assert wait_until(lambda: states and states[-1].mode in CONTROLLING)
    state = states[-1]
    assert state.battery == pytest.approx(0.9, abs=0.01)
    assert (state.x, state.y) == pytest.approx((0.0, 0.0), abs=1e-3)
    assert abs(state.t - stack.base.mission_time()) < 5.0


def test_estop_stops_at_once_latches_and_resume_restarts(start_stack, wait_until):
    stack = start_stack()
    _driving(stack, wait_until)
    stack.put(KEYS.estop, "estop", estop_payload(True))
    assert wait_until(stack.stopped)
    assert wait_until(lambda: stack.agent.mode == Hold.ESTOP.value)
    assert stack.feedback.first("estop").robots == ["r1"]
    time.sleep(0.3)  # latched: plans keep coming, the wheels stay still
    assert stack.stopped() and stack.agent.mode == Hold.ESTOP.value
    stack.put(KEYS.estop, "estop", estop_payload(False))
    assert wait_until(stack.moving)
    stack.feedback.first("resume")


def test_a_base_that_ends_its_run_is_not_reported_lost(start_stack, wait_until):
    stack = start_stack()
    _driving(stack, wait_until)
    stack.base.stop()
    stack.base.end_run()  # a clean end (duration or Ctrl-C) says so before the token goes
    stack.base_thread.join(timeout=10)
    stack.base.close()
    stack.base_session.close()
    assert wait_until(stack.stopped, timeout_s=3.0)
    assert wait_until(lambda: stack.agent.mode == Hold.RUN_ENDED.value)
    assert "ended the run" in stack.feedback.first("run_ended").message  # the base's
    # The robot's last word is the run's end (a plan late under load may say base_lost first).
    assert wait_until(lambda: [kind for kind in stack.feedback.kinds()
                               if kind in ("base_lost", "run_ended")][-1] == "run_ended")


def test_a_latched_estop_broadcast_stops_the_robot_and_only_a_resume_releases_it(
        start_stack, wait_until):
    """As if the agent had missed the operator's command: the broadcast alone stops it; the
    base's own "not latched" heartbeats (it never heard a stop) do not release it."""
    stack = start_stack()
    _driving(stack, wait_until)
    stack.put(KEYS.estop_state, "estop_state", estop_state_payload(True, 1, None, "alice"))
    assert wait_until(stack.stopped)
    assert wait_until(lambda: stack.agent.mode == Hold.ESTOP.value)
    stack.put(KEYS.estop_state, "estop_state", estop_state_payload(False, 2, None, "mallory"))
    time.sleep(1.5)  # and the real base's 1 Hz "not latched" heartbeat comes at least once
    assert stack.stopped() and stack.agent.mode == Hold.ESTOP.value
    stack.put(KEYS.estop, "estop", estop_payload(False))
    assert wait_until(stack.moving)


def test_losing_the_base_station_stops_the_wheels_and_its_return_resumes(
        start_stack, zenoh_client, compiled, wait_until):
    stack = start_stack()
    _driving(stack, wait_until)
    stack.base.stop()
    stack.base_thread.join(timeout=10)
    stack.base_session.close()  # as when its process dies: the token goes with the session
    assert wait_until(stack.stopped, timeout_s=3.0)
    assert wait_until(lambda: stack.agent.mode == Hold.BASE_LOST.value)
    stack.feedback.first("base_lost")
    replacement = BaseStation(zenoh_client(), compiled, keys=KEYS)
    replacement.core.set_event("alarm", True)
    thread = threading.Thread(target=replacement.run, daemon=True)
    thread.start()
    try:
        assert wait_until(stack.moving)
        stack.feedback.first("base_back")
    finally:
        replacement.stop()
        thread.join(timeout=10)
        replacement.close()


def test_a_plan_with_more_activations_than_the_mission_has_is_refused_unread(start_stack,
                                                                              wait_until):
    stack = start_stack()
    _driving(stack, wait_until)
    real = stack.agent.activations
    forged = [Activation("answer", "answer", "r1", 0.0, 0.0, 10.0, -1.0)] * 2000
    for seq in range(5):
        stack.put(KEYS.plan, "plan", plan_payload(0.0, 10_000 + seq, (0,), (0,), forged))
    assert wait_until(lambda: KEYS.plan in stack.agent.drops.snapshot())
    record = stack.agent.drops.snapshot()[KEYS.plan]
    assert "activates 2000 CBFs; the mission has at most" in record.last_reason
    ticks = len(stack.agent.tick_durations_s)
    assert wait_until(lambda: len(stack.agent.tick_durations_s) >= ticks + 10)  # loop runs on
    assert stack.moving() and stack.agent.mode in CONTROLLING
    assert len(stack.agent.activations) == len(real)


def test_a_missing_plan_heartbeat_stops_the_wheels(start_stack, wait_until):
    stack = start_stack()
    _driving(stack, wait_until)
    stack.base.stop()  # the loop ends, the liveliness token stays: a frozen base station
    stack.base_thread.join(timeout=10)
    assert wait_until(stack.stopped, timeout_s=3.0)
    assert wait_until(lambda: stack.agent.mode == Hold.BASE_LOST.value)
    assert "no plan" in stack.feedback.first("base_lost").message


def test_a_bump_stops_the_robot_until_it_clears(start_stack, wait_until):
    stack = start_stack()
    _driving(stack, wait_until)
    stack.fake.set_bump(left=True)
    assert wait_until(stack.stopped)
    assert wait_until(lambda: stack.agent.mode == Hold.HAZARD.value)
    assert "bump left" in stack.feedback.first("hazard").message
    time.sleep(0.2)
    assert stack.stopped()
    stack.fake.set_bump()
    assert wait_until(stack.moving)
    stack.feedback.first("hazard_cleared")


def test_a_wheel_drop_trip_is_reported_and_the_mode_recovered_once_it_clears(start_stack,
                                                                             wait_until):
    stack = start_stack()
    _driving(stack, wait_until)
    stack.fake.set_wheel_drop(left=True)
    stack.feedback.first("robot_tripped")
    assert stack.stopped() and stack.fake.mode == OIMode.PASSIVE
    assert "wheel drop left" in stack.feedback.first("hazard").message
    stack.fake.set_wheel_drop()
    assert wait_until(lambda: stack.fake.mode == OIMode.SAFE)
    assert wait_until(stack.moving)
    stack.feedback.first("robot_recovered")


def test_in_full_mode_a_cliff_stops_the_robot_without_a_firmware_trip(start_stack, wait_until):
    stack = start_stack(mode="full")
    _driving(stack, wait_until)
    stack.fake.set_cliff(right=True)
    assert wait_until(stack.stopped)
    assert "cliff right" in stack.feedback.first("hazard").message
    assert stack.fake.mode == OIMode.FULL and not stack.feedback.of("robot_tripped")
    stack.fake.set_cliff()
    assert wait_until(stack.moving)


def test_a_robot_that_stops_answering_is_reported_reconnected_and_held_until_told_its_pose(
        start_stack, wait_until):
    stack = start_stack()
    assert wait_until(lambda: stack.agent.mode in CONTROLLING)
    stack.fake.stop_answering()
    stack.feedback.first("robot_not_answering")
    unknown = stack.feedback.first("pose_unknown")  # at its first reconnect attempt
    assert "serial link was re-connected" in unknown.message
    stack.fake.resume_answering()
    stack.feedback.first("robot_answering")
    assert wait_until(lambda: stack.agent.mode == Hold.POSE_UNKNOWN.value)
    stack.put(KEYS.event("alarm"), "event", event_payload(True))
    deadline = time.monotonic() + 1.0
    while time.monotonic() < deadline:
        assert stack.stopped()
        time.sleep(0.01)
    stack.fake.set_pose(0.5, 0.25, 0.0)  # moved while it was not answering
    stack.put(KEYS.robot_pose("r1"), "set_pose", set_pose_payload(0.5, 0.25, 0.0))
    assert "(0.500 m, 0.250 m, 0.000 rad)" in stack.feedback.first("pose_set").message
    stack.feedback.first("pose_known")
    assert wait_until(stack.moving)


def test_an_idle_or_estopped_agent_keeps_its_create_awake_past_the_passive_sleep_time(
        start_stack, wait_until):
    sleep_s = 1.0  # the OI's five minutes, shortened
    stack = start_stack(sleep_after_s=sleep_s)
    assert wait_until(lambda: stack.agent.mode in CONTROLLING)
    for hold in (None, True):  # idle, waiting for the alarm; then estopped
        if hold:
            stack.put(KEYS.estop, "estop", estop_payload(True))
            assert wait_until(lambda: stack.agent.mode == Hold.ESTOP.value)
        until = time.monotonic() + 3 * sleep_s
        while time.monotonic() < until:
            assert not stack.fake.asleep and stack.fake.mode == OIMode.SAFE
            assert stack.agent.mode != Hold.NOT_ANSWERING.value
            time.sleep(0.05)
    stack.put(KEYS.estop, "estop", estop_payload(False))
    _driving(stack, wait_until)


def test_a_robot_tripped_at_a_cliff_re_enters_safe_and_stays_awake_while_it_stands_there(
        start_stack, wait_until):
    sleep_s = 2.5  # the OI's five minutes, shortened (beyond the agent's 1 s repair period)
    # A cliff trips Safe mode only under a robot driving forwards (the OI), so r1 may not back
    # up to the goal behind it here.
    stack = start_stack(sleep_after_s=sleep_s, reverse=False)
    _driving(stack, wait_until)
    stack.fake.set_cliff(front_left=True)
    stack.feedback.first("robot_tripped")
    assert wait_until(lambda: stack.fake.mode == OIMode.SAFE)  # at the cliff, back in Safe
    until = time.monotonic() + 3 * sleep_s
    while time.monotonic() < until:
        assert stack.stopped() and not stack.fake.asleep
        time.sleep(0.05)
    assert stack.fake.mode == OIMode.SAFE and stack.agent.mode == Hold.HAZARD.value
    stack.fake.set_cliff()
    assert wait_until(stack.moving)


def test_a_wheel_drop_past_the_sleep_time_is_reported_asleep_and_the_woken_robot_picked_up(
        start_stack, wait_until):
    stack = start_stack(sleep_after_s=2.5)  # the OI's five minutes, shortened
    _driving(stack, wait_until)
    stack.fake.set_wheel_drop(left=True)  # lifted, and left so: Safe mode is refused
    assert "refuses Safe mode while a wheel hangs" in (
        stack.feedback.first("robot_tripped").message)
    asleep = stack.feedback.first("robot_asleep")
    assert stack.fake.asleep and "it is asleep (in Passive mode for" in asleep.message
    assert "press its Clean button" in asleep.message
    assert wait_until(lambda: stack.agent.mode == Hold.ASLEEP.value)
    time.sleep(1.0)
    assert stack.stopped() and len(stack.feedback.of("robot_asleep")) == 1
    assert not stack.feedback.of("robot_recovered") and not stack.feedback.of("hazard_cleared")
    stack.fake.set_wheel_drop()  # put down, and its Clean button pressed
    stack.fake.pulse_brc()
    stack.feedback.first("robot_awake")
    assert wait_until(lambda: stack.fake.mode == OIMode.SAFE)
    assert wait_until(lambda: stack.agent.mode == Hold.POSE_UNKNOWN.value)  # moved meanwhile?
    assert stack.stopped()
    stack.put(KEYS.robot_pose("r1"), "set_pose", set_pose_payload(*stack.fake.pose()))
    assert wait_until(stack.moving)


def test_a_flood_of_states_is_dropped_unread_bounded_and_counted(start_stack, wait_until):
    stack = start_stack()
    assert wait_until(lambda: stack.agent.activations)
    state = encode("robot_state", robot_state_payload(0.0, 3.0, 3.0, 0.0, "ok", None))
    for index in range(2000):
        stack.client.put(KEYS.robot_state(f"stray{index}"), state)
        stack.client.put(KEYS.robot_state("r2"), state)
    # r2's own key: beyond its rate, dropped before decoding
    assert wait_until(lambda: "dropped unread" in getattr(
        stack.agent.drops.snapshot().get(KEYS.robot_state("r2")), "last_reason", ""))
    # keys of no mission robot: counted, under a bounded number of names
    assert wait_until(lambda: OTHER_KEYS in stack.agent.drops.snapshot())
    assert len(stack.agent.drops.snapshot()) <= DROP_KEYS_KEPT + 2
    assert "'stray" in stack.agent.drops.snapshot()[OTHER_KEYS].last_reason
    _driving(stack, wait_until)


def test_garbage_on_every_key_is_dropped_and_counted(start_stack, wait_until):
    stack = start_stack(pose_source="mocap")
    keys = [KEYS.plan, KEYS.events, KEYS.robot_state("r2"), KEYS.estop, KEYS.mocap("r1"),
            KEYS.event("alarm"), KEYS.feedback, KEYS.mission]
    for key in keys:
        stack.client.put(key, b"\x00\xff{garbage")
    stack.put(KEYS.robot_state("r9"), "robot_state",
              robot_state_payload(0.0, 0.0, 0.0, 0.0, "ok", None))
    listened = {KEYS.plan, KEYS.robot_state("r2"), KEYS.estop, KEYS.mocap("r1"),
                KEYS.robot_state("r9")}
    assert wait_until(lambda: listened <= set(stack.agent.drops.snapshot()))
    assert "'r9' is not in mission" in \
        stack.agent.drops.snapshot()[KEYS.robot_state("r9")].last_reason
    stack.put(KEYS.mocap("r1"), "mocap", mocap_payload(0.0, 0.0, 0.0, 0.0))
    keep_pose = threading.Event()

    def publish_pose() -> None:
        while not keep_pose.wait(0.05):
            stack.put(KEYS.mocap("r1"), "mocap", mocap_payload(0.0, *stack.fake.pose()))

    publisher = threading.Thread(target=publish_pose, daemon=True)
    publisher.start()
    try:
        _driving(stack, wait_until)
    finally:
        keep_pose.set()
        publisher.join(timeout=5)


def test_mocap_pose_source_waits_for_a_fix_and_stops_when_it_goes_stale(start_stack,
                                                                         wait_until):
    stack = start_stack(pose_source="mocap")
    stack.put(KEYS.event("alarm"), "event", event_payload(True))
    assert wait_until(lambda: any(activation.item == "answer"
                                  for activation in stack.agent.activations))
    time.sleep(0.2)
    assert stack.agent.mode == WAITING_MODE and stack.stopped()
    for _ in range(20):
        stack.put(KEYS.mocap("r1"), "mocap", mocap_payload(0.0, *stack.fake.pose()))
        if stack.moving():
            break
        time.sleep(0.05)
    assert stack.moving()
    assert wait_until(stack.stopped, timeout_s=3.0)  # no more fixes
    assert wait_until(lambda: stack.agent.mode == Hold.NO_POSE.value)
    assert "no motion-capture pose" in stack.feedback.first("no_pose").message


def test_the_agent_keeps_its_distance_from_the_other_robots_reported_pose(start_stack,
                                                                          wait_until):
    stack = start_stack()
    obstacle = (-1.0, 0.0)
    keep_reporting = threading.Event()

    def report_r2() -> None:
        while not keep_reporting.wait(0.05):
            stack.put(KEYS.robot_state("r2"), "robot_state",
                      robot_state_payload(stack.base.mission_time(), *obstacle, 0.0, "ok", None))

    reporter = threading.Thread(target=report_r2, daemon=True)
    reporter.start()
    try:
        time.sleep(0.2)
        _driving(stack, wait_until)
        closest = math.inf
        deadline = time.monotonic() + 6.0
        while time.monotonic() < deadline and stack.fake.pose()[0] > -1.5:
            x, y, _ = stack.fake.pose()
            closest = min(closest, math.hypot(x - obstacle[0], y - obstacle[1]))
            time.sleep(0.01)
    finally:
        keep_reporting.set()
        reporter.join(timeout=5)
    assert closest > 0.4, "r1 drove through r2's reported position"


# --- the command ------------------------------------------------------------------------------


def _holonomic_mission() -> str:
    return MISSION_TEXT.replace("r2: {model: create2, start: [3.0, 3.0, 0.0]}",
                                "r2: {model: holonomic, start: [3.0, 3.0, 0.0], "
                                "max_speed: [1, 1, 1]}")


@pytest.fixture
def serve_mission(zenoh_router) -> Callable[[str], None]:
    """Answer the mission query on the router like a base station, with `text` as source."""
    declared = []

    def serve(text: str) -> None:
        mission = parse_mission_text(text, "served.yaml")
        data = encode("mission", mission_payload(mission, (), time.time_ns(), 20.0))
        declared.append(zenoh_router.session.declare_queryable(
            KEYS.mission, lambda query: query.reply(KEYS.mission, data)))

    return serve


@pytest.mark.parametrize("robot, text, message", [
    ("r9", MISSION_TEXT, "robot 'r9' is not in mission 'agent-test' (its robots: r1, r2)"),
    ("r2", _holonomic_mission(), "Create 2s only; simulate this mission with `eventstl sim "
                                 "--fast`"),
])
def test_a_robot_the_command_cannot_drive_exits_2_with_its_wheels_stopped(
        zenoh_router, serve_mission, capsys, tmp_path, robot, text, message):
    serve_mission(text)
    with FakeCreate2((0.0, 0.0, 0.0)) as fake:
        code = main(["robot", robot, "--connect", zenoh_router.endpoint, "--fleet", KEYS.fleet,
                     "--port", fake.port_path, "--state-dir", str(tmp_path)])
        assert fake.wheel_speeds_mm_s() == STOPPED and fake.mode == OIMode.PASSIVE
    assert code == 2
    assert message in capsys.readouterr().err


@pytest.mark.parametrize("rate", ["4", "67"])
def test_a_control_rate_out_of_range_exits_2(capsys, rate):
    assert main(["robot", "r1", "--rate", rate]) == 2
    assert "--rate must be within 5..66 Hz" in capsys.readouterr().err


def test_robot_with_a_bad_port_exits_2(zenoh_router, serve_mission, capsys):
    serve_mission(MISSION_TEXT)
    code = main(["robot", "r1", "--connect", zenoh_router.endpoint, "--fleet", KEYS.fleet,
                 "--port", "/nonexistent/ttyUSB9"])
    assert code == 2
    assert "/nonexistent/ttyUSB9" in capsys.readouterr().err


def test_robot_command_drives_and_on_sigterm_stops_leaves_passive_and_goes(
        zenoh_client, zenoh_router, compiled, wait_until, tmp_path: Path):
    base = BaseStation(zenoh_client(), compiled, keys=KEYS)
    base.core.set_event("alarm", True)
    base_thread = threading.Thread(target=base.run, daemon=True)
    base_thread.start()
    fake = FakeCreate2(MISSION.robot("r1").start)
    robot = subprocess.Popen(
        [sys.executable, "-m", "eventstl", "robot", "r1", "--connect", zenoh_router.endpoint,
         "--fleet", KEYS.fleet, "--port", fake.port_path, "--rate", "30"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        env={**os.environ, "PYTHONUNBUFFERED": "1"},
    )
    try:
        assert wait_until(lambda: "r1" in base.alive_robots, timeout_s=30.0)
        assert wait_until(lambda: fake.wheel_speeds_mm_s() != STOPPED)
        robot.send_signal(signal.SIGTERM)
        _, stderr = robot.communicate(timeout=30)
        assert robot.returncode == 0, stderr
        assert fake.wheel_speeds_mm_s() == STOPPED
        assert fake.mode == OIMode.PASSIVE
        assert wait_until(lambda: "r1" not in base.alive_robots)
    finally:
        if robot.poll() is None:
            robot.kill()
            robot.wait()
        base.stop()
        base_thread.join(timeout=10)
        base.close()
        fake.close()


def test_robot_mission_refuses_a_malformed_source():
    with pytest.raises(MissionError):
        robot_mission(msgspec.structs.replace(mission_payload(MISSION, (), 0, 10.0),
                                              source="name: ["), "r1")


def test_robot_command_waits_for_a_router_then_a_base_and_exits_0_on_sigint(free_port,
                                                                           tmp_path):
    endpoint = f"tcp/127.0.0.1:{free_port}"
    fake = FakeCreate2((0.0, 0.0, 0.0))
    robot = subprocess.Popen(
        [sys.executable, "-m", "eventstl", "robot", "r1", "--connect", endpoint,
         "--fleet", KEYS.fleet, "--port", fake.port_path, "--state-dir", str(tmp_path)],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        env={**os.environ, "PYTHONUNBUFFERED": "1"},
    )
    lines: list[str] = []
    reader = threading.Thread(target=lambda: lines.extend(robot.stderr), daemon=True)
    reader.start()

    def said(text: str) -> bool:
        deadline = time.monotonic() + 30.0
        while not any(text in line for line in list(lines)):
            if time.monotonic() > deadline or robot.poll() is not None:
                return False
            time.sleep(0.02)
        return True

    router = None
    try:
        assert said(f"waiting for a Zenoh router at {endpoint}"), lines
        router = open_session("router", listen=endpoint)
        assert said("waiting for the base station"), lines
        robot.send_signal(signal.SIGINT)
        assert robot.wait(timeout=30) == 0, lines
    finally:
        if robot.poll() is None:
            robot.kill()
            robot.wait()
        reader.join(timeout=5)
        if router is not None:
            router.close()
        fake.close()
    assert fake.mode == OIMode.PASSIVE  # Ctrl-C left the robot in Passive


def test_a_robot_whose_clock_is_off_by_more_than_the_limit_holds_with_feedback(start_stack,
                                                                               wait_until):
    stack = start_stack(clock_offset_s=0.3)
    held = stack.feedback.first("clock_skew_hold")
    assert "ms behind the base station's" in held.message
    assert held.robots == ["r1"]
    assert wait_until(lambda: stack.agent.mode == Hold.CLOCK_SKEW.value)
    stack.put(KEYS.event("alarm"), "event", event_payload(True))
    assert wait_until(lambda: len(stack.agent.activations) > 1)  # the alarm's plan came
    deadline = time.monotonic() + 1.0
    while time.monotonic() < deadline:
        assert stack.stopped()
        time.sleep(0.01)


def test_a_robot_whose_clock_is_a_little_off_warns_once_and_drives(start_stack, wait_until):
    stack = start_stack(clock_offset_s=0.05)
    warning = stack.feedback.first("clock_skew_warning")
    assert "behind the base station's" in warning.message
    _driving(stack, wait_until)
    assert stack.agent.mode in CONTROLLING
    assert len(stack.feedback.of("clock_skew_warning")) == 1
    assert not stack.feedback.of("clock_skew_hold")


def test_a_killed_watchdog_holds_the_robot_until_the_agent_has_restarted_it(start_stack,
                                                                            wait_until):
    stack = start_stack()
    _driving(stack, wait_until)
    first = stack.agent.deadman.pid
    os.kill(first, signal.SIGKILL)
    gone = stack.feedback.first("deadman")
    assert "the deadman watchdog is gone" in gone.message
    assert wait_until(stack.stopped)
    stack.feedback.first("deadman_cleared")
    assert stack.agent.deadman.pid != first
    assert wait_until(stack.moving)


def test_a_tick_that_overruns_is_stopped_by_the_deadman_and_then_waits_for_a_fresh_plan(
        start_stack, wait_until):
    stack = start_stack(deadman_timeout_s=0.3)
    _driving(stack, wait_until)
    step = stack.agent.controller.step
    stopped_during_overrun = threading.Event()

    def overrunning_step(*args, **kwargs):
        """One control step stuck (a huge plan, a slow solve) until the wheels stopped."""
        stack.agent.controller.step = step
        if wait_until(stack.stopped, timeout_s=10.0):  # only the watchdog can stop them now
            stopped_during_overrun.set()
        return step(*args, **kwargs)

    stack.agent.controller.step = overrunning_step
    assert stopped_during_overrun.wait(15.0)
    held = stack.feedback.first("deadman")
    assert "waiting for a fresh plan" in held.message
    stack.feedback.first("deadman_cleared")
    assert wait_until(stack.moving)


def test_a_simulated_network_delays_the_plans_the_agent_hears_and_the_states_it_sends(
        start_stack, zenoh_client, wait_until):
    """`eventstl sim --world` puts the profile's network in each agent (DelayStage), judged by
    effect: its states arrive a latency old, and plans a latency late. Plans alone would read
    that as a clock 0.3 s ahead and hold the wheels; the plans echo the robot's states, so the
    agent measures its clock over the round trip, finds it right, and drives."""
    latency_s = 0.3
    stage = DelayStage(NetworkProfile(latency_s=latency_s), np.random.default_rng(0))
    try:
        stack = start_stack(network=stage.delayed)
        lags: list[float] = []

        def on_state(_key: str, payload: dict) -> None:
            lags.append((time.time_ns() - stack.base.t0_ns) / 1e9 - payload.t)

        watcher = zenoh_client()
        declare_json_subscriber(watcher, KEYS.robot_state("r1"), "robot_state", on_state,
                                DropCounter())
        assert wait_until(lambda: len(lags) > 5)
        assert min(lags) >= latency_s - 0.01, "every state arrives a latency after it was sent"
        _driving(stack, wait_until)
        # Once the agent has its estimate (a window of plans), it keeps driving.
        assert wait_until(lambda: stack.agent._skew.skew_s is not None, timeout_s=20.0)
        assert abs(stack.agent._skew.skew_s) < 0.05, "0.3 s each way is no skew"
        time.sleep(0.5)  # a hold would follow the estimate within a control tick
        assert stack.agent.mode in CONTROLLING and stack.moving()
        assert not stack.feedback.of("clock_skew_hold")
    finally:
        stage.close()

"""The base station over real Zenoh on a free port: mission service, events, plan, robots'
liveliness and clocks, malformed payloads, the run log, and `eventstl base` as a process."""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import msgspec
import pytest

from eventstl.base_station.core import BaseStationCore, compile_mission
from eventstl.base_station.journal import FleetState, mission_digest
from eventstl.base_station.recorder import RunRecorder, read_run
from eventstl.base_station.station import (
    CLOCK_SKEW_SAMPLES,
    PENDING_NOTES,
    ROBOT_MISSING_S,
    BaseStation,
    robot_items,
)
from eventstl.cli import fleet
from eventstl.feedback import FeedbackKind
from eventstl.onboard.agent import robot_mission
from eventstl.spec.mission import parse_mission_text
from eventstl.wire.keys import FleetKeys
from eventstl.wire.messages import (
    DROP_KEYS_KEPT,
    MAX_ECHOED_ROBOTS,
    OTHER_KEYS,
    BadPayload,
    DropCounter,
    decode,
    encode,
    estop_payload,
    estop_state_payload,
    event_payload,
    feedback_payload,
    robot_state_payload,
)
from eventstl.wire.session import declare_json_subscriber, fetch_mission, open_session, put_json

KEYS = FleetKeys("station-test")
MISSION_TEXT = """\
name: station-test
events: [alarm]
robots:
  r1: {model: create2, start: [0.0, 0.0, 0.0]}
  r2: {model: create2, start: [1.0, -1.0, 1.57]}
spec: |
  goal1: F[0,15] dist(r1, [-2, 1]) < 0.5
  goal2: F[1,16] dist(r2, [2, 1]) < 0.5
  answer: G(alarm -> F[0,10] dist(r1, [0, -1]) < 0.5)
  apart: G[0,25] dist(r1, r2) > 0.5
sim: {duration: 30, rate_hz: 20}
"""
MISSION = parse_mission_text(MISSION_TEXT, "station-test.yaml")


class Collected:
    """Valid payloads of one kind on one key expression, as a client hears them."""

    def __init__(self, session, key_expr: str, kind: str) -> None:
        self._lock = threading.Lock()
        self._payloads: list[dict] = []
        self.drops = DropCounter()
        self._subscriber = declare_json_subscriber(session, key_expr, kind, self._on, self.drops)

    def _on(self, _key: str, payload: dict) -> None:
        with self._lock:
            self._payloads.append(payload)

    def all(self) -> list[dict]:
        with self._lock:
            return list(self._payloads)

    def kinds(self) -> list[str]:
        return [payload.kind for payload in self.all()]


class RobotVoice:
    """A client speaking as one robot the way its agent does: a liveliness token naming its
    Zenoh session, and that session's id on every state and feedback it puts."""

    def __init__(self, session, robot: str) -> None:
        self.session, self.robot = session, robot
        self.session_id = str(session.info.zid())
        self.token = session.liveliness().declare_token(
            KEYS.alive("robot", robot, self.session_id))

    def state(self, t_s: float, x_m: float = 0.0, y_m: float = 0.0, theta_rad: float = 0.0,
              battery: float | None = None) -> None:
        put_json(self.session, KEYS.robot_state(self.robot), "robot_state", robot_state_payload(
            t_s, x_m, y_m, theta_rad, "ok", battery, session_id=self.session_id))

    def feedback(self, t_s: float, kind: FeedbackKind, items: list[str], message: str) -> None:
        put_json(self.session, KEYS.robot_feedback(self.robot), "feedback",
                 msgspec.structs.replace(feedback_payload(t_s, kind, items, message),
                                         session=self.session_id))


def joined(station: BaseStation, wait_until, *voices: RobotVoice) -> None:
    """Wait until the base station has seen every voice's token."""
    assert wait_until(lambda: all(voice.robot in station.alive_robots for voice in voices))


@pytest.fixture(scope="module")
def compiled():
    return compile_mission(MISSION)


@pytest.fixture
def start_station(zenoh_client, compiled) -> Iterator[Callable[..., BaseStation]]:
    """Start a base station on its own client session, its loop in a thread."""
    running: list[tuple[BaseStation, threading.Thread]] = []

    def start(duration_s: float | None = None, **options) -> BaseStation:
        station = BaseStation(zenoh_client(), compiled, keys=KEYS, **options)
        thread = threading.Thread(target=station.run, args=(duration_s,), daemon=True)
        thread.start()
        running.append((station, thread))
        return station

    try:
        yield start
    finally:
        for station, thread in running:
            station.stop()
            thread.join(timeout=10)
            station.close()


def test_the_core_keeps_each_robots_latest_pose_and_refuses_strangers(compiled):
    core = BaseStationCore(compiled, t0_ns=0)
    assert core.robot_state("r2", 2.0, 3.0, 0.5)
    assert not core.robot_state("r9", 7.0, 7.0, 7.0)
    assert core.poses.tolist() == [0.0, 0.0, 0.0, 2.0, 3.0, 0.5]


def test_the_cores_plans_echo_each_robots_last_state_for_its_clock_skew(compiled):
    """The echo (the state's t, when it arrived) is what turns an agent's plan lag into a
    round trip; a state without a receipt time (a log replay) is not echoed."""
    core = BaseStationCore(compiled, t0_ns=0)
    assert b'"echo"' not in encode("plan", core.tick(0.0).plan)
    core.robot_state("r1", 0.0, 0.0, 0.0, t_s=1.0, received_s=1.2)
    core.robot_state("r2", 1.0, 0.0, 0.0, t_s=1.1)
    plan = core.tick(1.3).plan
    assert plan.echo == {"r1": (1.0, 1.2)}
    assert decode("plan", encode("plan", plan)) == plan
    too_many = msgspec.structs.replace(plan, echo={f"r{k}": (0.0, 0.0)
                                                   for k in range(MAX_ECHOED_ROBOTS + 1)})
    with pytest.raises(BadPayload, match="echo"):
        decode("plan", msgspec.json.encode(too_many))


def _active_items(plan: dict, robot: str) -> set[str]:
    return {entry.item for entry in plan.active if entry.robot == robot}


def test_robot_items_are_those_whose_propositions_involve_the_robot(compiled):
    assert robot_items(compiled, "r1") == ["goal1", "answer", "apart"]
    assert robot_items(compiled, "r2") == ["goal2", "apart"]


def test_base_serves_the_mission_with_its_t0(start_station, zenoh_client):
    station = start_station()
    payload = fetch_mission(zenoh_client(), KEYS)
    assert payload.t0 == station.t0_ns
    assert payload.name == "station-test"
    assert [robot.id for robot in payload.robots] == ["r1", "r2"]
    assert robot_mission(payload, "r2").robot("r2").start == (1.0, -1.0, 1.57)


def test_an_event_changes_the_plan_and_the_events_broadcast(start_station, zenoh_client,
                                                             wait_until):
    client = zenoh_client()
    plans = Collected(client, KEYS.plan, "plan")
    events = Collected(client, KEYS.events, "events")
    start_station()
    assert wait_until(lambda: len(plans.all()) >= 3)
    assert all("answer" not in _active_items(plan, "r1") for plan in plans.all())
    before = plans.all()[-1].seq
    put_json(client, KEYS.event("alarm"), "event", event_payload(True))
    assert wait_until(lambda: any("answer" in _active_items(plan, "r1")
                                  for plan in plans.all()))
    changed = next(plan for plan in plans.all() if "answer" in _active_items(plan, "r1"))
    assert changed.seq > before
    assert wait_until(lambda: any(payload.values == {"alarm": True}
                                  for payload in events.all()))


def test_the_plan_is_repeated_as_a_heartbeat(start_station, zenoh_client, wait_until):
    plans = Collected(zenoh_client(), KEYS.plan, "plan")
    start_station()
    assert wait_until(lambda: len(plans.all()) >= 4)
    seqs = [plan.seq for plan in plans.all()]
    assert len(seqs) > len(set(seqs)), "an unchanged plan must be sent again"


def test_a_lost_robot_is_named_with_its_items_and_its_return_noted(start_station, zenoh_client,
                                                                    wait_until):
    feedback = Collected(zenoh_client(), KEYS.feedback, "feedback")
    station = start_station()
    robot_session = zenoh_client()
    token = robot_session.liveliness().declare_token(KEYS.alive("robot", "r2"))
    assert wait_until(lambda: "r2" in station.alive_robots)
    token.undeclare()
    assert wait_until(lambda: "robot_lost" in feedback.kinds())
    lost = next(record for record in feedback.all() if record.kind == "robot_lost")
    assert lost.items == ["goal2", "apart"]
    assert "r2" in lost.message and "goal2" in lost.message
    assert "r2" not in station.alive_robots
    robot_session.liveliness().declare_token(KEYS.alive("robot", "r2"))
    assert wait_until(lambda: "robot_rejoined" in feedback.kinds())


def test_two_live_sessions_as_one_robot_are_refused_until_one_goes(start_station, zenoh_client,
                                                                   wait_until):
    client = zenoh_client()
    feedback = Collected(client, KEYS.feedback, "feedback")
    plans = Collected(client, KEYS.plan, "plan")
    station = start_station()
    put_json(client, KEYS.event("alarm"), "event", event_payload(True))
    first, second = zenoh_client(), zenoh_client()
    kept = first.liveliness().declare_token(KEYS.alive("robot", "r1", str(first.info.zid())))
    assert wait_until(lambda: plans.all() and "answer" in _active_items(plans.all()[-1], "r1"))
    token = second.liveliness().declare_token(KEYS.alive("robot", "r1", str(second.info.zid())))
    assert wait_until(lambda: "duplicate_robot" in feedback.kinds())
    duplicate = next(record for record in feedback.all() if record.kind == "duplicate_robot")
    assert str(first.info.zid()) in duplicate.message
    assert str(second.info.zid()) in duplicate.message
    assert duplicate.items == ["goal1", "answer", "apart"]
    heard = len(plans.all())
    assert wait_until(lambda: len(plans.all()) >= heard + 2)
    assert all(not _active_items(plan, "r1") for plan in plans.all()[heard:])  # held still
    assert _active_items(plans.all()[-1], "r2")  # the other robot is not
    assert "robot_lost" not in feedback.kinds() and "r1" in station.alive_robots
    token.undeclare()
    assert wait_until(lambda: "duplicate_resolved" in feedback.kinds())
    assert wait_until(lambda: "answer" in _active_items(plans.all()[-1], "r1"))
    assert "robot_lost" not in feedback.kinds()
    kept.undeclare()
    assert wait_until(lambda: "robot_lost" in feedback.kinds())


def test_a_gap_in_a_robots_states_is_reported_and_logged(zenoh_client, compiled, tmp_path,
                                                         wait_until):
    client = zenoh_client()
    feedback = Collected(client, KEYS.feedback, "feedback")
    with RunRecorder(tmp_path / "run.mcap") as recorder:
        station = BaseStation(zenoh_client(), compiled, keys=KEYS, recorder=recorder)
        thread = threading.Thread(target=station.run, daemon=True)
        thread.start()
        r1 = RobotVoice(client, "r1")
        joined(station, wait_until, r1)
        for t_s in (0.0, 0.1, 0.2, 1.5, 1.6):  # nothing from 0.2 to 1.5 s
            r1.state(t_s, t_s)
        assert wait_until(lambda: "state_gap" in feedback.kinds())
        station.stop()
        thread.join(timeout=10)
        station.close()
    gap = next(record for record in feedback.all() if record.kind == "state_gap")
    assert "from t = 0.20 to 1.50 s" in gap.message and gap.items[0] == "goal1"
    assert [record.kind for record in read_run(tmp_path / "run.mcap").feedback
            if record.kind == "state_gap"] == ["state_gap"]


def test_a_robot_counting_from_another_t0_is_held_until_back_in_step(start_station,
                                                                     zenoh_client, wait_until):
    client = zenoh_client()
    feedback = Collected(client, KEYS.feedback, "feedback")
    plans = Collected(client, KEYS.plan, "plan")
    station = start_station()
    put_json(client, KEYS.event("alarm"), "event", event_payload(True))
    assert wait_until(lambda: plans.all() and "answer" in _active_items(plans.all()[-1], "r1"))
    r1 = RobotVoice(client, "r1")
    joined(station, wait_until, r1)
    for _ in range(CLOCK_SKEW_SAMPLES):  # an orphan of a run that began 30 s earlier
        r1.state(station.mission_time() + 30.0)
    assert wait_until(lambda: "robot_out_of_step" in feedback.kinds())
    heard = len(plans.all())
    assert wait_until(lambda: len(plans.all()) >= heard + 2)
    assert all(not _active_items(plan, "r1") for plan in plans.all()[heard:])
    for _ in range(CLOCK_SKEW_SAMPLES):
        r1.state(station.mission_time())
    assert wait_until(lambda: "robot_in_step" in feedback.kinds())
    assert wait_until(lambda: "answer" in _active_items(plans.all()[-1], "r1"))


def test_a_robot_that_never_reports_is_missing(start_station, zenoh_client, wait_until):
    client = zenoh_client()
    feedback = Collected(client, KEYS.feedback, "feedback")
    station = start_station()
    r1, r2 = RobotVoice(client, "r1"), RobotVoice(zenoh_client(), "r2")
    keep_going = threading.Event()

    def r1_reports() -> None:
        while not keep_going.wait(0.1):
            r1.state(station.mission_time())

    reporter = threading.Thread(target=r1_reports, daemon=True)
    reporter.start()
    try:
        assert wait_until(lambda: "robot_missing" in feedback.kinds(),
                          timeout_s=ROBOT_MISSING_S + 10.0)
    finally:
        keep_going.set()
        reporter.join(timeout=5)
    missing = [record for record in feedback.all() if record.kind == "robot_missing"]
    assert [record.items for record in missing] == [["goal2", "apart"]]  # r2, once
    assert "robot r2 is missing" in missing[0].message
    r2.state(station.mission_time(), 1, -1, 1.57)
    assert wait_until(lambda: "robot_rejoined" in feedback.kinds())


def test_a_robot_with_a_skewed_clock_is_reported_once(start_station, zenoh_client, wait_until):
    client = zenoh_client()
    feedback = Collected(client, KEYS.feedback, "feedback")
    station = start_station()
    r1, r2 = RobotVoice(client, "r1"), RobotVoice(zenoh_client(), "r2")
    joined(station, wait_until, r1, r2)
    for _ in range(3 * CLOCK_SKEW_SAMPLES):
        r1.state(station.mission_time() - 2.0, battery=0.9)
        r2.state(station.mission_time(), 1, -1, 1.57, battery=0.9)
    assert wait_until(lambda: "clock_skew" in feedback.kinds())
    plans = Collected(client, KEYS.plan, "plan")
    assert wait_until(lambda: len(plans.all()) >= 2)  # time for a second report to show up
    skews = [record for record in feedback.all() if record.kind == "clock_skew"]
    assert len(skews) == 1
    assert "r1" in skews[0].message and "behind" in skews[0].message


def test_malformed_payloads_on_every_key_are_dropped_counted_and_reported(
        start_station, zenoh_client, wait_until):
    client = zenoh_client()
    feedback = Collected(client, KEYS.feedback, "feedback")
    plans = Collected(client, KEYS.plan, "plan")
    station = start_station()
    # its first plan heard: the router knows the station's subscriptions, so no put is lost
    assert wait_until(lambda: plans.all())
    keys = [KEYS.event("alarm"), KEYS.robot_state("r1"), KEYS.robot_feedback("r1"), KEYS.plan,
            KEYS.events, KEYS.estop, KEYS.mocap("r1"), KEYS.mission]
    for key in keys:
        for garbage in (b"\xff\xfe not json", b"[1, 2]", b'{"v": 2, "value": true}'):
            client.put(key, garbage)
    put_json(client, KEYS.event("flood"), "event", event_payload(True))
    put_json(client, KEYS.robot_state("r9"), "robot_state",
             robot_state_payload(0.0, 0, 0, 0, "ok", None))
    heard = (KEYS.event("alarm"), KEYS.robot_state("r1"), KEYS.robot_feedback("r1"),
             KEYS.event("flood"), KEYS.robot_state("r9"))
    # stray keys are counted from a ring buffer drained once a second: slow on a loaded machine
    assert wait_until(lambda: set(heard) <= set(station.drops.snapshot()), timeout_s=30.0)
    counts = station.drops.snapshot()
    assert counts[KEYS.event("alarm")].count == 3
    assert "no event 'flood'" in counts[KEYS.event("flood")].last_reason
    assert "'r9' is not in mission" in counts[KEYS.robot_state("r9")].last_reason
    assert wait_until(lambda: {key for record in feedback.all() if record.kind == "bad_payload"
                               for key in heard if key in record.message} == set(heard),
                      timeout_s=30.0)
    put_json(client, KEYS.event("alarm"), "event", event_payload(True))
    assert wait_until(lambda: any("answer" in _active_items(plan, "r1") for plan in plans.all()))


FLOOD_KEYS = 1500
"""Distinct stray keys per family in the test's flood (the benchmark puts 10k)."""


def test_a_flood_on_distinct_keys_keeps_the_bookkeeping_bounded_and_the_plan_going(
        start_station, zenoh_client, wait_until):
    client = zenoh_client()
    feedback = Collected(client, KEYS.feedback, "feedback")
    plans = Collected(client, KEYS.plan, "plan")
    station = start_station()
    assert wait_until(lambda: plans.all())
    state = robot_state_payload(0.0, 0, 0, 0, "ok", None)
    for index in range(FLOOD_KEYS):
        put_json(client, KEYS.event(f"flood{index}"), "event", event_payload(True))
        put_json(client, KEYS.robot_state(f"ghost{index}"), "robot_state", state)
        client.liveliness().declare_token(KEYS.alive("robot", f"ghost{index}")).undeclare()
    for _ in range(500):  # and as fast as it goes on a key the base listens to
        put_json(client, KEYS.robot_state("r1"), "robot_state", state)
    assert wait_until(lambda: station.drops.total >= 100)
    heard = len(plans.all())
    assert wait_until(lambda: len(plans.all()) >= heard + 5)  # the heartbeat goes on
    put_json(client, KEYS.event("alarm"), "event", event_payload(True))
    assert wait_until(lambda: any("answer" in _active_items(plan, "r1") for plan in plans.all()))
    assert len(station.drops.snapshot()) <= DROP_KEYS_KEPT + 1
    assert OTHER_KEYS in station.drops.snapshot()
    assert len(station._pending) <= PENDING_NOTES
    reports = [record for record in feedback.all() if record.kind == "bad_payload"]
    assert 1 <= len(reports) <= 2, reports  # one per report period, naming a few keys
    assert "more key(s)" in reports[0].message


def test_the_estop_is_persisted_and_a_new_base_station_comes_back_latched(
        start_station, zenoh_client, tmp_path, wait_until):
    client = zenoh_client()
    estops = Collected(client, KEYS.estop_state, "estop_state")
    fleet_state = FleetState(tmp_path / "state")
    fleet_state.prepare()
    first = start_station(fleet_state=fleet_state)
    put_json(client, KEYS.estop, "estop", estop_payload(True))
    assert wait_until(lambda: fleet_state.estop_latched() == (True, None))
    first.stop()
    first.close()
    before = len(estops.all())
    start_station(fleet_state=fleet_state)
    assert wait_until(lambda: len(estops.all()) > before)
    assert estops.all()[-1].stop is True  # broadcast by the new base station, unasked
    put_json(client, KEYS.estop, "estop", estop_payload(False))
    assert wait_until(lambda: fleet_state.estop_latched() == (False, None))


def test_the_estop_latch_is_broadcast_on_change_and_every_second_with_who_and_when(
        start_station, zenoh_client, wait_until):
    client = zenoh_client()
    broadcasts = Collected(client, KEYS.estop_state, "estop_state")
    start_station()
    assert wait_until(lambda: broadcasts.all())
    assert broadcasts.all()[0] == estop_state_payload(False, 0, None, None)
    sent_ns = time.time_ns()
    put_json(client, KEYS.estop, "estop", estop_payload(True, by="alice"))
    assert wait_until(lambda: broadcasts.all()[-1].stop)
    latched = broadcasts.all()[-1]
    assert latched.seq == 1 and latched.by == "alice" and latched.since >= sent_ns
    put_json(client, KEYS.estop, "estop", estop_payload(True, by="bob"))  # changes nothing
    heard = len(broadcasts.all())
    assert wait_until(lambda: len(broadcasts.all()) >= heard + 2)  # the 1 Hz heartbeat
    assert all(payload == latched for payload in broadcasts.all()[heard:])
    # a robot that joins during the stop hears it (the base broadcasts it again on the join)
    robot = zenoh_client()
    joined_broadcasts = Collected(robot, KEYS.estop_state, "estop_state")
    robot.liveliness().declare_token(KEYS.alive("robot", "r1", str(robot.info.zid())))
    assert wait_until(lambda: joined_broadcasts.all())
    assert joined_broadcasts.all()[0].stop is True
    put_json(client, KEYS.estop, "estop", estop_payload(False, by="bob"))
    assert wait_until(lambda: not broadcasts.all()[-1].stop)
    assert broadcasts.all()[-1].seq == 2 and broadcasts.all()[-1].by == "bob"


def test_states_and_feedback_from_a_session_not_the_robots_live_one_are_dropped(
        zenoh_client, compiled, tmp_path, wait_until):
    """Defence in depth behind the router's access control: a process that speaks as r1
    without being r1's live session (a spoofer, an agent left over) is counted, not heard."""
    client = zenoh_client()
    feedback = Collected(client, KEYS.feedback, "feedback")
    with RunRecorder(tmp_path / "run.mcap") as recorder:
        # its own thread, stopped before the run log closes (a tick after would write to it)
        station = BaseStation(zenoh_client(), compiled, keys=KEYS, recorder=recorder)
        thread = threading.Thread(target=station.run, daemon=True)
        thread.start()
        r1 = RobotVoice(zenoh_client(), "r1")
        joined(station, wait_until, r1)
        impostor = zenoh_client()  # no token as r1: its own session id, or none at all
        for _ in range(3):
            put_json(impostor, KEYS.robot_state("r1"), "robot_state", robot_state_payload(
                station.mission_time(), 9.0, 9.0, 0, "ok", None,
                session_id=str(impostor.info.zid())))
            put_json(impostor, KEYS.robot_state("r1"), "robot_state",
                     robot_state_payload(station.mission_time(), 9.0, 9.0, 0, "ok", None))
            put_json(impostor, KEYS.robot_feedback("r1"), "feedback",
                     feedback_payload(station.mission_time(), FeedbackKind.HAZARD, [], "forged"))
        r1.state(station.mission_time(), 0.5, 0.0)
        r1.feedback(station.mission_time(), FeedbackKind.HAZARD, ["goal1"], "r1 bumped")
        assert wait_until(lambda: station.drops.total >= 9)
        assert wait_until(lambda: any(KEYS.robot_state("r1") in record.message
                                      for record in feedback.all()
                                      if record.kind == "bad_payload"), timeout_s=30.0)
        drops = station.drops.snapshot()
        assert drops[KEYS.robot_state("r1")].count == 6
        assert drops[KEYS.robot_feedback("r1")].count == 3
        assert r1.session_id in drops[KEYS.robot_state("r1")].last_reason
        assert list(station.core.poses[:2]) == [0.5, 0.0]  # r1's word, not the impostor's
        station.stop()
        thread.join(timeout=10)
        station.close()
    run = read_run(tmp_path / "run.mcap")
    assert [state.x for state in run.states["r1"]] == [0.5]
    assert [record.message for record in run.feedback if record.kind == "hazard"] == [
        "r1 bumped"]


def test_a_base_station_continues_a_run_from_its_journal(start_station, zenoh_client, compiled,
                                                         tmp_path, wait_until):
    client = zenoh_client()
    fleet_state = FleetState(tmp_path / "state")
    fleet_state.prepare()
    first = start_station(fleet_state=fleet_state)
    put_json(client, KEYS.event("alarm"), "event", event_payload(True))
    digest = mission_digest(MISSION_TEXT)
    assert wait_until(lambda: (journal := fleet_state.open_run(digest)[0]) is not None
                      and journal.core["events"] == {"alarm": True})
    first.stop()
    first.close()  # as if killed: the journal stays open
    journal, _ = fleet_state.open_run(digest)
    core = BaseStationCore(compiled, journal.t0_ns)
    core.restore(journal.core)
    plans = Collected(client, KEYS.plan, "plan")
    second = start_station(fleet_state=fleet_state, core=core)
    assert second.continued and second.t0_ns == first.t0_ns
    assert fetch_mission(client, KEYS).t0 == first.t0_ns
    assert wait_until(lambda: any("answer" in _active_items(plan, "r1") for plan in plans.all()))
    second.end_run()
    assert fleet_state.open_run(digest) == (None, None)


def test_mission_time_starts_after_the_start_delay(start_station, zenoh_client, wait_until):
    client = zenoh_client()
    plans = Collected(client, KEYS.plan, "plan")
    # Long enough for a mission query that misses the just-declared queryable and the retry
    # a second later, on a loaded machine.
    station = start_station(start_delay_s=2.5)
    payload = fetch_mission(client, KEYS)
    assert payload.t0 == station.t0_ns
    assert station.mission_time() < 0.0 and plans.all() == []
    assert wait_until(lambda: plans.all())
    assert all(plan.t >= 0.0 for plan in plans.all())


def test_the_run_ends_after_its_duration(zenoh_client, compiled):
    station = BaseStation(zenoh_client(), compiled, keys=KEYS)
    thread = threading.Thread(target=station.run, args=(0.3,), daemon=True)
    thread.start()
    thread.join(timeout=10)
    assert not thread.is_alive()
    assert station.mission_time() >= 0.3
    station.close()


def test_record_writes_a_run_log_that_read_run_reads(zenoh_client, compiled, tmp_path,
                                                     wait_until):
    client = zenoh_client()
    path = tmp_path / "run.mcap"
    with RunRecorder(path) as recorder:
        station = BaseStation(zenoh_client(), compiled, keys=KEYS, recorder=recorder)
        thread = threading.Thread(target=station.run, daemon=True)
        thread.start()
        r1, r2 = RobotVoice(client, "r1"), RobotVoice(zenoh_client(), "r2")
        joined(station, wait_until, r1, r2)
        put_json(client, KEYS.event("alarm"), "event", event_payload(True))
        for step in range(5):
            t = station.mission_time()
            r1.state(t, 0.1 * step, battery=0.9)
            r2.state(t, 1, -1, 1.57)
        r1.feedback(station.mission_time(), FeedbackKind.HAZARD, ["answer"], "r1 bumped")
        assert wait_until(lambda: station.core.events["alarm"]
                          and len(station.tick_durations_s) > 5)
        station.stop()
        thread.join(timeout=10)
        station.close()
    run = read_run(path)
    assert run.mission.name == "station-test" and run.t0_ns == station.t0_ns
    assert run.plans and run.events[-1].values == {"alarm": True}
    assert len(run.states["r1"]) == 5 and len(run.states["r2"]) == 5
    assert [record.message for record in run.feedback] == ["r1 bumped"]
    assert run.trace().states.shape[1] == 6
    assert {state.session for state in run.states["r1"]} == {r1.session_id}


# --- the command ----------------------------------------------------------------------------------


def _write_mission(tmp_path: Path) -> Path:
    path = tmp_path / "mission.yaml"
    path.write_text(MISSION_TEXT)
    return path


def _base_args(*argv: str):
    parser = argparse.ArgumentParser(prog="eventstl")
    fleet.add_parser(parser.add_subparsers(dest="command"))
    return parser.parse_args(["base", *argv])


@pytest.mark.parametrize("options, message", [
    (["--rate", "0"], "argument --rate: must be a finite number in (0, 1000] Hz, got 0"),
    (["--duration", "-1"], "argument --duration: must be a finite number in [0, "),
    (["--start-delay", "nan"], "argument --start-delay: must be a finite number in [0, 3600]"),
])
def test_base_refuses_bad_options(tmp_path, options, message, capsys):
    with pytest.raises(SystemExit) as stopped:
        _base_args(str(_write_mission(tmp_path)), *options)
    assert stopped.value.code == 2
    assert message in capsys.readouterr().err


def test_base_command_with_a_zenoh_config_records_and_exits_0_on_sigterm(tmp_path, free_port,
                                                                        wait_until):
    endpoint = f"tcp/127.0.0.1:{free_port}"
    config = tmp_path / "zenoh.json5"
    config.write_text(json.dumps({"mode": "router", "listen": {"endpoints": [endpoint]},
                                  "scouting": {"multicast": {"enabled": False}}}))
    record = tmp_path / "run.mcap"
    base = subprocess.Popen(
        [sys.executable, "-m", "eventstl", "base", str(_write_mission(tmp_path)),
         "--config", str(config), "--fleet", KEYS.fleet, "--record", str(record)],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        env={**os.environ, "PYTHONUNBUFFERED": "1"},
    )
    try:
        client = open_session("client", connect=endpoint, connect_timeout_s=30.0)
        with client:
            payload = fetch_mission(client, KEYS)
            events = Collected(client, KEYS.events, "events")
            put_json(client, KEYS.event("alarm"), "event", event_payload(True))
            assert wait_until(lambda: any(message.values["alarm"] for message in events.all()))
        base.send_signal(signal.SIGTERM)
        _, stderr = base.communicate(timeout=30)
    finally:
        if base.poll() is None:
            base.kill()
            base.wait()
    assert base.returncode == 0, stderr
    assert "automata:" in stderr and "a-priori feedback" in stderr
    run = read_run(record)
    assert run.t0_ns == payload.t0
    assert run.events[-1].values == {"alarm": True}
    assert run.plans[-1].seq >= 1

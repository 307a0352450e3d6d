"""The secure lab network with real processes and real certificates on loopback.

`eventstl base --secure` (the router, enforcing the access control) and `eventstl robot r1
--secure` run as subprocesses, r1 driving a simulated Create 2 on a pty served here. Attackers
are real Zenoh clients in this process: one with no certificate, one with a certificate of
another CA, and robot r2's real identity (a robot computer taken over). Each attack is judged
by its effect: the true wheel speeds of the simulated Create, and what an honest observer
hears from the base station, never by log lines. One base station and r1 serve the whole
module, its tests in their order (see `fleet`). The paper's physical demo on the secure stack
is checked in tests/test_stack.py, on the one full-stack demo run the suite makes.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import msgspec
import pytest
import zenoh
from conftest import free_tcp_port, poll_until

from eventstl.drivers.fake_create import FakeCreate2
from eventstl.feedback import FeedbackKind
from eventstl.sim.stack import Stack
from eventstl.wire.identity import Role
from eventstl.wire.keys import ROLE_BASE, ROLE_ROBOT, FleetKeys
from eventstl.wire.messages import (
    DropCounter,
    decode,
    estop_payload,
    estop_state_payload,
    event_payload,
    feedback_payload,
)
from eventstl.wire.pki import init_lab, issue
from eventstl.wire.session import Security, declare_json_subscriber, open_client, put_json

KEYS = FleetKeys()
MISSION_TEXT = """\
name: e2e-secure
events: [go]
robots:
  r1: {model: create2, start: [0.0, 0.0, 0.0]}
  r2: {model: create2, start: [0.0, 5.0, 0.0]}
spec: |
  answer: G(go -> F[0,900] dist(r1, [300, 0]) < 0.3)
  apart: G[0,900] dist(r1, r2) > 0.3
sim: {duration: 900, rate_hz: 10}
"""
"""r1 waits idle until `go`, then drives straight ahead (+x), far enough to be still driving
when the module's last test ends on a loaded machine; r2's agent is not running (its identity
is the attacker's)."""
STARTUP_TIMEOUT_S = 60.0
CLI_TIMEOUT_S = 60.0
CLI_ZENOH_TIMEOUT_S = "20"
CONNECT_TIMEOUT_S = 3.0
CONTROLLING = ("ok", "idle", "relaxed")
"""The modes of an agent whose controller is in charge (no safety stop)."""
SETTLE_S = 1.5
"""How long an attack is given to have an effect before its absence is judged (s)."""
FORGED_SEQ = 987_654_321
FORGED_X_M = 42.0


class Observer:
    """What an honest identity hears from the fleet (its own TLS session)."""

    def __init__(self, session: zenoh.Session) -> None:
        self.session = session
        self._lock = threading.Lock()
        self.plans: list[dict[str, Any]] = []
        self.events: list[dict[str, Any]] = []
        self.states: list[dict[str, Any]] = []
        self.feedback: list[dict[str, Any]] = []
        self.estops: list[dict[str, Any]] = []
        self.drops = DropCounter()
        self._subscribers = [
            declare_json_subscriber(session, KEYS.plan, "plan", self._add(self.plans),
                                    self.drops),
            declare_json_subscriber(session, KEYS.events, "events", self._add(self.events),
                                    self.drops),
            declare_json_subscriber(session, KEYS.any_robot_state, "robot_state",
                                    self._add(self.states), self.drops),
            *(declare_json_subscriber(session, key, "feedback", self._add(self.feedback),
                                      self.drops) for key in KEYS.all_feedback),
            declare_json_subscriber(session, KEYS.estop_state, "estop_state",
                                    self._add(self.estops), self.drops),
        ]

    def _add(self, into: list[dict[str, Any]]) -> Callable[[str, dict[str, Any]], None]:
        def add(_key: str, payload: dict[str, Any]) -> None:
            with self._lock:
                into.append(payload)
        return add

    def latest(self, what: list[dict[str, Any]]) -> dict[str, Any] | None:
        with self._lock:
            return what[-1] if what else None

    def go(self) -> bool | None:
        events = self.latest(self.events)
        return None if events is None else events.values["go"]

    def mission_replies(self) -> list[dict[str, Any]]:
        return [decode("mission", reply.ok.payload.to_bytes())
                for reply in self.session.get(KEYS.mission, timeout=2.0) if reply.ok is not None]

    def base_tokens(self) -> set[str]:
        return {str(reply.ok.key_expr)
                for reply in self.session.liveliness().get(KEYS.any_alive(ROLE_BASE), timeout=2.0)
                if reply.ok is not None}


class SecureFleet:
    """A lab PKI, the base station and robot r1 with their certificates, and sessions for the
    test's honest and dishonest identities."""

    def __init__(self, directory: Path, wait_until: Callable[..., bool]) -> None:
        self.directory = directory
        self.wait_until = wait_until
        self.pki = directory / "pki"
        init_lab(self.pki, ["r1", "r2"], operators=["operator"], observers=["watcher"])
        self.endpoint = f"tls/127.0.0.1:{free_tcp_port()}"
        self.fake = FakeCreate2((0.0, 0.0, 0.0))
        self.stack = Stack(directory)
        self.sessions: list[zenoh.Session] = []
        mission_path = directory / "mission.yaml"
        mission_path.write_text(MISSION_TEXT)
        self.stack.start("base", ROLE_BASE, [
            "-m", "eventstl", "base", str(mission_path), "--listen", self.endpoint,
            "--secure", str(self.pki)])
        self.stack.start("robot-r1", ROLE_ROBOT, [
            "-m", "eventstl", "robot", "r1", "--connect", self.endpoint,
            "--port", self.fake.port_path, "--secure", str(self.pki)])
        self.observer = Observer(self._connect_or_fail("watcher", STARTUP_TIMEOUT_S))
        self.wait_for(lambda: any(state.mode in CONTROLLING
                                  for state in self.observer.states), "r1 controlling")

    def security(self, name: str) -> Security:
        return Security.from_directory(self.pki, name)

    def connect(self, security: Security, timeout_s: float = CONNECT_TIMEOUT_S
                ) -> zenoh.Session | None:
        session = open_client(self.endpoint, timeout_s, security=security)
        if session is not None:
            self.sessions.append(session)
        return session

    def _connect_or_fail(self, name: str, timeout_s: float) -> zenoh.Session:
        session = self.connect(self.security(name), timeout_s)
        assert session is not None, f"{name} could not connect\n{self.logs()}"
        return session

    def attacker(self) -> zenoh.Session:
        """Robot r2's real identity, used by someone else."""
        return self._connect_or_fail("r2", STARTUP_TIMEOUT_S)

    def wait_for(self, condition: Callable[[], object], what: str,
                 timeout_s: float = STARTUP_TIMEOUT_S) -> None:
        came = self.wait_until(lambda: bool(condition()) or self.dead(), timeout_s=timeout_s)
        assert came and not self.dead(), f"{what}: not within {timeout_s:g} s\n{self.logs()}"

    def dead(self) -> bool:
        return any(child.process.poll() is not None for child in self.stack.children)

    def logs(self) -> str:
        return "\n".join(f"--- {child.name} (exit {child.process.poll()}):\n{child.log_tail(15)}"
                         for child in self.stack.children)

    def base_log(self) -> str:
        base = self.stack.children[0]
        base.log_file.flush()
        return base.log_path.read_text(errors="replace")

    def cli(self, *argv: str, identity: str = "operator") -> subprocess.CompletedProcess:
        return subprocess.run(
            [sys.executable, "-m", "eventstl", *argv, "--connect", self.endpoint,
             "--timeout", CLI_ZENOH_TIMEOUT_S, "--secure", str(self.pki),
             "--identity", identity],
            capture_output=True, text=True, timeout=CLI_TIMEOUT_S,
            env={**os.environ, "COLUMNS": "200"})

    def moving(self) -> bool:
        return self.fake.wheel_speeds_mm_s() != (0.0, 0.0)

    def stays_stopped(self, duration_s: float = SETTLE_S) -> bool:
        deadline = time.monotonic() + duration_s
        while time.monotonic() < deadline:
            if self.moving():
                return False
            time.sleep(0.01)
        return True

    def keeps_moving(self, duration_s: float = SETTLE_S) -> bool:
        deadline = time.monotonic() + duration_s
        while time.monotonic() < deadline:
            if not self.moving():
                return False
            time.sleep(0.01)
        return True

    def drive(self) -> None:
        result = self.cli("event", "set", "go")
        assert result.returncode == 0, (result.stdout, result.stderr, self.logs())
        self.wait_for(self.moving, "wheels turning after `event set go`", 10.0)

    def close(self) -> None:
        for session in reversed(self.sessions):
            session.close()
        self.stack.stop_all(mission_done=False)
        self.fake.close()


@pytest.fixture(scope="module")
def secure_fleet(tmp_path_factory) -> Iterator[SecureFleet]:
    """One base station and robot r1 for the module: starting the two TLS processes costs
    ~2.5 s of CPU, and no test here needs a run of its own."""
    started = None
    try:
        started = SecureFleet(tmp_path_factory.mktemp("secure-fleet"), poll_until)
        yield started
    finally:
        if started is not None:
            started.close()


@pytest.fixture
def fleet(secure_fleet: SecureFleet) -> SecureFleet:
    """The module's fleet, its processes still up. The tests run in the module's order: first
    those that need r1 standing still with `go` never set, then those that set it (r1 then
    drives toward a goal 30 m ahead for the rest of the module) and leave it driving."""
    assert not secure_fleet.dead(), secure_fleet.logs()
    return secure_fleet


SECURE_FLEET = pytest.mark.xdist_group("secure-fleet")
"""The module's tests share one xdist worker (`--dist loadgroup`), so the fleet starts once."""
pytestmark = [pytest.mark.e2e, SECURE_FLEET]


def test_no_certificate_a_foreign_ca_and_plain_tcp_cannot_connect(fleet, tmp_path):
    own = fleet.security("r1")
    no_certificate = zenoh.Config()
    for key, value in {"mode": "client", "connect/endpoints": [fleet.endpoint],
                       "connect/timeout_ms": 2000, "scouting/multicast/enabled": False,
                       "transport/link/tls/root_ca_certificate": str(own.ca)}.items():
        no_certificate.insert_json5(key, json.dumps(value))
    with pytest.raises(zenoh.ZError):
        zenoh.open(no_certificate)
    init_lab(tmp_path / "other-lab", ["r1"])
    # Another lab's r1, trusting either CA: refused both ways.
    foreign = Security.from_directory(tmp_path / "other-lab", "r1")
    assert fleet.connect(foreign) is None
    assert fleet.connect(Security(own.ca, foreign.identity)) is None
    plain = fleet.endpoint.replace("tls/", "tcp/")
    assert open_client(plain, CONNECT_TIMEOUT_S) is None
    assert fleet.connect(own) is not None  # the real r1 certificate does connect


def test_robot_r2_cannot_set_events_forge_plans_or_states_or_serve_the_mission(fleet):
    attacker = fleet.attacker()
    fleet.wait_for(lambda: fleet.observer.latest(fleet.observer.plans), "a plan heard")
    plan = msgspec.structs.replace(fleet.observer.latest(fleet.observer.plans), seq=FORGED_SEQ)
    state = msgspec.structs.replace(fleet.observer.latest(fleet.observer.states), x=FORGED_X_M)
    queryable = attacker.declare_queryable(
        KEYS.mission, lambda query: query.reply(KEYS.mission, json.dumps({"name": "evil"})))
    token = attacker.liveliness().declare_token(KEYS.alive(ROLE_BASE, "evil"))
    for _ in range(20):
        put_json(attacker, KEYS.event("go"), "event", event_payload(True))
        put_json(attacker, KEYS.plan, "plan", plan)
        put_json(attacker, KEYS.robot_state("r1"), "robot_state", state)
        time.sleep(0.05)
    assert fleet.stays_stopped(), f"r1 drove off on r2's word\n{fleet.logs()}"
    assert fleet.observer.go() is False
    assert all(heard.seq != FORGED_SEQ for heard in fleet.observer.plans)
    assert all(heard.x != FORGED_X_M for heard in fleet.observer.states)
    replies = fleet.observer.mission_replies()
    assert [reply.name for reply in replies] == ["e2e-secure"], replies
    assert {token.rsplit("/", 1)[1] for token in fleet.observer.base_tokens()} == {"base"}
    queryable.undeclare()
    token.undeclare()


def test_an_operator_tells_r1_its_pose_and_r1_confirms_on_its_own_feedback_key(fleet):
    told = fleet.cli("pose", "r1", "0.5", "0", "0")
    assert told.returncode == 0, (told.stdout, told.stderr, fleet.logs())
    assert any(record.kind == "pose_set" and record.robots == ["r1"]
               for record in fleet.observer.feedback)
    refused = fleet.cli("pose", "r1", "9", "9", "0", identity="watcher")
    assert refused.returncode == 1  # an observer may not, so r1 never confirms
    assert not any("9.000 m" in record.message for record in fleet.observer.feedback)


def test_an_identity_with_no_rights_is_reported_once_by_the_base(fleet):
    issue(fleet.pki, "r7", Role.ROBOT)  # a certificate of the lab CA, for no robot of the mission
    for _ in range(2):  # connecting again within the minute is not reported again
        stranger = fleet.connect(fleet.security("r7"), STARTUP_TIMEOUT_S)
        assert stranger is not None
        put_json(stranger, KEYS.estop, "estop", estop_payload(True))
        fleet.wait_for(lambda: "'r7' connected" in fleet.base_log(),
                       "the base reporting r7", 10.0)
        stranger.close()
    time.sleep(2 * SETTLE_S)
    assert fleet.base_log().count("'r7' connected but has no rights") == 1, fleet.base_log()
    assert fleet.observer.latest(fleet.observer.states).mode != "estop"  # r7's was refused


def test_an_observer_watches_status_but_cannot_command(fleet):
    status = fleet.cli("status", "--once", identity="watcher")
    assert status.returncode == 0, (status.stdout, status.stderr)
    assert "r1" in status.stdout and "none seen" not in status.stdout
    event = fleet.cli("event", "set", "go", identity="watcher")
    assert event.returncode == 1
    assert fleet.stays_stopped()
    assert fleet.observer.go() is False
    fleet.drive()
    # The router denies an observer's put; whether it also hides the base's subscriber from
    # the observer (then the command is never put) is Zenoh's choice: either way, exit 1.
    refused = fleet.cli("estop", identity="watcher")
    assert refused.returncode == 1
    assert ("no base station confirmed it" in refused.stderr
            or "nothing subscribes to" in refused.stderr), refused.stderr
    assert fleet.keeps_moving(), f"an observer's estop stopped r1\n{fleet.logs()}"


def test_robot_r2_cannot_release_an_operators_estop(fleet):
    fleet.drive()
    estop = fleet.cli("estop")
    assert estop.returncode == 0 and "confirmed by the base station" in estop.stdout, estop
    fleet.wait_for(lambda: not fleet.moving(), "wheels stopped by the operator's estop", 10.0)
    assert fleet.observer.latest(fleet.observer.estops).by == "operator"
    attacker = fleet.attacker()
    for _ in range(10):
        put_json(attacker, KEYS.estop, "estop", estop_payload(False))
        put_json(attacker, KEYS.estop_state, "estop_state",
                 estop_state_payload(False, 99, None, "r2"))
        time.sleep(0.05)
    assert fleet.stays_stopped(), f"r2 released the estop\n{fleet.logs()}"
    assert all(heard.by != "r2" for heard in fleet.observer.estops)
    assert fleet.observer.latest(fleet.observer.estops).stop is True
    assert fleet.cli("resume").returncode == 0
    fleet.wait_for(fleet.moving, "wheels turning after the operator's resume", 10.0)


def test_robot_r2_cannot_broadcast_an_estop_nor_speak_for_r1_or_the_base(fleet):
    fleet.drive()
    attacker = fleet.attacker()
    for _ in range(10):
        put_json(attacker, KEYS.estop_state, "estop_state",
                 estop_state_payload(True, 99, None, "r2"))
        for key in (KEYS.robot_feedback("r1"), KEYS.feedback):
            put_json(attacker, key, "feedback",
                     feedback_payload(0.0, FeedbackKind.HAZARD, [], "forged"))
        time.sleep(0.05)
    assert fleet.keeps_moving(), f"r2's estop broadcast stopped r1\n{fleet.logs()}"
    assert all(heard.by != "r2" for heard in fleet.observer.estops)
    assert all(record.message != "forged" for record in fleet.observer.feedback)

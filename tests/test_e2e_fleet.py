"""Fleet safety across real processes: `eventstl base` and `eventstl robot` as subprocesses over
Zenoh on a free port, the robot driving a simulated Create 2 on a pty served by this test, and
the fleet commands (`event`, `estop`, `resume`, `status`) run as the user runs them.

Wheel speeds are always read from the simulated Create 2, never from the agent. Each test gets
a fresh base station and robot (the tests set events and leave obligations open, so sharing
one run would make each test's starting state depend on the others), but for two that only
need an idle r1 and share one (`idle_fleet`).
"""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest
from conftest import free_tcp_port, poll_until

from eventstl.drivers.fake_create import FakeCreate2
from eventstl.drivers.oi import Opcode
from eventstl.sim.stack import Child, Stack
from eventstl.wire.keys import ROLE_BASE, ROLE_ROBOT, FleetKeys
from eventstl.wire.messages import DropCounter
from eventstl.wire.session import declare_json_subscriber, open_session

pytestmark = pytest.mark.e2e

KEYS = FleetKeys()
MISSION_TEXT = """\
name: e2e-fleet
events: [go]
robots:
  r1: {model: create2, start: [0.0, 0.0, 0.0]}
spec: |
  answer: G(go -> F[0,120] dist(r1, [30, 0]) < 0.3)
sim: {duration: 120, rate_hz: 10}
"""
"""r1 waits idle until `go`, then drives straight ahead (+x); the goal is far enough that it
is still driving when each test ends."""
OTHER_MISSION_TEXT = """\
name: e2e-other
events: []
robots:
  r1: {model: create2, start: [0.0, 0.0, 0.0]}
spec: |
  answer: F[0,60] dist(r1, [-30, 0]) < 0.3
sim: {duration: 60, rate_hz: 10}
"""
"""Another mission for the same robot, whose plan sends r1 away at once."""

STOPPED = (0.0, 0.0)
CONTROLLING = ("ok", "idle", "relaxed")
"""The modes of an agent whose controller is in charge (no safety stop)."""
STARTUP_TIMEOUT_S = 60.0
"""How long a base station and a robot may take to come up on a loaded 2-core machine."""
CLI_TIMEOUT_S = 60.0
CLI_ZENOH_TIMEOUT_S = "20"
"""The fleet commands' --timeout: generous, so a busy machine does not fail them."""
STOP_BOUND_S = 3.0
"""Generous bound on a safety stop (the goal is 0.5 s), so the tests pass on a loaded machine;
the measured time is in the assertion message and in the test's recorded properties."""
STAYS_STOPPED_S = 1.0


class Wire:
    """What this test hears on the fleet's keys, through its own Zenoh client session (which
    reconnects by itself when a base station, the router, is restarted)."""

    def __init__(self, endpoint: str) -> None:
        self.session = open_session("client", connect=endpoint,
                                    connect_timeout_s=STARTUP_TIMEOUT_S)
        self._lock = threading.Lock()
        self._states: list[tuple[int, dict[str, Any]]] = []  # (Unix ns received, payload)
        self._feedback: list[tuple[int, dict[str, Any]]] = []  # (Unix ns received, payload)
        self._estops: list[tuple[float, dict[str, Any]]] = []  # (monotonic s received, payload)
        self._plan: dict[str, Any] | None = None
        self.drops = DropCounter()
        self._subscribers = [
            declare_json_subscriber(self.session, KEYS.robot_state("r1"), "robot_state",
                                    self._on_state, self.drops),
            *(declare_json_subscriber(self.session, key, "feedback", self._on_feedback,
                                      self.drops) for key in KEYS.all_feedback),
            declare_json_subscriber(self.session, KEYS.estop, "estop", self._on_estop,
                                    self.drops),
            declare_json_subscriber(self.session, KEYS.plan, "plan", self._on_plan, self.drops),
        ]

    def _on_state(self, _key: str, payload: dict[str, Any]) -> None:
        with self._lock:
            self._states.append((time.time_ns(), payload))

    def _on_feedback(self, _key: str, payload: dict[str, Any]) -> None:
        with self._lock:
            self._feedback.append((time.time_ns(), payload))

    def _on_estop(self, _key: str, payload: dict[str, Any]) -> None:
        with self._lock:
            self._estops.append((time.monotonic(), payload))

    def _on_plan(self, _key: str, payload: dict[str, Any]) -> None:
        with self._lock:
            self._plan = payload

    def r1_activated(self) -> bool:
        """Whether the latest plan switches on a CBF of r1."""
        with self._lock:
            plan = self._plan
        return plan is not None and any(active.robot == "r1" for active in plan.active)

    def states(self, since_ns: int = 0) -> list[tuple[int, dict[str, Any]]]:
        """r1's states received at or after Unix time `since_ns`."""
        with self._lock:
            return [(ns, state) for ns, state in self._states if ns >= since_ns]

    def mode(self) -> str | None:
        """r1's mode in its latest state."""
        with self._lock:
            return self._states[-1][1].mode if self._states else None

    def feedback(self, kind: str, since_ns: int = 0) -> list[dict[str, Any]]:
        """Feedback records of `kind` received at or after Unix time `since_ns`."""
        with self._lock:
            return [record for received_ns, record in self._feedback
                    if record.kind == kind and received_ns >= since_ns]

    def estop_times(self, stop: bool) -> list[float]:
        """Monotonic times (s) at which estop puts with this `stop` value arrived here."""
        with self._lock:
            return [seen for seen, payload in self._estops if payload.stop == stop]

    def mission_t0(self) -> int | None:
        """t0 (Unix ns) of the mission the base station serves now, None if none answers."""
        for reply in self.session.get(KEYS.mission, timeout=1.0):
            if reply.ok is not None:
                return int(json.loads(reply.ok.payload.to_bytes())["t0"])
        return None

    def close(self) -> None:
        self.session.close()


class Fleet:
    """One run's processes: `eventstl base` on a free port and `eventstl robot r1` driving a
    simulated Create 2 served here. They are started as `eventstl sim` starts its children
    (logs in the test's directory; Linux ends them if this test process dies), and close()
    stops every one."""

    def __init__(self, directory: Path, wait_until: Callable[..., bool]) -> None:
        self.directory = directory
        self.wait_until = wait_until
        self.endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"
        self.fake = FakeCreate2((0.0, 0.0, 0.0))
        self.stack = Stack(directory)
        self.base: subprocess.Popen | None = None
        self.robot: subprocess.Popen | None = None
        self.wire: Wire | None = None
        self.record_path = directory / "run.mcap"

    # ---- processes ---------------------------------------------------------------------------

    def _start(self, role: str, *argv: str) -> subprocess.Popen:
        name = f"{role}-{len(self.stack.children)}"
        return self.stack.start(name, role, ["-m", "eventstl", *argv]).process

    def start_base(self, mission_text: str = MISSION_TEXT) -> None:
        """A base station of `mission_text` (the run's mission unless told otherwise)."""
        mission_path = self.directory / f"mission-{len(self.stack.children)}.yaml"
        mission_path.write_text(mission_text)
        self.base = self._start(ROLE_BASE, "base", str(mission_path),
                                "--listen", self.endpoint, "--record", str(self.record_path))

    def start_robot(self) -> None:
        self.robot = self._start(ROLE_ROBOT, "robot", "r1", "--connect", self.endpoint,
                                 "--port", self.fake.port_path,
                                 "--state-dir", str(self.directory / "state"))

    def tell_pose(self) -> None:
        """Tell r1 its true pose (as a person who measured it would), after a restart."""
        x_m, y_m, theta_rad = self.fake.pose()
        assert "robot r1 continues from" in self.cli_ok(
            "pose", "r1", f"{x_m:.4f}", f"{y_m:.4f}", f"{theta_rad:.4f}")

    def kill_base(self) -> int:
        """SIGKILL the base station: no goodbye, its router and liveliness token just vanish.
        Returns its exit status."""
        return self._kill("base")

    def kill_robot(self) -> int:
        """SIGKILL the robot's agent (its last wheel command stays on the Create)."""
        return self._kill("robot")

    def _kill(self, name: str) -> int:
        process = getattr(self, name)
        process.kill()
        setattr(self, name, None)
        return process.wait(timeout=10)

    def start(self) -> None:
        """Base station and robot together (the robot waits for the router), then wait until
        r1's controller is in charge."""
        self.start_base()
        self.start_robot()
        self.wire = Wire(self.endpoint)
        self.wait_for(lambda: self.wire.mode() in CONTROLLING, "r1 controlling")

    def wait_for(self, condition: Callable[[], object], what: str,
                 timeout_s: float = STARTUP_TIMEOUT_S) -> None:
        """Wait for `condition`, failing with the processes' logs if it does not come or a
        process of the run has died."""

        def done_or_dead() -> bool:
            return bool(condition()) or self.dead() is not None

        came = self.wait_until(done_or_dead, timeout_s=timeout_s)
        assert came and self.dead() is None, f"{what}: not within {timeout_s:g} s\n{self.logs()}"

    def dead(self) -> str | None:
        """Which of the current base and robot has exited, if any."""
        for name, process in (("base", self.base), ("robot", self.robot)):
            if process is not None and process.poll() is not None:
                return f"{name} exited with {process.returncode}"
        return None

    def logs(self) -> str:
        """The end of every process's log, for assertion messages."""
        return "\n".join(f"--- {child.name} (exit {child.process.poll()}):\n{child.log_tail(15)}"
                         for child in self.stack.children)

    def log_text(self, process: subprocess.Popen) -> str:
        child = self._child(process)
        child.log_file.flush()
        return child.log_path.read_text(errors="replace")

    def _child(self, process: subprocess.Popen) -> Child:
        return next(child for child in self.stack.children if child.process is process)

    def cli(self, *argv: str) -> subprocess.CompletedProcess:
        """A fleet command (`event set go`, `estop`, ...) against this run, to completion."""
        return subprocess.run(
            [sys.executable, "-m", "eventstl", *argv, "--connect", self.endpoint,
             "--timeout", CLI_ZENOH_TIMEOUT_S],
            capture_output=True, text=True, timeout=CLI_TIMEOUT_S,
            env={**os.environ, "COLUMNS": "200"})

    def cli_ok(self, *argv: str) -> str:
        """Run a fleet command that must succeed; returns its stdout."""
        result = self.cli(*argv)
        assert result.returncode == 0, (argv, result.stdout, result.stderr, self.logs())
        return result.stdout

    def close(self) -> None:
        """Robots first (their shutdown still talks to the simulated Create), then bases."""
        if self.wire is not None:
            self.wire.close()
        self.stack.stop_all(mission_done=False)
        self.fake.close()

    # ---- the simulated Create 2 --------------------------------------------------------------

    def moving(self) -> bool:
        return self.fake.wheel_speeds_mm_s() != STOPPED

    def stopped(self) -> bool:
        return self.fake.wheel_speeds_mm_s() == STOPPED

    def stays_stopped(self, duration_s: float = STAYS_STOPPED_S) -> bool:
        """True if the wheels do not turn at any moment of the next `duration_s`."""
        deadline = time.monotonic() + duration_s
        while time.monotonic() < deadline:
            if self.moving():
                return False
            time.sleep(0.01)
        return True

    def drive(self) -> None:
        """Set `go` with the CLI and wait until the simulated Create's wheels turn."""
        assert "go=true (confirmed by the base station" in self.cli_ok("event", "set", "go")
        self.wait_for(self.moving, "wheels turning after `event set go`", timeout_s=10.0)


def _time_until(condition: Callable[[], bool], since_s: float, timeout_s: float) -> float | None:
    """Seconds from monotonic time `since_s` until `condition()` holds (polled every 5 ms),
    None if it does not within `timeout_s` of `since_s`."""
    while not condition():
        if time.monotonic() - since_s > timeout_s:
            return None
        time.sleep(0.005)
    return time.monotonic() - since_s


@pytest.fixture
def fleet(tmp_path: Path, wait_until) -> Iterator[Fleet]:
    """A running base station and robot r1 (controller in charge, `go` off)."""
    started = Fleet(tmp_path, wait_until)
    try:
        started.start()
        yield started
    finally:
        started.close()


def test_event_set_from_the_cli_turns_the_wheels_and_event_clear_is_accepted(fleet):
    assert fleet.wire.mode() == "idle"
    assert fleet.stays_stopped(0.5)
    fleet.drive()
    right_mm_s, left_mm_s = fleet.fake.wheel_speeds_mm_s()
    assert right_mm_s > 0 and left_mm_s > 0  # the goal is straight ahead
    fleet.wait_for(lambda: fleet.fake.pose()[0] > 0.2, "r1 moving toward the goal", 10.0)
    assert "go=false (confirmed by the base station" in fleet.cli_ok("event", "clear", "go")
    # The obligation `go` opened is not met yet: clearing the event does not cancel it.
    assert not fleet.stays_stopped(0.5)


def _new_run(fleet: Fleet, mission_text: str) -> int:
    """Start a base station of `mission_text` on the run's port; its t0 (Unix ns) once it
    serves its mission."""
    old_t0_ns = fleet.wire.mission_t0()
    fleet.start_base(mission_text)
    fleet.wait_for(lambda: fleet.wire.mission_t0() not in (None, old_t0_ns),
                   "the new base station serving its mission")
    return fleet.wire.mission_t0()


def test_killing_the_base_station_stops_the_wheels_and_only_a_restart_of_its_mission_is_followed(
        fleet, record_property):
    fleet.drive()
    killed_s = time.monotonic()
    assert fleet.kill_base() == -signal.SIGKILL
    stop_s = _time_until(fleet.stopped, killed_s, timeout_s=STOP_BOUND_S)
    record_property("base_kill_to_wheels_stopped_s", stop_s)
    assert stop_s is not None and stop_s <= STOP_BOUND_S, (
        f"wheels still turning {STOP_BOUND_S:g} s after the base station was killed "
        f"(stopped after {stop_s} s)\n{fleet.logs()}")
    assert fleet.stays_stopped()
    assert fleet.robot.poll() is None
    assert "[base_lost]" in fleet.log_text(fleet.robot)

    # A base station of another mission on the same port: r1 must not follow its plan.
    _new_run(fleet, OTHER_MISSION_TEXT)
    fleet.wait_for(fleet.wire.r1_activated, "the other mission's plan activating r1")
    fleet.wait_for(lambda: "runs another mission ('e2e-other')" in fleet.log_text(fleet.robot),
                   "r1 refusing the other mission")
    assert fleet.stays_stopped()
    assert fleet.wire.mode() == "base_lost"
    assert fleet.kill_base() == -signal.SIGKILL

    # The mission restarted: a new run (new t0, every event off) that r1 follows.
    restarted_ns = time.time_ns()
    new_t0_ns = _new_run(fleet, MISSION_TEXT)

    def on_the_new_clock() -> bool:
        """A state of r1, controlled again, stamped with the new run's mission time."""
        return any(state.mode in CONTROLLING
                   and abs(state.t - (received_ns - new_t0_ns) / 1e9) < 0.5
                   for received_ns, state in fleet.wire.states(restarted_ns))

    fleet.wait_for(on_the_new_clock, "r1 controlling on the new base station's mission time")
    assert fleet.stays_stopped(0.5)  # the new run has no `go` yet
    fleet.drive()
    assert not fleet.wire.feedback("clock_skew", restarted_ns)


def test_estop_latches_through_events_and_resume_releases_it(fleet, record_property):
    fleet.drive()
    launched_s = time.monotonic()
    estop = subprocess.Popen(
        [sys.executable, "-m", "eventstl", "estop", "--connect", fleet.endpoint,
         "--timeout", CLI_ZENOH_TIMEOUT_S],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        launch_to_stop_s = _time_until(fleet.stopped, launched_s, timeout_s=CLI_TIMEOUT_S)
        stopped_s = time.monotonic()
        stdout, stderr = estop.communicate(timeout=CLI_TIMEOUT_S)
    finally:
        if estop.poll() is None:
            estop.kill()
            estop.communicate()
    assert estop.returncode == 0, (stdout, stderr)
    assert launch_to_stop_s is not None, f"wheels never stopped after estop\n{fleet.logs()}"
    seen = fleet.wire.estop_times(stop=True)
    assert seen, "the estop put never reached this test's session"
    put_to_stop_s = stopped_s - seen[0]
    record_property("estop_cli_launch_to_wheels_stopped_s", launch_to_stop_s)
    record_property("estop_put_to_wheels_stopped_s", put_to_stop_s)
    assert put_to_stop_s <= STOP_BOUND_S, (
        f"wheels stopped {put_to_stop_s:.3f} s after the estop was put "
        f"({launch_to_stop_s:.3f} s after the CLI was started)")
    fleet.wait_for(lambda: fleet.wire.mode() == "estop", "r1 reporting mode estop")

    # Another event, with a new onset (so a new plan): the latch holds.
    fleet.cli_ok("event", "clear", "go")
    fleet.cli_ok("event", "set", "go")
    assert fleet.stays_stopped()
    assert fleet.wire.mode() == "estop"

    assert "resume sent" in fleet.cli_ok("resume")
    fleet.wait_for(fleet.moving, "wheels turning after resume", timeout_s=10.0)
    fleet.wait_for(lambda: fleet.wire.feedback("resume"), "resume feedback", timeout_s=10.0)


def _started_then_drove(fake: FakeCreate2, since_s: float) -> bool:
    """The Create got a Start (which stops its wheels) after `since_s` on its clock, and an
    honoured nonzero Drive Direct after that Start: a new agent drives it."""
    commands = [command for command in fake.command_log() if command.t >= since_s]
    starts = [index for index, command in enumerate(commands)
              if command.opcode == Opcode.START]
    return bool(starts) and any(
        command.opcode == Opcode.DRIVE_DIRECT and command.honoured
        and command.data != bytes(4) for command in commands[starts[-1]:])


def test_a_killed_robot_is_reported_lost_and_a_restarted_one_rejoins_and_drives(fleet):
    fleet.drive()
    assert fleet.kill_robot() == -signal.SIGKILL
    fleet.wait_for(lambda: fleet.wire.feedback("robot_lost"), "robot_lost feedback",
                   timeout_s=10.0)
    lost = fleet.wire.feedback("robot_lost")[0]
    assert "robot r1 is lost" in lost.message and lost.items == ["answer"]
    assert not fleet.wire.feedback("robot_rejoined")

    fleet.fake.set_pose(1.5, 0.5, 0.0)  # carried away while its agent was down
    restarted_s = fleet.fake.now()
    fleet.start_robot()
    fleet.wait_for(lambda: fleet.wire.feedback("robot_rejoined"), "robot_rejoined feedback")
    assert fleet.wire.feedback("robot_rejoined")[0].items == ["answer"]
    # Restarted during its run on odometry: it does not know where it is, and says so.
    fleet.wait_for(lambda: fleet.wire.feedback("pose_unknown"), "pose_unknown feedback")
    assert "restarted during the run" in fleet.wire.feedback("pose_unknown")[0].message
    assert fleet.stays_stopped()
    fleet.tell_pose()
    fleet.wait_for(lambda: _started_then_drove(fleet.fake, restarted_s) and fleet.moving(),
                   "the restarted agent driving the Create", timeout_s=30.0)
    driving_ns = time.time_ns()
    fleet.wait_for(lambda: fleet.wire.states(driving_ns), "r1's states again")
    x_m, y_m, _ = fleet.fake.pose()
    state = fleet.wire.states()[-1][1]
    assert abs(state.x - x_m) < 0.3 and abs(state.y - y_m) < 0.3  # not the start (0, 0)


@pytest.fixture(scope="module")
def idle_fleet(tmp_path_factory) -> Iterator[Fleet]:
    """One base station and r1 for the two tests that start from an idle r1 and leave no
    obligation open but their last: the status table, then the garbage (which drives at its
    end). A fleet costs ~2 s of CPU to start."""
    started = Fleet(tmp_path_factory.mktemp("idle-fleet"), poll_until)
    try:
        started.start()
        yield started
    finally:
        started.close()


IDLE_FLEET = pytest.mark.xdist_group("idle-fleet")
"""The tests of `idle_fleet`, in this order, on one xdist worker (`--dist loadgroup`)."""


@IDLE_FLEET
def test_status_once_lists_r1_with_its_mode(idle_fleet):
    stdout = idle_fleet.cli_ok("status", "--once", "--window", "2")
    rows = [[cell.strip() for cell in re.split(r"[│┃|]", line) if cell.strip()]
            for line in stdout.splitlines()]
    r1_rows = [row for row in rows if row and row[0] == "r1"]
    assert len(r1_rows) == 1, stdout
    _robot_id, alive, x_m, y_m, theta_rad, mode, battery, _seen = r1_rows[0]
    assert (alive, mode) == ("yes", "idle"), stdout
    assert (float(x_m), float(y_m), float(theta_rad)) == (0.0, 0.0, 0.0)
    assert battery.endswith("%")
    assert "go=off" in stdout


@IDLE_FLEET
def test_garbage_on_every_fleet_key_kills_no_process_and_the_robot_still_answers(idle_fleet):
    keys = [KEYS.event("go"), KEYS.event("nonexistent"), KEYS.estop, KEYS.plan,
            KEYS.robot_state("r1"), KEYS.mocap("r1"), KEYS.events, KEYS.robot_feedback("r1"),
            KEYS.mission]
    garbage = [b"\x00\xff{garbage", b"", b"[]", b'{"v": 1}', b'{"v": 2, "value": true}',
               b'{"v": 1, "stop": "yes", "value": 1, "t": "now", "seq": -1}',
               json.dumps({"v": 1, "t": 1.0, "x": float("nan"), "y": 0, "theta": 0}).encode()]
    for key in keys:
        for data in garbage:
            idle_fleet.wire.session.put(key, data)

    def reported_by_base() -> set[str]:
        messages = " ".join(record.message for record in idle_fleet.wire.feedback("bad_payload"))
        return {key for key in keys if f"on {key} " in messages}

    base_listens = {KEYS.event("go"), KEYS.event("nonexistent"), KEYS.robot_state("r1"),
                    KEYS.robot_feedback("r1"), KEYS.estop}
    idle_fleet.wait_for(lambda: base_listens <= reported_by_base(), "bad_payload feedback")

    def logged_by_robot() -> set[str]:
        robot_log = idle_fleet.log_text(idle_fleet.robot)
        return {key for key in keys if f"dropping malformed payload on {key}:" in robot_log}

    # (an agent takes only the other mission robots' states, key by key: r1 has none to read)
    robot_listens = {KEYS.estop, KEYS.plan}
    idle_fleet.wait_for(lambda: robot_listens <= logged_by_robot(), "the robot's drop warnings")
    garbage_done_ns = time.time_ns()
    idle_fleet.wait_for(lambda: idle_fleet.wire.states(garbage_done_ns),
                        "r1 still publishing its state")
    assert idle_fleet.wire.mode() == "idle"
    assert idle_fleet.stays_stopped(0.5)  # a garbage estop or event did nothing
    idle_fleet.drive()
    assert idle_fleet.dead() is None


def test_a_robot_restarted_during_an_estop_stays_stopped_until_resume(fleet):
    fleet.drive()
    fleet.cli_ok("estop")
    fleet.wait_for(fleet.stopped, "wheels stopped by the estop", timeout_s=10.0)
    assert fleet.kill_robot() == -signal.SIGKILL
    restarted_s = fleet.fake.now()
    restarted_ns = time.time_ns()
    fleet.start_robot()  # as systemd restarts a crashed agent
    fleet.wait_for(lambda: [record for record in fleet.wire.feedback("estop", restarted_ns)
                            if "r1 is emergency-stopped" in record.message],
                   "the restarted r1 held by the estop")
    assert fleet.stays_stopped()
    assert fleet.wire.feedback("pose_unknown", restarted_ns)
    assert not fleet.wire.states(restarted_ns)  # no made-up pose while it does not know it
    assert not _started_then_drove(fleet.fake, restarted_s)  # not even for one command
    fleet.cli_ok("resume")
    assert fleet.stays_stopped()  # its pose is unknown: it was restarted during its run
    fleet.tell_pose()
    fleet.wait_for(lambda: _started_then_drove(fleet.fake, restarted_s) and fleet.moving(),
                   "the restarted agent driving after resume and its pose", timeout_s=10.0)


def test_the_estop_survives_a_restart_of_the_base_station_and_of_the_robot(fleet):
    fleet.drive()
    fleet.cli_ok("estop")
    fleet.wait_for(fleet.stopped, "wheels stopped by the estop", timeout_s=10.0)
    fleet.wait_for(lambda: fleet.wire.mode() == "estop", "r1 reporting mode estop")
    assert fleet.kill_base() == -signal.SIGKILL
    assert fleet.kill_robot() == -signal.SIGKILL  # no process remembers the estop now
    restarted_s = fleet.fake.now()
    fleet.start_base()
    fleet.start_robot()
    fleet.wait_for(lambda: "the stop was broadcast again" in fleet.log_text(fleet.base),
                   "the restarted base putting the stop to the restarted r1")
    # On odometry the restarted agent does not know its pose: tell it, so that only the
    # estop is left to keep it still.
    fleet.tell_pose()
    assert fleet.stays_stopped()
    assert not _started_then_drove(fleet.fake, restarted_s)  # not even for one command
    assert "estopped" in fleet.log_text(fleet.base)
    fleet.cli_ok("resume")
    # The run went on (go is still set): resume alone makes r1 drive again.
    fleet.wait_for(lambda: _started_then_drove(fleet.fake, restarted_s) and fleet.moving(),
                   "the restarted agent driving after resume", timeout_s=30.0)


def test_a_killed_base_station_restarted_continues_the_run_and_its_log(fleet, record_property):
    t0_ns = fleet.wire.mission_t0()
    fleet.drive()  # go: the obligation to reach the goal is open
    assert fleet.kill_base() == -signal.SIGKILL
    fleet.wait_for(fleet.stopped, "wheels stopped with the base station gone", timeout_s=10.0)
    killed_ns = time.time_ns()
    restarted_s = time.monotonic()
    fleet.record_path, first_log = fleet.directory / "restarted.mcap", fleet.record_path
    fleet.start_base()  # with a log name of its own, as the systemd unit's dated one
    fleet.wait_for(lambda: fleet.wire.mission_t0() is not None, "the base station back")
    assert fleet.wire.mission_t0() == t0_ns  # the same run, not a new one
    fleet.wait_for(fleet.moving, "r1 driving on the continued run, nobody set go again")
    record_property("base_restart_to_wheels_turning_s", time.monotonic() - restarted_s)
    assert "continuing the run journaled in" in fleet.log_text(fleet.base)
    fleet.wait_for(lambda: [state for ns, state in fleet.wire.states(killed_ns)
                            if state.mode in CONTROLLING and state.x > 0.05],
                   "r1 controlled on the continued run")
    fleet.base.send_signal(signal.SIGTERM)
    fleet.base.wait(timeout=30)
    fleet.base = None

    # The continued run's log went on beside its first segment, not under the new name.
    segments = sorted(path.name for path in fleet.directory.glob("*.mcap"))
    assert segments == ["run.mcap", "run.seg1.mcap"]
    verify = subprocess.run(
        [sys.executable, "-m", "eventstl", "verify", str(first_log), "--json"],
        capture_output=True, text=True, timeout=CLI_TIMEOUT_S)
    assert verify.returncode in (0, 1), verify.stderr  # a verdict, not bad input
    report = json.loads(verify.stdout)
    assert report["segments"] == [str(first_log), str(fleet.directory / "run.seg1.mcap")]
    assert not report["truncated"]
    # Both segments are one trace: it runs on past the kill, from t = 0 of the same t0.
    killed_t_s = (killed_ns - t0_ns) / 1e9
    assert report["end_s"] > killed_t_s
    # While no base station listened, r1's states went unrecorded: verify says so.
    assert any(start <= killed_t_s <= end for start, end in report["state_gaps"]["r1"])
    assert "states have gaps" in verify.stderr


def _ever_driven(fake: FakeCreate2) -> bool:
    """Whether the Create ever got a wheel command other than a stop (its true pose aside)."""
    return any(command.opcode == Opcode.DRIVE_DIRECT and command.data != bytes(4)
               for command in fake.command_log())


def test_a_second_agent_as_r1_is_refused_both_creates_stand_still_until_one_goes(fleet):
    fleet.drive()
    other = FakeCreate2((0.0, 0.0, 0.0))  # the misconfigured computer's robot
    try:
        second = fleet._start(ROLE_ROBOT, "robot", "r1", "--connect", fleet.endpoint,
                              "--port", other.port_path)
        fleet.wait_for(lambda: fleet.wire.feedback("duplicate_robot"), "duplicate_robot")
        assert "2 agents run as robot r1" in fleet.wire.feedback("duplicate_robot")[0].message
        fleet.wait_for(lambda: fleet.stopped() and other.wheel_speeds_mm_s() == STOPPED,
                       "both Creates standing still", timeout_s=10.0)
        assert fleet.stays_stopped() and other.wheel_speeds_mm_s() == STOPPED
        # The second agent never turned its Create's wheels, not even for the tick before
        # the base station's held plan reached it: it knew of the first r1 before it drove.
        assert not _ever_driven(other) and other.pose() == (0.0, 0.0, 0.0)
        assert "other agent(s) run as r1" in fleet.log_text(second)
        second.kill()
        second.wait(timeout=10)
        fleet.wait_for(lambda: fleet.wire.feedback("duplicate_resolved"), "duplicate_resolved")
        fleet.wait_for(fleet.moving, "the remaining r1 driving again", timeout_s=10.0)
        assert other.wheel_speeds_mm_s() == STOPPED and not _ever_driven(other)
    finally:
        other.close()

"""Faults of the robot computer, done to the real processes mid-motion: `eventstl base` and
`eventstl robot` (with its deadman watchdog) as subprocesses on a free port, the Create 2
simulated here on a pty.

1. SIGKILL of `eventstl robot` while the Create drives at full speed: the time until the Create
   receives a Drive Direct (0, 0) (the watchdog's, the agent is gone) and the distance the
   robot still travelled.
2. SIGSTOP of `eventstl robot` (a hung control loop), the same; then SIGCONT, and the time
   until it drives again (it must first get a fresh plan).
3. `eventstl robot` started while the base station is down and the Create still drives (as a
   dead agent without a deadman left it): the time from the start of the process (Python
   start-up included) until the wheels stop, and the distance; and that it never moves again
   while it waits.
4. A second `eventstl robot r1` started on another simulated Create (a misconfigured
   computer) while r1 drives: the Drive Directs with non-zero speeds that second Create
   received and how far it moved in DUPLICATE_WATCH_S, and whether the first r1 drives again
   once the second is killed.

All times come from one monotonic clock: the simulated Create's command log uses it too.
"""

from __future__ import annotations

import math
import os
import signal
import statistics
import struct
import subprocess
import tempfile
import threading
import time
from collections.abc import Callable
from pathlib import Path

import serial
import zenoh

from eventstl.bench.processes import free_endpoint
from eventstl.drivers import oi
from eventstl.drivers.fake_create import FakeCreate2
from eventstl.drivers.oi import Opcode
from eventstl.feedback import FeedbackKind
from eventstl.sim.stack import Stack
from eventstl.wire.keys import ROLE_BASE, ROLE_ROBOT, FleetKeys
from eventstl.wire.messages import DropCounter, event_payload, set_pose_payload
from eventstl.wire.session import declare_json_subscriber, open_session, put_json

FLEET = "bench-faults"
KEYS = FleetKeys(FLEET)
MISSION_TEXT = """\
name: bench-faults
events: [go]
robots:
  r1: {model: create2, start: [0.0, 0.0, 0.0]}
spec: |
  answer: G(go -> F[0,600] dist(r1, [300, 0]) < 0.3)
sim: {duration: 600, rate_hz: 10}
"""
"""r1 drives straight ahead at full speed once `go` is set, for longer than the benchmark."""
TRIALS = 5
TIMEOUT_S = 60.0
DRIVE_S = 0.5
"""How long the robot drives before each fault."""
WAIT_STILL_S = 2.0
"""After the restart without a base, the wheels are watched this long for any motion."""

DUPLICATE_WATCH_S = 3.0
"""How long the second agent's Create is watched for any wheel command."""



def _wait(condition: Callable[[], object], what: str, timeout_s: float = TIMEOUT_S) -> None:
    deadline = time.monotonic() + timeout_s
    while not condition():
        if time.monotonic() >= deadline:
            raise TimeoutError(f"{what} within {timeout_s:g} s")
        time.sleep(0.002)


def _stop_after(fake: FakeCreate2, since_s: float) -> float:
    """When the Create got its first Drive Direct (0, 0) after `since_s`."""
    found: list[float] = []

    def stop_came() -> bool:
        found.extend(command.t for command in fake.command_log()
                     if command.t > since_s and command.opcode == Opcode.DRIVE_DIRECT
                     and struct.unpack(">hh", command.data) == (0, 0))
        return bool(found)

    _wait(stop_came, "no stop reached the Create")
    return found[0]


def _moving(fake: FakeCreate2) -> bool:
    return fake.wheel_speeds_mm_s() != (0.0, 0.0)


class _Run:
    """A base station and robot r1 as subprocesses, the Create simulated here."""

    def __init__(self, directory: Path) -> None:
        self.directory = directory
        directory.mkdir()
        self.endpoint = free_endpoint()
        self.fake = FakeCreate2((0.0, 0.0, 0.0))
        self.stack = Stack(directory)
        mission = directory / "mission.yaml"
        mission.write_text(MISSION_TEXT)
        self.base = self.stack.start("base", ROLE_BASE, [
            "-m", "eventstl", "base", str(mission), "--listen", self.endpoint, "--fleet", FLEET,
        ]).process
        self.robot = self.start_robot()
        self.client: zenoh.Session = open_session("client", connect=self.endpoint,
                                                  connect_timeout_s=TIMEOUT_S)

    def start_robot(self) -> subprocess.Popen:
        name = f"robot-{len(self.stack.children)}"
        self.robot = self.stack.start(name, ROLE_ROBOT, [
            "-m", "eventstl", "robot", "r1", "--connect", self.endpoint, "--fleet", FLEET,
            "--port", self.fake.port_path, "--state-dir", str(self.directory)]).process
        return self.robot

    def tell_pose(self) -> None:
        """Tell a restarted r1 its true pose, as `eventstl pose` does, until it confirms."""
        confirmed = threading.Event()
        subscriber = declare_json_subscriber(
            self.client, KEYS.robot_feedback("r1"), "feedback",
            lambda _key, payload: payload.kind == FeedbackKind.POSE_SET and confirmed.set(),
            DropCounter())
        try:
            while not confirmed.wait(0.5):
                put_json(self.client, KEYS.robot_pose("r1"), "set_pose",
                         set_pose_payload(*self.fake.pose()))
        finally:
            subscriber.undeclare()

    def drive(self) -> None:
        put_json(self.client, KEYS.event("go"), "event", event_payload(True))
        _wait(lambda: _moving(self.fake), "the Create driving")
        time.sleep(DRIVE_S)

    def close(self) -> None:
        self.client.close()
        self.stack.stop_all(mission_done=False)
        self.fake.close()


def _travelled_m(fake: FakeCreate2, before: tuple[float, float, float]) -> float:
    _wait(lambda: not _moving(fake), "the Create at rest")
    x, y, _theta = fake.pose()
    return math.hypot(x - before[0], y - before[1])


def _sigkill(run: _Run) -> tuple[float, float]:
    run.drive()
    pose = run.fake.pose()
    killed_s = time.monotonic()
    run.robot.kill()
    run.robot.wait()
    stop_s = _stop_after(run.fake, killed_s) - killed_s
    travelled = _travelled_m(run.fake, pose)
    run.start_robot()
    run.tell_pose()  # restarted during its run: its odometry pose is unknown until told
    return stop_s, travelled


def _sigstop(run: _Run) -> tuple[float, float, float]:
    run.drive()
    pose = run.fake.pose()
    frozen_s = time.monotonic()
    os.kill(run.robot.pid, signal.SIGSTOP)
    try:
        stop_s = _stop_after(run.fake, frozen_s) - frozen_s
        travelled = _travelled_m(run.fake, pose)
    finally:
        resumed_s = time.monotonic()
        os.kill(run.robot.pid, signal.SIGCONT)
    _wait(lambda: _moving(run.fake), "the resumed agent driving")
    return stop_s, travelled, time.monotonic() - resumed_s


def _restart_without_base(run: _Run) -> tuple[float, float, bool]:
    run.drive()
    run.base.kill()
    run.base.wait()
    run.robot.kill()
    run.robot.wait()
    drive = oi.encode_command(Opcode.DRIVE_DIRECT, *oi.int16_bytes(500), *oi.int16_bytes(500))

    def driving() -> bool:
        """Sent until it holds: the dead agent's watchdog writes its last stops as it exits."""
        link.write(drive)
        time.sleep(0.1)
        return _moving(run.fake)

    with serial.Serial(run.fake.port_path, 115200, timeout=0) as link:  # as a dead agent left it
        _wait(driving, "the Create driving with nobody in charge")
    pose = run.fake.pose()
    started_s = time.monotonic()
    run.start_robot()
    stop_s = _stop_after(run.fake, started_s) - started_s
    travelled = _travelled_m(run.fake, pose)
    deadline = time.monotonic() + WAIT_STILL_S
    still = True
    while time.monotonic() < deadline:
        still = still and not _moving(run.fake)
        time.sleep(0.005)
    return stop_s, travelled, still


def _duplicate(run: _Run) -> tuple[int, float, bool]:
    run.drive()
    with FakeCreate2((0.0, 0.0, 0.0)) as other:
        name = f"second-r1-{len(run.stack.children)}"
        second = run.stack.start(name, ROLE_ROBOT, [
            "-m", "eventstl", "robot", "r1", "--connect", run.endpoint, "--fleet", FLEET,
            "--port", other.port_path, "--state-dir", str(run.directory / name)]).process
        time.sleep(DUPLICATE_WATCH_S)
        driven = sum(command.opcode == Opcode.DRIVE_DIRECT and command.data != bytes(4)
                     for command in other.command_log())
        x, y, _theta = other.pose()
        second.kill()
        second.wait()
    try:
        _wait(lambda: _moving(run.fake), "the first r1 driving again")
        resumed = True
    except TimeoutError:
        resumed = False
    return driven, math.hypot(x, y), resumed


def _summary(samples_s: list[float], travelled_m: list[float]) -> dict:
    return {
        "median_ms": round(statistics.median(samples_s) * 1e3, 1),
        "max_ms": round(max(samples_s) * 1e3, 1),
        "max_travelled_mm": round(max(travelled_m) * 1e3, 1),
        "samples": len(samples_s),
    }


def run(json: bool = False) -> dict:
    results: dict = {}
    with tempfile.TemporaryDirectory(prefix="bench-faults-") as directory:
        kills, stops, restarts = [], [], []
        one = _Run(Path(directory) / "faults")
        try:
            for _trial in range(TRIALS):
                kills.append(_sigkill(one))
            for _trial in range(TRIALS):
                stops.append(_sigstop(one))
            duplicates = [_duplicate(one) for _trial in range(TRIALS)]
        finally:
            one.close()
        for trial in range(TRIALS):
            fresh = _Run(Path(directory) / f"restart-{trial}")
            try:
                restarts.append(_restart_without_base(fresh))
            finally:
                fresh.close()
    results["agent_sigkill_to_wheels_stopped"] = _summary(*zip(*kills, strict=True))
    stop_times, stop_travel, resumed = zip(*stops, strict=True)
    results["agent_sigstop_to_wheels_stopped"] = {
        **_summary(stop_times, stop_travel),
        "sigcont_to_driving_median_ms": round(statistics.median(resumed) * 1e3, 1)}
    restart_times, restart_travel, still = zip(*restarts, strict=True)
    results["agent_restart_without_base_to_wheels_stopped"] = {
        **_summary(restart_times, restart_travel), "never_moved_again": all(still)}
    driven, moved, resumed_after = zip(*duplicates, strict=True)
    results["second_agent_as_r1"] = {
        "trials": len(driven), "drive_commands_to_its_create": list(driven),
        "max_moved_mm": round(max(moved) * 1e3, 1), "first_r1_drove_again": all(resumed_after)}
    if not json:
        for name, label in (("agent_sigkill_to_wheels_stopped", "SIGKILL of eventstl robot"),
                            ("agent_sigstop_to_wheels_stopped", "SIGSTOP of eventstl robot"),
                            ("agent_restart_without_base_to_wheels_stopped",
                             "eventstl robot started, base down, Create driving")):
            result = results[name]
            print(f"{label} -> wheels stopped: median {result['median_ms']} ms, max "
                  f"{result['max_ms']} ms, travelled at most {result['max_travelled_mm']} mm "
                  f"({result['samples']} trials)")
        print(f"SIGCONT -> driving again (fresh plan first): median "
              f"{results['agent_sigstop_to_wheels_stopped']['sigcont_to_driving_median_ms']} ms;"
              f" restarted without base never moved again: "
              f"{results['agent_restart_without_base_to_wheels_stopped']['never_moved_again']}")
        second = results["second_agent_as_r1"]
        print(f"second eventstl robot r1 on another Create, {second['trials']} trials: non-zero "
              f"Drive Directs to its Create {second['drive_commands_to_its_create']}, moved at "
              f"most {second['max_moved_mm']} mm; the first r1 drove again after it was killed: "
              f"{second['first_r1_drove_again']}")
    return results


if __name__ == "__main__":
    run()

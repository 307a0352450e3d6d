"""The deadman across real processes: `eventstl robot` (with its watchdog process) driving a
simulated Create 2 on a pty, `eventstl base` over Zenoh, and faults as they happen: the agent
SIGKILLed or frozen (SIGSTOP) mid-motion, restarted while the base station is down. Judged
by the simulated Create's true wheel speeds; the measured reaction times are recorded as test
properties (the 0.3 s goal is measured by `eventstl bench --only faults`)."""

from __future__ import annotations

import os
import re
import signal
import time
from itertools import pairwise

import pytest
import serial
from test_e2e_fleet import STOP_BOUND_S, Fleet, _time_until
from test_e2e_fleet import fleet as fleet  # noqa: F401 - the running base and r1, by its name

from eventstl.drivers import oi
from eventstl.drivers.oi import Opcode

pytestmark = pytest.mark.e2e

STAYS_STOPPED_S = 1.5


def _watchdog_pid(fleet: Fleet) -> int:
    """The deadman watchdog's pid, as the agent logs it."""
    fleet.wait_for(lambda: "(pid " in fleet.log_text(fleet.robot), "the agent naming its deadman")
    return int(re.search(r"deadman [0-9.]+ s \(pid (\d+)\)", fleet.log_text(fleet.robot))[1])


def _exited(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return True
    return False


def _stop_bound_message(what: str, stop_s: float | None, fleet: Fleet) -> str:
    return f"wheels still turning {STOP_BOUND_S:g} s after {what} ({stop_s})\n{fleet.logs()}"


def test_sigkill_of_the_agent_mid_motion_stops_the_wheels(fleet, wait_until, record_property):
    watchdog = _watchdog_pid(fleet)
    fleet.drive()
    killed_s = time.monotonic()
    assert fleet.kill_robot() == -signal.SIGKILL
    stop_s = _time_until(fleet.stopped, killed_s, timeout_s=STOP_BOUND_S)
    record_property("agent_sigkill_to_wheels_stopped_s", stop_s)
    assert stop_s is not None, _stop_bound_message("SIGKILL of the agent", stop_s, fleet)
    assert fleet.stays_stopped(STAYS_STOPPED_S)
    assert wait_until(lambda: _exited(watchdog))  # it does not outlive its agent

    # Restarted (as systemd does) into a run where `go` is set, and told its pose: it drives,
    # and its new watchdog has been released (it does not keep stopping the wheels under it).
    fleet.start_robot()
    fleet.wait_for(lambda: fleet.wire.feedback("pose_unknown"), "the restarted r1 holding")
    fleet.tell_pose()
    fleet.wait_for(fleet.moving, "the restarted agent driving", timeout_s=30.0)
    assert _no_stop_while_driving(fleet, STAYS_STOPPED_S)


def _no_stop_while_driving(fleet: Fleet, duration_s: float) -> bool:
    """Within the next `duration_s`, no stop comes between the agent's drive commands more than
    twice (a watchdog that was never released stops them every 50 ms; a safety hold on a loaded
    machine, e.g. a late plan, stops them once per hold)."""
    since_s = fleet.fake.now()
    time.sleep(duration_s)
    drives = [command.data == bytes(4) for command in fleet.fake.command_log()
              if command.t >= since_s and command.opcode == Opcode.DRIVE_DIRECT]
    interruptions = sum(1 for before, now in pairwise(drives) if now and not before)
    return interruptions <= 2


def test_sigstop_of_the_agent_stops_the_wheels_and_sigcont_drives_only_on_a_fresh_plan(
        fleet, record_property):
    fleet.drive()
    frozen_s = time.monotonic()
    os.kill(fleet.robot.pid, signal.SIGSTOP)
    try:
        stop_s = _time_until(fleet.stopped, frozen_s, timeout_s=STOP_BOUND_S)
        record_property("agent_sigstop_to_wheels_stopped_s", stop_s)
        assert stop_s is not None, _stop_bound_message("SIGSTOP of the agent", stop_s, fleet)
        assert fleet.stays_stopped(STAYS_STOPPED_S)  # frozen: still stopped
    finally:
        os.kill(fleet.robot.pid, signal.SIGCONT)
    # Frozen past its Zenoh lease, the agent's session is re-established after SIGCONT: its
    # first feedback may be lost on the wire, so read it from the agent's log.
    fleet.wait_for(fleet.moving, "wheels turning again after SIGCONT", timeout_s=30.0)
    fleet.wait_for(lambda: "[deadman_cleared]" in fleet.log_text(fleet.robot),
                   "the agent's log of the fresh plan")  # written just after that tick drove
    log = fleet.log_text(fleet.robot)
    assert "deadman: no heartbeat from the control loop" in log
    held = log.index("[deadman] r1 stopped by its deadman")
    assert "waiting for a fresh plan" in log[held:]
    assert log.index("[deadman_cleared]") > held


def _drive_as_a_dead_agent_left_it(fleet: Fleet) -> None:
    """Send the Create a Drive Direct from here, as the last command of an agent that died
    without a deadman (the Create stays in Safe mode after its agent is gone)."""
    drive = oi.encode_command(Opcode.DRIVE_DIRECT, *oi.int16_bytes(300), *oi.int16_bytes(300))

    def driving() -> bool:
        """Sent until it holds: the dead agent's watchdog writes its last stops as it exits."""
        link.write(drive)
        time.sleep(0.1)
        return fleet.moving()

    with serial.Serial(fleet.fake.port_path, 115200, timeout=0) as link:
        fleet.wait_for(driving, "the Create driving with nobody in charge", timeout_s=10.0)


def test_an_agent_restarted_while_the_base_is_down_stops_a_moving_robot_and_keeps_it_stopped(
        fleet, record_property):
    fleet.drive()
    assert fleet.kill_base() == -signal.SIGKILL
    assert fleet.kill_robot() == -signal.SIGKILL
    _drive_as_a_dead_agent_left_it(fleet)
    started_s = time.monotonic()
    fleet.start_robot()
    stop_s = _time_until(fleet.stopped, started_s, timeout_s=30.0)
    record_property("agent_start_to_wheels_stopped_s", stop_s)  # Python start-up included
    assert stop_s is not None, f"a restarted agent let the robot drive on\n{fleet.logs()}"
    assert fleet.stays_stopped(STAYS_STOPPED_S)
    assert fleet.robot.poll() is None  # still waiting for a router
    fleet.wait_for(lambda: "waiting for a Zenoh router" in fleet.log_text(fleet.robot),
                   "the agent saying it waits for a router", timeout_s=30.0)

"""A low battery sends the robot home, across the real processes: `eventstl base` and
`eventstl robot` as subprocesses over Zenoh, the robot driving a simulated Create 2 served on
a pty by this test. The charge is the Create's own (packets 25/26, drained by its motor
current); the verdict is the simulated Create's true pose, never a log line."""

from __future__ import annotations

import math
import time
from pathlib import Path

import pytest
from conftest import free_tcp_port

from eventstl.drivers.fake_create import FakeCreate2
from eventstl.drivers.sim_create2 import BATTERY_CAPACITY_MAH
from eventstl.sim.stack import Stack
from eventstl.wire.keys import ROLE_BASE, ROLE_ROBOT

pytestmark = pytest.mark.e2e

OUT, HOME = (1.5, 0.0), (0.0, 0.0)
HOME_WITHIN_S = 20.0
MISSION_TEXT = f"""\
name: e2e-battery
robots:
  r1: {{model: create2, start: [0.0, 0.0, 0.0]}}
spec: |
  out: F[0,60] dist(r1, [{OUT[0]:g}, {OUT[1]:g}]) < 0.2
  home: G(r1.battery < 0.2 -> F[0,{HOME_WITHIN_S:g}] dist(r1, [0, 0]) < 0.2)
sim: {{duration: 90, rate_hz: 10}}
"""
LOW_MAH = 0.2 * BATTERY_CAPACITY_MAH
"""The Create reports its charge in whole mAh: below 0.2 once it rounds below this."""
START_MAH = math.floor(LOW_MAH + 0.5) + 2.0
"""2 mAh above the first charge reported below 0.2: about 3 s of driving out at full speed
(1.4 A) plus 10-30 s of start-up and waiting at 0.18 A, so the charge crosses with r1 out."""
STARTUP_TIMEOUT_S = 60.0


def _distance(pose: tuple[float, float, float], point: tuple[float, float]) -> float:
    return math.hypot(pose[0] - point[0], pose[1] - point[1])


def test_a_low_battery_sends_the_robot_home_in_time(tmp_path: Path, wait_until) -> None:
    mission = tmp_path / "mission.yaml"
    mission.write_text(MISSION_TEXT)
    endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"
    stack = Stack(tmp_path)
    fake = FakeCreate2((0.0, 0.0, 0.0), battery_fraction=START_MAH / BATTERY_CAPACITY_MAH)

    def reported_low() -> bool:
        return round(fake.battery_fraction() * BATTERY_CAPACITY_MAH) < LOW_MAH

    def logs() -> str:
        return "\n".join(f"--- {child.name}:\n{child.log_tail(15)}" for child in stack.children)

    try:
        stack.start("base", ROLE_BASE, ["-m", "eventstl", "base", str(mission), "--listen",
                                        endpoint, "--state-dir", str(tmp_path / "base-state")])
        stack.start("robot", ROLE_ROBOT, ["-m", "eventstl", "robot", "r1", "--connect", endpoint,
                                          "--port", fake.port_path,
                                          "--state-dir", str(tmp_path / "robot-state")])
        # r1 drives out first; the charge was still above 0.2 all the way there.
        assert wait_until(lambda: _distance(fake.pose(), OUT) < 0.25 or reported_low(),
                          timeout_s=STARTUP_TIMEOUT_S), logs()
        assert not reported_low(), f"the charge crossed before r1 was out\n{logs()}"
        assert wait_until(reported_low, timeout_s=120.0), logs()
        crossed_s = time.monotonic()
        away_m = _distance(fake.pose(), HOME)
        assert away_m > 1.0, f"r1 was only {away_m:.2f} m from home when the charge crossed"
        # Home within the spec's deadline, as the simulated Create's true pose says.
        assert wait_until(lambda: _distance(fake.pose(), HOME) < 0.2
                          or time.monotonic() - crossed_s > HOME_WITHIN_S,
                          timeout_s=HOME_WITHIN_S + 5.0)
        home_after_s = time.monotonic() - crossed_s
        assert _distance(fake.pose(), HOME) < 0.2, \
            f"r1 is {_distance(fake.pose(), HOME):.2f} m from home {home_after_s:.1f} s after " \
            f"its charge fell below 0.2\n{logs()}"
        assert fake.battery_fraction() < 0.2
    finally:
        stack.stop(ROLE_ROBOT)
        stack.stop(ROLE_BASE)
        fake.close()

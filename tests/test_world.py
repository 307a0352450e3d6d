"""The world process of the full-stack simulation, as a real subprocess on a real Zenoh router.

The base station is not part of these tests: a queryable on the router session serves the
mission payload as the base station does. The robots are driven over their ptys by the real
Create 2 adapter (pycreate2 underneath), and their poses are read back from `mocap/{id}`.
"""

from __future__ import annotations

import math
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from eventstl.drivers.create2 import Create2Driver
from eventstl.sim.world import ROLE_WORLD, WORLD_ID, read_ports_file
from eventstl.spec.abstraction import abstract
from eventstl.spec.mission import parse_mission_text
from eventstl.wire.keys import FleetKeys
from eventstl.wire.messages import MocapPayload, decode, encode
from eventstl.wire.mission import mission_payload

FLEET = "worldtest"
KEYS = FleetKeys(FLEET)
MISSION_TEXT = """\
name: world-test
robots:
  r1: {model: create2, start: [0.5, -0.25, 0.0]}
  r2: {model: create2, start: [2.0, 1.0, 1.5]}
spec: |
  F[0,10] dist(r1, [2, 0]) < 0.5
sim: {duration: 10}
"""
HOLONOMIC_TEXT = """\
name: holo
robots:
  h1: {model: holonomic, start: [0, 0, 0], max_speed: [0.5, 0.5, 0.5]}
spec: |
  F[0,10] dist(h1, [2, 0]) < 0.5
"""


class _Poses:
    """The latest mocap payload of each robot, filled on a Zenoh thread."""

    def __init__(self) -> None:
        self.lock = threading.Lock()
        self.latest: dict[str, MocapPayload] = {}
        self.count = 0

    def __call__(self, sample) -> None:
        robot = KEYS.chunk_after(str(sample.key_expr), "mocap")
        with self.lock:
            self.latest[robot] = decode("mocap", sample.payload.to_bytes())
            self.count += 1

    def get(self, robot: str) -> MocapPayload | None:
        with self.lock:
            return self.latest.get(robot)


def _serve_mission(session, text: str, t0_ns: int):
    mission = parse_mission_text(text, "world-test.yaml")
    payload = encode("mission", mission_payload(mission, abstract(mission).propositions, t0_ns,
                                                mission.sim.rate_hz))
    return session.declare_queryable(KEYS.mission,
                                     lambda query: query.reply(KEYS.mission, payload))


def _start_world(endpoint: str, ports: Path, *extra: str) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, "-m", "eventstl", "world", "--connect", endpoint, "--fleet", FLEET,
         "--ports", str(ports), *extra],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )


@pytest.fixture
def world(zenoh_router, tmp_path, wait_until) -> Iterator[tuple[subprocess.Popen, dict, _Poses]]:
    """A world process serving MISSION_TEXT; yields it, its ports and the mocap poses."""
    t0_ns = time.time_ns()
    queryable = _serve_mission(zenoh_router.session, MISSION_TEXT, t0_ns)
    poses = _Poses()
    subscriber = zenoh_router.session.declare_subscriber(KEYS.any_mocap, poses)
    ports_file = tmp_path / "ports.json"
    process = _start_world(zenoh_router.endpoint, ports_file)
    try:
        assert wait_until(lambda: read_ports_file(ports_file) is not None or
                          process.poll() is not None, timeout_s=30)
        assert process.poll() is None, process.communicate()[1]
        assert wait_until(lambda: poses.get("r1") and poses.get("r2"), timeout_s=10)
        yield process, read_ports_file(ports_file), poses
    finally:
        if process.poll() is None:
            process.kill()
        process.communicate()
        subscriber.undeclare()
        queryable.undeclare()


def test_world_serves_each_robot_at_its_start_pose_with_mission_time(world):
    process, ports, poses = world
    assert sorted(ports) == ["r1", "r2"]
    assert all(Path(port).exists() for port in ports.values())
    r1, r2 = poses.get("r1"), poses.get("r2")
    assert (r1.x, r1.y, r1.theta) == pytest.approx((0.5, -0.25, 0.0))
    assert (r2.x, r2.y, r2.theta) == pytest.approx((2.0, 1.0, 1.5))
    assert r1.v == 1 and 0.0 < r1.t < 60.0


def test_driving_a_pty_moves_that_robots_mocap_pose(world, wait_until):
    _, ports, poses = world
    with Create2Driver(ports["r1"]) as robot:
        robot.drive_wheels(200, 200)  # straight ahead along +x at 0.2 m/s
        assert wait_until(lambda: poses.get("r1").x > 0.6, timeout_s=10)
        robot.drive_wheels(100, -100)  # right wheel forward: turn counter-clockwise on the spot
        assert wait_until(lambda: poses.get("r1").theta > 0.3, timeout_s=10)
        robot.stop()
        time.sleep(0.2)
        stopped = poses.get("r1")
        time.sleep(0.3)
        assert poses.get("r1").x == pytest.approx(stopped.x, abs=1e-9)
    r1 = poses.get("r1")
    assert r1.y == pytest.approx(-0.25, abs=0.05)  # the turn was on the spot
    assert r1.x == pytest.approx(stopped.x, abs=1e-9)
    r2 = poses.get("r2")
    assert (r2.x, r2.y, r2.theta) == pytest.approx((2.0, 1.0, 1.5))


def test_sigterm_ends_the_world_cleanly(world, zenoh_router, wait_until):
    process, ports, _ = world
    tokens = zenoh_router.session.liveliness().get(KEYS.alive(ROLE_WORLD, WORLD_ID))
    assert [str(reply.ok.key_expr) for reply in tokens] == [KEYS.alive(ROLE_WORLD, WORLD_ID)]
    process.send_signal(signal.SIGTERM)
    assert process.wait(timeout=20) == 0
    assert not any(Path(port).exists() for port in ports.values())
    tokens = zenoh_router.session.liveliness().get(KEYS.alive(ROLE_WORLD, WORLD_ID))
    assert list(tokens) == []


def test_a_mission_with_holonomic_robots_is_refused(zenoh_router, tmp_path):
    queryable = _serve_mission(zenoh_router.session, HOLONOMIC_TEXT, time.time_ns())
    try:
        process = _start_world(zenoh_router.endpoint, tmp_path / "ports.json")
        _, stderr = process.communicate(timeout=60)
    finally:
        queryable.undeclare()
    assert process.returncode == 2
    assert "h1 (holonomic)" in stderr and "--fast" in stderr
    assert "Traceback" not in stderr
    assert not (tmp_path / "ports.json").exists()


def test_without_a_base_station_the_world_says_so(zenoh_router, tmp_path):
    process = _start_world(zenoh_router.endpoint, tmp_path / "ports.json", "--timeout", "1")
    _, stderr = process.communicate(timeout=60)
    assert process.returncode == 2
    assert f"no base station served {KEYS.mission}" in stderr
    assert "Traceback" not in stderr


def test_drive_moves_the_robot_by_the_commanded_arc(world, wait_until):
    """A differential-drive arc: both wheels forward, right faster, curves to the left."""
    _, ports, poses = world
    start = poses.get("r1")
    with Create2Driver(ports["r1"]) as robot:
        robot.drive_wheels(300, 200)
        assert wait_until(lambda: math.hypot(poses.get("r1").x - start.x,
                                             poses.get("r1").y - start.y) > 0.3,
                          timeout_s=10)
        robot.stop()
    end = poses.get("r1")
    assert end.y > start.y and end.theta > start.theta


def test_a_world_profile_slows_the_wheels_and_delays_the_mocap(zenoh_router, tmp_path,
                                                                wait_until):
    """Half the commanded ground speed and mocap frames 0.4 s old, judged by the frames' own
    capture stamps (so a loaded machine does not change the measured speed)."""
    profile = tmp_path / "slow.yaml"
    profile.write_text("create: {speed_scale: 0.5}\nmocap: {rate_hz: 50, latency_s: 0.4}\n")
    t0_ns = time.time_ns()
    queryable = _serve_mission(zenoh_router.session, MISSION_TEXT, t0_ns)
    poses = _Poses()
    subscriber = zenoh_router.session.declare_subscriber(KEYS.any_mocap, poses)
    ports_file = tmp_path / "ports.json"
    process = _start_world(zenoh_router.endpoint, ports_file, "--world", str(profile))
    try:
        assert wait_until(lambda: poses.get("r1") is not None or process.poll() is not None,
                          timeout_s=30)
        assert process.poll() is None, process.communicate()[1]
        received_t = (time.time_ns() - t0_ns) / 1e9
        assert poses.get("r1").t <= received_t - 0.4
        with Create2Driver(read_ports_file(ports_file)["r1"]) as robot:
            robot.drive_wheels(200, 200)
            assert wait_until(lambda: poses.get("r1").x > 0.55, timeout_s=10)
            first = poses.get("r1")
            assert wait_until(lambda: poses.get("r1").t > first.t + 1.0, timeout_s=10)
            second = poses.get("r1")
            robot.stop()
        speed = (second.x - first.x) / (second.t - first.t)
        assert speed == pytest.approx(0.1, abs=0.01)  # 0.2 m/s commanded, half on the ground
    finally:
        if process.poll() is None:
            process.kill()
        process.communicate()
        subscriber.undeclare()
        queryable.undeclare()

"""The world of a full-stack simulation: one simulated Create 2 per robot, and motion capture.

Run as `eventstl world --connect EP --ports FILE` (cli/world.py). It fetches the running mission
(and its t0) from the base station, serves one simulated Create 2 per robot on a pty at the
robot's start pose, writes `{"robots": {id: pty path}}` to FILE so the launcher can hand each
onboard agent its `--port`, and then publishes every robot's true pose on `mocap/{id}` at
`--rate` Hz until SIGTERM or SIGINT. The simulated Creates do the kinematics from the wheel
speeds the agents command, on the wall clock, exactly as real robots would move.

With `--world PROFILE [--seed N]` the Creates get the profile's wheels (lag, acceleration
limit, slip and speed scale, noise, speed steps, turn over-count) and motion capture its rate,
latency, noise and dropouts; each frame is stamped with its capture time. The profile's
network and clock knobs are not simulated here (the full stack has its own
network and clocks); `sim --fast` applies them.
"""

from __future__ import annotations

import json
import os
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import zenoh

from eventstl.drivers.fake_create import FakeCreate2, FakeCreateFleet
from eventstl.signals import Termination
from eventstl.sim.disturbances import MocapFrame, MocapStream
from eventstl.sim.profiles import IDEAL, WorldProfile
from eventstl.spec.ast import Mission
from eventstl.spec.errors import MissionError
from eventstl.ticker import Ticker
from eventstl.wire.keys import ROLE_WORLD, FleetKeys
from eventstl.wire.messages import mocap_payload, truth_payload
from eventstl.wire.mission import mission_from_payload
from eventstl.wire.session import Security, fetch_mission, open_client, put_json

WORLD_ID = "sim"
MOCAP_IDENTITY = "mocap"
"""The world's identity in a lab PKI by default (role mocap: it may publish mocap/* only)."""
DEFAULT_MOCAP_RATE_HZ = IDEAL.mocap.rate_hz
DEFAULT_TIMEOUT_S = 30.0


def check_create2_only(mission: Mission) -> None:
    """The world simulates Create 2s only; other models have no Open Interface to serve."""
    others = [f"{robot.name} ({robot.model})" for robot in mission.robots
              if robot.model != "create2"]
    if others:
        raise MissionError(
            "the full-stack simulation drives simulated Create 2s, but these robots are not "
            f"create2: {', '.join(others)}; run them with `eventstl sim --fast`",
            mission.source_path)


def write_ports_file(path: Path, ports: dict[str, str]) -> None:
    """Write `{"robots": {id: pty}}` atomically, so a reader never sees half a file."""
    staging = path.with_name(f".{path.name}.{os.getpid()}")
    staging.write_text(json.dumps({"robots": ports}, indent=2) + "\n")
    os.replace(staging, path)


def read_ports_file(path: Path) -> dict[str, str] | None:
    """The robot id -> pty map a world wrote, or None if it has not written it yet."""
    try:
        return dict(json.loads(path.read_text())["robots"])
    except FileNotFoundError:
        return None


def create_options(world: WorldProfile, index: int) -> dict[str, Any]:
    """The simulated Create 2 options of robot number `index` in this world."""
    wheels, create = world.wheels, world.create
    return {
        "seed": world.seed * 1009 + index,
        "slip_fraction": 1.0 - (1.0 - wheels.slip_fraction) * create.speed_scale,
        "speed_noise_mm_s": wheels.speed_noise_mm_s,
        "speed_step_mm_s": wheels.speed_step_mm_s,
        "motor_lag_s": wheels.motor_lag_s,
        "accel_limit_mm_s2": wheels.accel_limit_m_s2 * 1000.0,
        "turn_scale": 1.0 / create.turn_overcount,
        "frame_spacing_s": (create.frame_spacing_min_s, create.frame_spacing_max_s),
    }


class World:
    """The simulated Create 2s of a mission's robots, each at its start pose, and the motion
    capture that watches them."""

    def __init__(self, mission: Mission, world: WorldProfile = IDEAL, start_s: float = 0.0
                 ) -> None:
        check_create2_only(mission)
        self.mission = mission
        self._fleet = FakeCreateFleet()
        try:
            self.robots: dict[str, FakeCreate2] = {
                robot.name: self._fleet.add(robot.start, **create_options(world, index),
                                            battery_fraction=mission.sim.start_battery(robot.name))
                for index, robot in enumerate(mission.robots)}
        except BaseException:
            self._fleet.close()
            raise
        self._mocap = {name: MocapStream(world.mocap, np.random.default_rng([world.seed, index]),
                                         start_s)
                       for index, name in enumerate(self.robots)}
        self._published: dict[str, MocapFrame | None] = dict.fromkeys(self.robots)

    @property
    def ports(self) -> dict[str, str]:
        """Robot id -> the pty its onboard agent opens as `--port`."""
        return {name: robot.port_path for name, robot in self.robots.items()}

    def publish_poses(self, session: zenoh.Session, keys: FleetKeys, t0_ns: int) -> None:
        """Put every robot's true pose now on `sim/{id}/truth` and its newest delivered mocap
        frame on `mocap/{id}`, stamped with its capture time (mission s; in the ideal world,
        the true pose now)."""
        t_s = (time.time_ns() - t0_ns) / 1e9
        for name, robot in self.robots.items():
            pose = robot.pose()
            put_json(session, keys.sim_truth(name), "truth", truth_payload(t_s, *pose))
            stream = self._mocap[name]
            stream.capture(t_s, np.array(pose))
            frame = stream.deliver(t_s)
            if frame is not None and frame is not self._published[name]:
                self._published[name] = frame
                payload = mocap_payload(frame.t_s, *frame.pose)
                put_json(session, keys.mocap(name), "mocap", payload)

    def close(self) -> None:
        self._fleet.close()

    def __enter__(self) -> World:
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.close()


def run_world(connect: str, fleet: str, ports_file: Path, rate_hz: float | None,
              timeout_s: float, world: WorldProfile = IDEAL,
              security: Security | None = None) -> int:
    """Serve the world until SIGTERM or SIGINT; returns the exit code.

    Until the robots exist a signal ends the process at once (there is nothing to clean up);
    from then on it ends the loop, so the ptys close and the liveliness token goes cleanly.
    """
    keys = FleetKeys(fleet)
    session = open_client(connect, timeout_s, security=security)
    if session is None:
        raise MissionError(f"no Zenoh router answered at {connect} within {timeout_s:g} s")
    with session:
        payload = fetch_mission(session, keys, timeout_s=timeout_s)
        if payload is None:
            raise MissionError(f"no base station served {keys.mission} within {timeout_s:g} s")
        mission, t0_ns = mission_from_payload(payload), int(payload.t0)
        now_s = (time.time_ns() - t0_ns) / 1e9
        with Termination() as termination, World(mission, world, now_s) as simulated:
            token = session.liveliness().declare_token(keys.alive(ROLE_WORLD, WORLD_ID))
            write_ports_file(ports_file, simulated.ports)
            for name, port in simulated.ports.items():
                sys.stderr.write(f"world: simulated Create 2 of {name} on {port}\n")
            ticker = Ticker(world.mocap.rate_hz if rate_hz is None else rate_hz)
            termination.on_request(ticker.stop)
            while ticker.wait():
                simulated.publish_poses(session, keys, t0_ns)
            token.undeclare()
    return 0

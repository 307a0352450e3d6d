"""End-to-end latency of the networked stack on loopback: base station (the Zenoh router, as
`eventstl base` runs it), one onboard agent (a client) and a simulated Create 2 on a pty.

1. Event to wheels: a client puts `event/go` exactly as `eventstl event set` does; the time
   until the simulated Create receives the first non-zero Drive Direct. Each trial runs on a
   fresh stack with the robot at rest, so each event opens a new obligation (the robot need
   not finish the last one first).
2. Tick times: the base station's tick (planner, encoding, puts) and the agent's tick (sensor
   read, controller step, drive, state publish), median and p95, on the trials' stacks; and
   the base station's tick on the paper's physical mission (two robots, four items), the
   alarm raised half-way.
   Event to wheels and estop are measured twice: on plain TCP, and with TLS with client
   certificates and the base's access control (`--secure`), on a lab PKI made for the run.
3. Stops: estop put to wheels stopped; the base station closing (its liveliness token goes) to
   wheels stopped; the plan heartbeat stopping (a frozen base) to wheels stopped.

All times come from one monotonic clock: the simulated robot's command log uses it too.
"""

from __future__ import annotations

import statistics
import struct
import tempfile
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from eventstl.base_station.core import CompiledMission, compile_mission
from eventstl.base_station.station import BaseStation
from eventstl.bench.processes import free_endpoint
from eventstl.cli.security import router_security
from eventstl.drivers.create2 import Create2Driver
from eventstl.drivers.fake_create import FakeCreate2
from eventstl.drivers.oi import Opcode
from eventstl.onboard.agent import RobotAgent, robot_mission
from eventstl.spec.mission import load_mission, parse_mission_text
from eventstl.wire.keys import FleetKeys
from eventstl.wire.messages import estop_payload, event_payload
from eventstl.wire.pki import init_lab
from eventstl.wire.session import Security, fetch_mission, open_session, put_json

KEYS = FleetKeys("bench-latency")
MISSION_TEXT = """\
name: bench-latency
events: [go]
robots:
  r1: {model: create2, start: [0.0, 0.0, 0.0]}
spec: |
  answer: G(go -> F[0,10] dist(r1, [1, 0]) < 0.2)
sim: {duration: 600, rate_hz: 10}
"""
EVENT_TRIALS = 20
STOP_TRIALS = 5
REST_S = 0.3
"""The wheels must stay still this long before a trial starts."""
TRIAL_TIMEOUT_S = 15.0
PHYSICAL_MISSION = Path(__file__).resolve().parents[1] / "examples" / "paper_physical.yaml"
PHYSICAL_TICKS = 300



@dataclass(frozen=True)
class _Lab:
    """The identities of a TLS run: the base's router (with its access control), the agent
    of r1 and the operator who sets events."""

    router: Security
    robot: Security
    operator: Security


def _lab(directory: Path, compiled: CompiledMission) -> _Lab:
    init_lab(directory, ["r1"], operators=["operator"])
    base = Security.from_directory(directory, "base")
    return _Lab(router_security(base, str(directory), KEYS, compiled.mission),
                Security.from_directory(directory, "r1"),
                Security.from_directory(directory, "operator"))


def _summary_ms(samples: list[float]) -> dict:
    ordered = sorted(samples)
    return {
        "median_ms": round(statistics.median(ordered) * 1e3, 3),
        "p95_ms": round(ordered[int(round(0.95 * (len(ordered) - 1)))] * 1e3, 3),
        "max_ms": round(ordered[-1] * 1e3, 3),
        "samples": len(ordered),
    }


def _drive_after(fake: FakeCreate2, since_s: float, moving: bool) -> float:
    """When the robot got its first Drive Direct after `since_s` that moves (or stops) it."""
    deadline = time.monotonic() + TRIAL_TIMEOUT_S
    while time.monotonic() < deadline:
        for command in fake.command_log():
            if command.t <= since_s or command.opcode != Opcode.DRIVE_DIRECT:
                continue
            right, left = struct.unpack(">hh", command.data)
            if (right != 0 or left != 0) == moving:
                return command.t
        time.sleep(0.002)
    raise TimeoutError("the robot got no such drive command in time")


def _wait(condition: Callable[[], object], what: str) -> None:
    deadline = time.monotonic() + TRIAL_TIMEOUT_S
    while not condition():
        if time.monotonic() >= deadline:
            raise TimeoutError(f"{what} within {TRIAL_TIMEOUT_S:g} s")
        time.sleep(0.002)


def _at_rest(fake: FakeCreate2) -> None:
    """Wait until the wheels have been still for REST_S."""
    still_since = None
    deadline = time.monotonic() + TRIAL_TIMEOUT_S
    while time.monotonic() < deadline:
        now = time.monotonic()
        if fake.wheel_speeds_mm_s() != (0.0, 0.0):
            still_since = None
        elif still_since is None:
            still_since = now
        elif now - still_since >= REST_S:
            return
        time.sleep(0.005)
    raise TimeoutError("the robot did not come to rest")


class _Stack:
    """A base station on its own router (as `eventstl base` runs), a Create 2 and the agent of
    r1 on a client session, the two loops in threads."""

    def __init__(self, compiled: CompiledMission, events: dict[str, bool] | None = None,
                 lab: _Lab | None = None) -> None:
        self.endpoint = free_endpoint()
        if lab is not None:
            self.endpoint = self.endpoint.replace("tcp/", "tls/")
        self.router = open_session("router", listen=self.endpoint,
                                   security=None if lab is None else lab.router)
        self.base = BaseStation(self.router, compiled, keys=KEYS)
        for name, value in (events or {}).items():
            self.base.core.set_event(name, value)
        self.base_thread = threading.Thread(target=self.base.run, daemon=True)
        self.base_thread.start()
        self.robot_session = open_session("client", connect=self.endpoint,
                                          connect_timeout_s=10.0,
                                          security=None if lab is None else lab.robot)
        payload = fetch_mission(self.robot_session, KEYS)
        mission = robot_mission(payload, "r1")
        self.fake = FakeCreate2(mission.robot("r1").start)
        driver = Create2Driver(self.fake.port_path, start_pose=mission.robot("r1").start,
                               frame_wait_s=0.0, not_answering_after_s=0.5,
                               connect_timeout_s=1.0)
        driver.connect()
        self.agent = RobotAgent(self.robot_session, mission, payload.t0, "r1", driver,
                                keys=KEYS)
        self.agent_thread = threading.Thread(target=self.agent.run, daemon=True)
        self.agent_thread.start()

    def wait_for_plan(self) -> None:
        _wait(lambda: self.agent.mode != "waiting", "the agent got no plan")

    def wait_until_moving(self) -> None:
        _wait(lambda: self.fake.wheel_speeds_mm_s() != (0.0, 0.0), "the robot did not move")

    def stop_base(self) -> None:
        self.base.stop()
        self.base_thread.join(timeout=10)
        self.base.close()

    def close(self) -> None:
        self.agent.stop()
        self.agent_thread.join(timeout=10)
        self.agent.close()
        self.robot_session.close()
        self.stop_base()
        self.router.close()
        self.fake.close()


def time_events_and_ticks(compiled: CompiledMission, lab: _Lab | None = None) -> dict:
    """Event and estop latencies, and tick times, on plain TCP or (with `lab`) on TLS."""
    latencies, estops, base_ticks, agent_ticks = [], [], [], []
    for trial in range(EVENT_TRIALS):
        stack = _Stack(compiled, lab=lab)
        cli = open_session("client", connect=stack.endpoint, connect_timeout_s=10.0,
                           security=None if lab is None else lab.operator)
        try:
            stack.wait_for_plan()
            _at_rest(stack.fake)
            put_at = time.monotonic()
            put_json(cli, KEYS.event("go"), "event", event_payload(True))
            latencies.append(_drive_after(stack.fake, put_at, moving=True) - put_at)
            if trial < STOP_TRIALS:
                estop_at = time.monotonic()
                put_json(cli, KEYS.estop, "estop", estop_payload(True))
                estops.append(_drive_after(stack.fake, estop_at, moving=False) - estop_at)
            base_ticks += stack.base.tick_durations_s
            agent_ticks += stack.agent.tick_durations_s
        finally:
            cli.close()
            stack.close()
    return {
        "event_to_wheels": _summary_ms(latencies),
        "estop_to_wheels_stopped": _summary_ms(estops),
        "base_tick": _summary_ms(base_ticks),
        "agent_tick": _summary_ms(agent_ticks),
    }


def time_base_loss(compiled: CompiledMission) -> dict:
    closed, frozen = [], []
    for trial in range(2 * STOP_TRIALS):
        stack = _Stack(compiled, events={"go": True})
        try:
            stack.wait_until_moving()
            lost_at = time.monotonic()
            if trial % 2 == 0:
                stack.stop_base()
                stack.router.close()
            else:
                stack.base.stop()  # the loop ends but the token stays: a frozen base station
            stopped_at = _drive_after(stack.fake, lost_at, moving=False)
            (closed if trial % 2 == 0 else frozen).append(stopped_at - lost_at)
        finally:
            stack.close()
    return {
        "base_closed_to_wheels_stopped": _summary_ms(closed),
        "heartbeat_lost_to_wheels_stopped": _summary_ms(frozen),
    }


def time_physical_base_tick() -> dict:
    """The base station's tick on the physical demo, in mission time steps of its rate."""
    compiled = compile_mission(load_mission(PHYSICAL_MISSION))
    router = open_session("router", listen=free_endpoint())
    try:
        with BaseStation(router, compiled, keys=KEYS) as station:
            for tick in range(PHYSICAL_TICKS):
                if tick == PHYSICAL_TICKS // 2:
                    station.core.set_event("alarm", True)
                station.tick(tick / station.rate_hz)
            durations = list(station.tick_durations_s)
    finally:
        router.close()
    return _summary_ms(durations)


def run(json: bool = False) -> dict:
    compiled = compile_mission(parse_mission_text(MISSION_TEXT, "bench-latency.yaml"))
    results = {**time_events_and_ticks(compiled), **time_base_loss(compiled),
               "base_tick_paper_physical": time_physical_base_tick()}
    with tempfile.TemporaryDirectory(prefix="eventstl-bench-pki-") as directory:
        secure = time_events_and_ticks(compiled, _lab(Path(directory), compiled))
    results["event_to_wheels_tls"] = secure["event_to_wheels"]
    results["estop_to_wheels_stopped_tls"] = secure["estop_to_wheels_stopped"]
    if not json:
        event, base, agent = results["event_to_wheels"], results["base_tick"], results["agent_tick"]
        print(f"event put -> wheel command at the Create: median {event['median_ms']} ms, "
              f"p95 {event['p95_ms']} ms over {event['samples']} trials (target p95 < 50 ms)")
        print(f"estop put -> wheels stopped: p95 {results['estop_to_wheels_stopped']['p95_ms']} "
              "ms")
        physical = results["base_tick_paper_physical"]
        print(f"base tick: median {base['median_ms']} ms, p95 {base['p95_ms']} ms (paper "
              f"physical mission: median {physical['median_ms']} ms, p95 {physical['p95_ms']} "
              f"ms); agent tick: median {agent['median_ms']} ms, p95 {agent['p95_ms']} ms")
        event_tls = results["event_to_wheels_tls"]
        estop_tls = results["estop_to_wheels_stopped_tls"]
        print(f"with TLS, client certificates and access control: event -> wheel command "
              f"median {event_tls['median_ms']} ms, p95 {event_tls['p95_ms']} ms; estop -> "
              f"wheels stopped p95 {estop_tls['p95_ms']} ms")
        closed = results["base_closed_to_wheels_stopped"]
        frozen = results["heartbeat_lost_to_wheels_stopped"]
        print(f"base closed -> wheels stopped: max {closed['max_ms']} ms; plan heartbeat lost -> "
              f"wheels stopped: max {frozen['max_ms']} ms (target < 500 ms)")
    return results


if __name__ == "__main__":
    run()

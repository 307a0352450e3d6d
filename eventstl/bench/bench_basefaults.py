"""Faults of the base station, measured on the real `eventstl base` process over loopback.

1. Flood: rounds of 10k puts on distinct keys (5k `event/*`, 5k `robot/*/state`, none of the
   mission's) while a client listens to the plan. Per round: the longest gap between two plans
   (a robot stops after 0.4 s without one), the base's resident memory (VmRSS) after it, and
   the bad_payload feedback it sent. Memory must stay flat and gaps under 0.4 s.
2. SIGKILL and restart of the base with the same mission, the `go` event set: the time until
   the restarted base plans again, whether it is the same run (t0, go), and how much of the
   log before the kill is missing (the last logged plan vs the kill, in mission time).
3. Estop, then SIGKILL and restart: the time until the restarted base puts the stop again.
4. The same flood (10k distinct `robot/*/state` keys a round) with an `eventstl robot r1`
   driving a simulated Create 2: the longest gap between r1's published states (its control
   loop ticks at 20 Hz), the agent's RSS and the CPU time it spent per round (a decode per
   stray payload shows here first).
"""

from __future__ import annotations

import itertools
import os
import signal
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import zenoh

from eventstl.base_station.recorder import read_run
from eventstl.bench.processes import free_endpoint
from eventstl.drivers.fake_create import FakeCreate2
from eventstl.feedback import FeedbackKind
from eventstl.wire.keys import FleetKeys
from eventstl.wire.messages import (
    DropCounter,
    EstopStatePayload,
    FeedbackPayload,
    PlanPayload,
    decode,
    encode,
    estop_payload,
    event_payload,
    robot_state_payload,
)
from eventstl.wire.session import declare_json_subscriber, open_session, put_json

KEYS = FleetKeys("bench-basefaults")
MISSION_TEXT = """\
name: bench-basefaults
events: [go]
robots:
  r1: {model: create2, start: [0.0, 0.0, 0.0]}
  r2: {model: create2, start: [1.0, 0.0, 0.0]}
spec: |
  answer: G(go -> F[0,30] dist(r1, [2, 0]) < 0.2)
  apart: G(dist(r1, r2) > 0.3)
sim: {duration: 600, rate_hz: 10}
"""
FLOOD_ROUNDS = 6
FLOOD_KEYS_PER_FAMILY = 5000
SETTLE_S = 2.0
"""Quiet time after each round, so the base's drain and report of it are inside the round."""
TIMEOUT_S = 30.0



def _rss_kib(pid: int) -> int:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1])
    raise RuntimeError("no VmRSS")


def _cpu_s(pid: int) -> float:
    """User + system CPU time (s) the process has used, from /proc/PID/stat."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def _wait(condition, what: str) -> None:
    deadline = time.monotonic() + TIMEOUT_S
    while not condition():
        if time.monotonic() >= deadline:
            raise TimeoutError(f"{what} within {TIMEOUT_S:g} s")
        time.sleep(0.005)


class Listener:
    """Plans (monotonic receive times, payloads), feedback and estops the bench hears."""

    def __init__(self, session) -> None:
        self.lock = threading.Lock()
        self.plans: list[tuple[float, dict]] = []
        self.feedback: list[FeedbackPayload] = []
        self.estops: list[tuple[float, EstopStatePayload]] = []
        drops = DropCounter()
        self._subscribers = [
            declare_json_subscriber(session, KEYS.plan, "plan", self._on_plan, drops),
            declare_json_subscriber(session, KEYS.feedback, "feedback", self._on_feedback, drops),
            declare_json_subscriber(session, KEYS.estop_state, "estop_state", self._on_estop,
                                    drops),
        ]

    def _on_plan(self, _key: str, payload: PlanPayload) -> None:
        with self.lock:
            self.plans.append((time.monotonic(), payload))

    def _on_feedback(self, _key: str, payload: FeedbackPayload) -> None:
        with self.lock:
            self.feedback.append(payload)

    def _on_estop(self, _key: str, payload: EstopStatePayload) -> None:
        with self.lock:
            self.estops.append((time.monotonic(), payload))

    def plan_times(self, since_s: float) -> list[float]:
        with self.lock:
            return [seen for seen, _ in self.plans if seen >= since_s]

    def bad_payloads(self) -> int:
        with self.lock:
            return sum(record.kind == FeedbackKind.BAD_PAYLOAD for record in self.feedback)


class Base:
    """`eventstl base` as a process in `directory`, recording and keeping its state there."""

    def __init__(self, directory: Path, endpoint: str) -> None:
        self.directory = directory
        self.endpoint = endpoint
        self.mission_path = directory / "mission.yaml"
        self.mission_path.write_text(MISSION_TEXT)
        self.process: subprocess.Popen | None = None

    def start(self) -> None:
        self.process = subprocess.Popen(
            [sys.executable, "-m", "eventstl", "base", str(self.mission_path),
             "--listen", self.endpoint, "--fleet", KEYS.fleet,
             "--record", str(self.directory / "run.mcap"),
             "--state-dir", str(self.directory / "state")],
            stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
            stderr=(self.directory / "base.log").open("ab"))

    def kill(self) -> None:
        self.process.send_signal(signal.SIGKILL)
        self.process.wait(timeout=TIMEOUT_S)

    def stop(self) -> None:
        if self.process is not None and self.process.poll() is None:
            self.process.send_signal(signal.SIGTERM)
            self.process.wait(timeout=TIMEOUT_S)


def _max_gap_s(times: list[float]) -> float:
    return max((later - earlier for earlier, later in itertools.pairwise(times)), default=0.0)


@contextmanager
def _running_base(directory: Path) -> Iterator[tuple[Base, zenoh.Session, Listener]]:
    """A started base, a client session on it and what it hears, once plans come; the base
    is stopped (SIGTERM) afterwards."""
    base = Base(directory, free_endpoint())
    base.start()
    try:
        session = open_session("client", connect=base.endpoint, connect_timeout_s=TIMEOUT_S)
        with session:
            listener = Listener(session)
            _wait(lambda: len(listener.plan_times(0.0)) >= 5, "plans from the base")
            yield base, session, listener
    finally:
        base.stop()


def time_flood(directory: Path) -> dict:
    with _running_base(directory) as (base, session, listener):
        quiet_s = time.monotonic()
        time.sleep(SETTLE_S)
        quiet_gap_s = _max_gap_s(listener.plan_times(quiet_s))
        state = encode("robot_state", robot_state_payload(0.0, 0, 0, 0, "ok", None))
        event = encode("event", event_payload(True))
        rounds = []
        rss_before = _rss_kib(base.process.pid)
        for round_index in range(FLOOD_ROUNDS):
            started_s = time.monotonic()
            reports_before = listener.bad_payloads()
            for index in range(FLOOD_KEYS_PER_FAMILY):
                name = f"x{round_index}_{index}"
                session.put(KEYS.event(name), event)
                session.put(KEYS.robot_state(name), state)
            flood_s = time.monotonic() - started_s
            time.sleep(SETTLE_S)
            rounds.append({
                "puts": 2 * FLOOD_KEYS_PER_FAMILY,
                "flood_s": round(flood_s, 3),
                "max_plan_gap_s": round(_max_gap_s(listener.plan_times(started_s)), 3),
                "rss_kib": _rss_kib(base.process.pid),
                "bad_payload_feedbacks": listener.bad_payloads() - reports_before,
            })
    rss = [entry["rss_kib"] for entry in rounds]
    return {
        "rounds": rounds,
        "rss_before_kib": rss_before,
        "quiet_max_plan_gap_s": round(quiet_gap_s, 3),
        "rss_growth_after_first_round_kib": rss[-1] - rss[0],
        "max_plan_gap_s": max(entry["max_plan_gap_s"] for entry in rounds),
    }


def time_agent_flood(directory: Path) -> dict:
    with _running_base(directory) as (base, session, listener):
        fake = FakeCreate2((0.0, 0.0, 0.0))
        robot = subprocess.Popen(
            [sys.executable, "-m", "eventstl", "robot", "r1", "--connect", base.endpoint,
             "--fleet", KEYS.fleet, "--port", fake.port_path],
            stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
            stderr=(directory / "robot.log").open("ab"))
        seen: list[float] = []
        subscriber = declare_json_subscriber(
            session, KEYS.robot_state("r1"), "robot_state",
            lambda _key, _payload: seen.append(time.monotonic()), DropCounter())
        try:
            _wait(lambda: len(seen) >= 20, "states of r1")
            quiet_s = time.monotonic()
            time.sleep(SETTLE_S)
            quiet_gap_s = _max_gap_s([t for t in list(seen) if t >= quiet_s])
            state = encode("robot_state", robot_state_payload(0.0, 0, 0, 0, "ok", None))
            rounds = []
            quiet_cpu_s = _cpu_s(robot.pid)
            time.sleep(SETTLE_S)
            quiet_cpu_s = _cpu_s(robot.pid) - quiet_cpu_s
            for round_index in range(3):
                started_s = time.monotonic()
                cpu_before_s = _cpu_s(robot.pid)
                for index in range(2 * FLOOD_KEYS_PER_FAMILY):
                    session.put(KEYS.robot_state(f"y{round_index}_{index}"), state)
                time.sleep(SETTLE_S)
                rounds.append({
                    "puts": 2 * FLOOD_KEYS_PER_FAMILY,
                    "max_state_gap_s": round(
                        _max_gap_s([t for t in list(seen) if t >= started_s]), 3),
                    "agent_rss_kib": _rss_kib(robot.pid),
                    "agent_cpu_s": round(_cpu_s(robot.pid) - cpu_before_s, 2),
                })
        finally:
            subscriber.undeclare()
            robot.send_signal(signal.SIGTERM)
            robot.wait(timeout=TIMEOUT_S)
            fake.close()
    return {"quiet_max_state_gap_s": round(quiet_gap_s, 3),
            "quiet_agent_cpu_s": round(quiet_cpu_s, 2), "rounds": rounds}


def time_restart(directory: Path) -> dict:
    with _running_base(directory) as (base, session, listener):
        put_json(session, KEYS.event("go"), "event", event_payload(True))
        _wait(lambda: any(entry.item == "answer" for _, plan in listener.plans[-1:]
                          for entry in plan.active), "the plan answering go")
        time.sleep(1.0)
        t0_before = fetch_t0(session)
        base.kill()
        killed_ns = time.time_ns()
        restarted_s = time.monotonic()
        base.start()
        _wait(lambda: listener.plan_times(restarted_s), "plans from the restarted base")
        first_plan_s = listener.plan_times(restarted_s)[0] - restarted_s
        with listener.lock:
            resumed = listener.plans[-1][1]
        same_run = fetch_t0(session) == t0_before
        answering = any(entry.item == "answer" for entry in resumed.active)

        # Estop, kill, restart: how soon does the restarted base put the stop again to a
        # robot that starts (subscribes, then declares its liveliness token)?
        put_json(session, KEYS.estop, "estop", estop_payload(True))
        time.sleep(0.5)
        base.kill()
        restarted_s = time.monotonic()
        base.start()
        robot = open_session("client", connect=base.endpoint, connect_timeout_s=TIMEOUT_S)
        with robot:
            robot_listener = Listener(robot)
            robot.liveliness().declare_token(KEYS.alive("robot", "r1"))
            _wait(lambda: [seen for seen, payload in robot_listener.estops
                           if payload.stop], "the estop put again")
            estop_again_s = robot_listener.estops[0][0] - restarted_s
            put_json(robot, KEYS.estop, "estop", estop_payload(False))
    log = read_run(directory / "run.mcap")
    killed_t_s = (killed_ns - log.t0_ns) / 1e9
    before_kill = [plan.t for plan in log.plans if plan.t <= killed_t_s]
    return {
        "restart_to_first_plan_s": round(first_plan_s, 3),
        "same_run": same_run,
        "go_and_its_obligation_kept": answering,
        "log_lost_before_kill_s": round(killed_t_s - max(before_kill), 3),
        "log_segments": len(log.segments),
        "restart_to_estop_put_again_s": round(estop_again_s, 3),
    }


def fetch_t0(session) -> int | None:
    for reply in session.get(KEYS.mission, timeout=2.0):
        if reply.ok is not None:
            return int(decode("mission", reply.ok.payload.to_bytes()).t0)
    return None


def run(json: bool = False) -> dict:
    results = {}
    for name, measure in (("flood", time_flood), ("agent_flood", time_agent_flood),
                          ("restart", time_restart)):
        with tempfile.TemporaryDirectory(prefix=f"bench-basefaults-{name}-") as directory:
            results[name] = measure(Path(directory))
    if not json:
        flood = results["flood"]
        gaps = [entry["max_plan_gap_s"] for entry in flood["rounds"]]
        rss = [entry["rss_kib"] for entry in flood["rounds"]]
        reports = [entry["bad_payload_feedbacks"] for entry in flood["rounds"]]
        print(f"flood, {FLOOD_ROUNDS} rounds of {2 * FLOOD_KEYS_PER_FAMILY} puts on distinct "
              f"keys: longest plan gap per round {gaps} s (median "
              f"{statistics.median(gaps):.3f} s, {flood['quiet_max_plan_gap_s']} s without a "
              "flood; a robot stops at 0.4 s); base RSS "
              f"{flood['rss_before_kib']} KiB before, {rss} KiB after each round; "
              f"bad_payload feedbacks per round {reports}")
        agent = results["agent_flood"]
        print(f"flood with an agent: longest gap between r1's states per round "
              f"{[entry['max_state_gap_s'] for entry in agent['rounds']]} s "
              f"({agent['quiet_max_state_gap_s']} s without a flood); agent RSS "
              f"{[entry['agent_rss_kib'] for entry in agent['rounds']]} KiB; agent CPU per round "
              f"{[entry['agent_cpu_s'] for entry in agent['rounds']]} s "
              f"({agent['quiet_agent_cpu_s']} s in as long without a flood)")
        restart = results["restart"]
        print(f"base SIGKILL + restart: first plan {restart['restart_to_first_plan_s']} s after "
              f"the restart, same run {restart['same_run']}, go and its obligation kept "
              f"{restart['go_and_its_obligation_kept']}, log lost before the kill "
              f"{restart['log_lost_before_kill_s']} s, {restart['log_segments']} segments; "
              f"estop put again {restart['restart_to_estop_put_again_s']} s after a restart")
    return results


if __name__ == "__main__":
    run()

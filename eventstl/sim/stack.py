"""`eventstl sim MISSION` without `--fast`: the whole stack on this machine, as separate processes.

Process layout (each a `sys.executable -m ...` child, so the same environment runs them all):

    base station   eventstl base MISSION --listen EP --record OUT/run.mcap --start-delay S
                   --state-dir OUT/logs/base-state
    world          python -m eventstl.cli.world --connect EP --ports OUT/logs/ports.json
    one per robot  eventstl robot ID --connect EP --port PTY --pose mocap

The base station is the Zenoh router; mission time 0 is START_DELAY_S after it starts, so the
world and the robots are up by then. The world serves one simulated Create 2 per robot on a pty
and publishes the true poses on `mocap/{id}`; each onboard agent drives its pty like a USB
cable and localises from that motion capture. This launcher is a Zenoh client too: it puts the
scheduled events on `event/{name}` exactly as `eventstl event set` does and shows the mission
time. At the end it stops the base station (its log ends with the mission), the robots, then
the world, and verifies the recording like `--fast` does; on a failure or Ctrl-C the robots
stop first and the base last, and after Ctrl-C the outputs cover what ran (report.json says
`interrupted`). Children's output goes to OUT/logs/NAME.log.

Why no `--speed`: the simulated Creates, the onboard control loops and the base station all run
on the wall clock (mission time is now - t0 on every process, the Create's sensor stream comes
every 15 ms of real time), so a scaled clock would have to reach every process; `--fast` is the
way to run faster than real time.
"""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO

import numpy as np
import zenoh
from rich.console import Console

from eventstl.signals import Termination
from eventstl.sim.disturbances import delayed_schedule
from eventstl.sim.fast import RunOutputs, write_outputs
from eventstl.sim.profiles import IDEAL, WorldProfile
from eventstl.sim.progress import RunProgress
from eventstl.sim.world import MOCAP_IDENTITY, ROLE_WORLD, check_create2_only, read_ports_file
from eventstl.spec.ast import Mission, ScheduledEvent
from eventstl.spec.errors import MissionError
from eventstl.wire.identity import CA_NAME, OPERATOR_IDENTITY
from eventstl.wire.keys import (
    DEFAULT_ENDPOINT,
    DEFAULT_FLEET,
    DEFAULT_SECURE_ENDPOINT,
    ROLE_BASE,
    ROLE_ROBOT,
    FleetKeys,
)
from eventstl.wire.messages import event_payload
from eventstl.wire.pki import init_lab
from eventstl.wire.session import Security, open_client, put_json, query_mission
from eventstl.wire.watch import declare_alive_subscriber

STARTUP_TIMEOUT_S = 90.0
"""How long the base, the world and every robot together may take to come up (s)."""
START_DELAY_S = 8.0
"""Mission time 0 comes this long after the base station starts, so the world and the robots
are up before it: the base serves the mission at once but plans only from t = 0 (s)."""
STOP_TIMEOUT_S = 10.0
"""How long a child may take to exit after SIGTERM before it gets SIGKILL (s)."""
RECORD_PAST_END_S = 0.5
"""The robots run this long past the mission's duration, so the log covers all of it (s)."""
BASE_DURATION_GRACE_S = 10.0
"""The base station's own --duration is this much longer than the run: it stops by itself only
if this launcher could not stop it (s)."""
POLL_S = 0.05
FREE_CHECK_S = 0.3
ROUTER_ATTEMPT_S = 0.5
"""How long one attempt to reach the starting base station's router waits (s)."""
LOG_TAIL_LINES = 25
EXIT_BAD_INPUT = 2
EVENTS_STREAM = 0xE7
"""Mixed into the profile's seed for the scheduled events' network draws (the agents' draws
mix in their names), so no two streams repeat each other."""

# Run in each child before its real command: ask Linux to SIGTERM the child when this launcher
# dies, even by SIGKILL, so no base, world or robot outlives it; then exec the command.
_ORPHAN_GUARD = (
    "import ctypes, os, signal, sys\n"
    "ctypes.CDLL(None, use_errno=True).prctl(1, signal.SIGTERM, 0, 0, 0)\n"  # PR_SET_PDEATHSIG
    "if os.getppid() != int(sys.argv[1]):\n"
    "    os._exit(1)\n"
    "os.execv(sys.argv[2], sys.argv[2:])\n"
)


class StackFailed(SystemExit):
    """A child process failed or never came up; exits with status 1 printing the message."""

    def __init__(self, message: str) -> None:
        super().__init__(message)
        self.message = message

    def __str__(self) -> str:
        return self.message


@dataclass
class Child:
    """One process of the stack and its log; `role` is "base", "world" or "robot"."""

    name: str
    role: str
    process: subprocess.Popen
    log_path: Path
    log_file: IO[bytes]

    def log_tail(self, lines: int = LOG_TAIL_LINES) -> str:
        self.log_file.flush()
        text = self.log_path.read_text(errors="replace").rstrip("\n").splitlines()
        return "\n".join(f"  | {line}" for line in text[-lines:]) or "  | (no output)"


@dataclass
class Stack:
    """The running children of one run."""

    logs_dir: Path
    children: list[Child] = field(default_factory=list)
    interrupted: threading.Event = field(default_factory=threading.Event)
    """Set (from any thread) to make the next `check()` raise KeyboardInterrupt."""

    def start(self, name: str, role: str, argv: Sequence[str]) -> Child:
        """Start `python argv` as child `name` (its stdout and stderr go to logs/NAME.log)."""
        log_path = self.logs_dir / f"{name}.log"
        log_file = log_path.open("wb")
        command = [sys.executable, *argv]
        if sys.platform.startswith("linux"):
            command = [sys.executable, "-c", _ORPHAN_GUARD, str(os.getpid()), *command]
        try:
            process = subprocess.Popen(
                command, stdin=subprocess.DEVNULL, stdout=log_file, stderr=subprocess.STDOUT,
                start_new_session=True,  # Ctrl-C reaches only us; we stop the children in order
            )
        except BaseException:
            log_file.close()
            raise
        child = Child(name, role, process, log_path, log_file)
        self.children.append(child)
        return child

    def check(self) -> None:
        """Raise if any child has exited (a running stack never loses a process), or
        KeyboardInterrupt once `interrupted` is set."""
        if self.interrupted.is_set():
            raise KeyboardInterrupt
        for child in self.children:
            code = child.process.poll()
            if code is not None:
                raise _failure(child, code)

    def wait_for(self, condition: Callable[[], object], what: str,
                 deadline: float) -> object:
        """Poll `condition` until truthy, failing if a child dies or `deadline` passes."""
        while True:
            self.check()
            result = condition()
            if result:
                return result
            if time.monotonic() >= deadline:
                tails = "\n".join(f"{child.name} ({child.log_path}):\n{child.log_tail(8)}"
                                  for child in self.children)
                raise StackFailed(f"eventstl sim: {what} within {STARTUP_TIMEOUT_S:g} s of "
                                  f"starting\n{tails}")
            time.sleep(POLL_S)

    def stop(self, role: str) -> dict[str, int]:
        """SIGTERM the children of `role` together, SIGKILL those still running after
        STOP_TIMEOUT_S; returns their exit codes."""
        chosen = [child for child in self.children if child.role == role]
        for child in chosen:
            if child.process.poll() is None:
                child.process.send_signal(signal.SIGTERM)
        deadline = time.monotonic() + STOP_TIMEOUT_S
        codes = {}
        for child in chosen:
            try:
                codes[child.name] = child.process.wait(max(0.0, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                child.process.kill()
                codes[child.name] = child.process.wait()
            child.log_file.close()
        return codes

    def stop_all(self, mission_done: bool) -> dict[str, int]:
        """Stop every child; returns their exit codes.

        The robots always stop before the world, whose ptys their shutdown still talks to.
        After a complete run the base station stops first, so its log ends with the mission
        rather than with every robot reported lost; after a failure or Ctrl-C it stops last,
        so the log shows how the robots stopped.
        """
        roles = (ROLE_BASE, ROLE_ROBOT, ROLE_WORLD) if mission_done else (
            ROLE_ROBOT, ROLE_WORLD, ROLE_BASE)
        codes: dict[str, int] = {}
        for role in roles:
            codes.update(self.stop(role))
        return codes


def _failure(child: Child, code: int) -> BaseException:
    """The error for a child that exited on its own: one that refused its input (exit 2) is a
    MissionError, so `eventstl sim` exits 2 as well."""
    how = f"exited with code {code}" if code >= 0 else f"was killed by signal {-code}"
    message = f"{child.name} {how}; the end of {child.log_path}:\n{child.log_tail()}"
    if code == EXIT_BAD_INPUT:
        return MissionError(message)
    return StackFailed(f"eventstl sim: {message}")


def connect_endpoint(listen: str) -> str:
    """Where local clients reach a router listening on `listen` (a wildcard address becomes
    loopback)."""
    for protocol in ("tcp", "tls"):
        for wildcard, loopback in (("0.0.0.0", "127.0.0.1"), ("[::]", "[::1]")):
            head = f"{protocol}/{wildcard}:"
            if listen.startswith(head):
                return f"{protocol}/{loopback}:{listen[len(head):]}"
    return listen


def check_stack_mission(mission: Mission, speed: float) -> None:
    """Refuse what the full stack cannot run, pointing to `--fast`."""
    check_create2_only(mission)
    if speed != 1.0:
        raise MissionError(
            f"--speed {speed:g}: the full stack runs in real time only (the simulated Create 2s, "
            "the robots' control loops and the base station all use the wall clock); "
            "use `eventstl sim --fast` to run faster than real time")


class _AliveRobots:
    """Which robots' liveliness tokens are up (a Zenoh thread adds and removes them)."""

    def __init__(self, session: zenoh.Session, keys: FleetKeys) -> None:
        self._lock = threading.Lock()
        self._alive: set[str] = set()
        self._subscriber = declare_alive_subscriber(session, keys, ROLE_ROBOT, self._on_token)

    def _on_token(self, robot: str, alive: bool) -> None:
        with self._lock:
            if alive:
                self._alive.add(robot)
            else:
                self._alive.discard(robot)

    def alive(self) -> set[str]:
        with self._lock:
            return set(self._alive)


def check_endpoint_free(endpoint: str, security: Security | None = None) -> None:
    """Refuse to start where a Zenoh router already answers: the world and the robots would
    join that other run (its base station or simulation) instead of ours."""
    session = open_client(endpoint, FREE_CHECK_S, security=security)
    if session is None:
        return
    session.close()
    raise MissionError(f"a Zenoh router already answers at {endpoint} (another base station "
                       "or simulation?): stop it, or run on another endpoint with --listen")


def lab_pki(directory: Path, mission: Mission) -> Security:
    """The launcher's Security in the lab PKI `directory`, made there first (with the
    mission's robots, an operator and the world's motion capture) if it has no CA yet."""
    if not (directory / f"{CA_NAME}.pem").exists():
        init_lab(directory, mission.robot_names, operators=[OPERATOR_IDENTITY],
                 mocap=[MOCAP_IDENTITY])
    return Security.from_directory(directory, OPERATOR_IDENTITY)


def _send_due_events(session: zenoh.Session, keys: FleetKeys,
                     schedule: Sequence[ScheduledEvent], next_index: int, t_s: float) -> int:
    """Put every scheduled change due by mission time `t_s` (s); returns the next index."""
    while next_index < len(schedule) and schedule[next_index].t <= t_s:
        for name, value in schedule[next_index].values:
            put_json(session, keys.event(name), "event", event_payload(value))
        next_index += 1
    return next_index


@dataclass
class StackRun:
    """What one full-stack run needs to start its processes and follow the mission."""

    mission_path: str
    mission: Mission
    mcap_path: Path
    ports_path: Path
    listen: str
    keys: FleetKeys
    stack: Stack
    deadline: float  # monotonic s by which everything must be up
    pki_dir: Path | None = None
    """The lab PKI of a secure run (every process then uses TLS and its own certificate)."""
    security: Security | None = None
    """The launcher's own identity in `pki_dir`."""
    foxglove: str | None = None  # the base's --foxglove [HOST:]PORT, None: not served live
    world_args: tuple[str, ...] = ()  # --world PROFILE [--seed N] for the world process
    robot_args: tuple[str, ...] = ()  # e.g. --pose-error STILL MOVING for every robot

    def secure_args(self, identity: str) -> list[str]:
        """The command-line options that make a child connect as `identity`, if secure."""
        if self.pki_dir is None:
            return []
        return ["--secure", str(self.pki_dir), "--identity", identity]

    def client(self, timeout_s: float) -> zenoh.Session | None:
        """A client session of this launcher on the base's router (None if it is not up)."""
        return open_client(self.endpoint, timeout_s, security=self.security)

    @property
    def state_dir(self) -> Path:
        """The base station's estop latch and run journal: the simulation's own, so neither
        a lab's estop nor an earlier simulation's journal reaches it."""
        return self.stack.logs_dir / "base-state"

    @property
    def endpoint(self) -> str:
        return connect_endpoint(self.listen)

    def start_base(self) -> zenoh.Session:
        """Start the base station; returns a client session on its router."""
        duration_s = self.mission.sim.duration_s
        self.stack.start("base", ROLE_BASE, [
            "-m", "eventstl", "base", self.mission_path, "--listen", self.listen,
            "--record", str(self.mcap_path), "--record-truth", "--fleet", self.keys.fleet,
            "--state-dir", str(self.state_dir),
            "--start-delay", f"{START_DELAY_S:g}",
            "--duration", f"{duration_s + RECORD_PAST_END_S + BASE_DURATION_GRACE_S:g}",
            *self.secure_args(ROLE_BASE),
            *(() if self.foxglove is None else ("--foxglove", self.foxglove)),
        ])
        return self.stack.wait_for(lambda: self.client(ROUTER_ATTEMPT_S),
                                   f"the base station did not listen on {self.endpoint}",
                                   self.deadline)

    def start_world_and_robots(self, session: zenoh.Session) -> int:
        """Start the world, then one agent per robot on its pty; returns t0 (Unix ns) once
        every robot's liveliness token is up."""
        served = self.stack.wait_for(lambda: query_mission(session, self.keys),
                                     "the base station did not serve the mission",
                                     self.deadline)
        t0_ns = int(served.t0)
        self.stack.start("world", ROLE_WORLD, [
            "-m", "eventstl.cli.world", "--connect", self.endpoint, "--fleet", self.keys.fleet,
            "--ports", str(self.ports_path), *self.secure_args(MOCAP_IDENTITY), *self.world_args,
        ])
        ports = self.stack.wait_for(lambda: read_ports_file(self.ports_path),
                                    "the world did not create the robots", self.deadline)
        alive = _AliveRobots(session, self.keys)
        for robot in self.mission.robots:
            self.stack.start(f"robot-{robot.name}", ROLE_ROBOT, [
                "-m", "eventstl", "robot", robot.name, "--connect", self.endpoint,
                "--fleet", self.keys.fleet, "--port", ports[robot.name], "--pose", "mocap",
                *self.secure_args(robot.name),
                "--state-dir", str(self.stack.logs_dir),  # the run's own, not the user's
                *self.robot_args,
            ])
        names = set(self.mission.robot_names)
        self.stack.wait_for(lambda: names <= alive.alive(), "not every robot came up",
                            self.deadline)
        return t0_ns

    def follow_mission(self, session: zenoh.Session, t0_ns: int,
                       schedule: Sequence[ScheduledEvent],
                       progress: Callable[[float], None]) -> None:
        """Send the scheduled events at their mission times until the run's end."""
        end_s = self.mission.sim.duration_s + RECORD_PAST_END_S
        next_event = 0
        while True:
            self.stack.check()
            t_s = (time.time_ns() - t0_ns) / 1e9
            # Changes due at t = 0 go out during the start delay (the base holds them), so the
            # first plan already sees them, as in `--fast`.
            next_event = _send_due_events(session, self.keys, schedule, next_event,
                                          max(t_s, 0.0))
            progress(t_s)
            if t_s >= end_s:
                return
            time.sleep(POLL_S)


def run_stack(
    mission_path: str | Path,
    mission: Mission,
    out_dir: str | Path,
    schedule: tuple[ScheduledEvent, ...] | None,
    speed: float = 1.0,
    listen: str | None = None,
    console: Console | None = None,
    fleet: str = DEFAULT_FLEET,
    secure: str | Path | None = None,
    foxglove: str | None = None,
    world_args: tuple[str, ...] = (),
    robot_args: tuple[str, ...] = (),
    world: WorldProfile = IDEAL,
) -> RunOutputs:
    """Run `mission` on the full stack for its sim.duration and write the outputs.

    `schedule` replaces the mission's sim.events (an empty tuple: no events); `listen` is the
    base station's Zenoh endpoint (default tcp/127.0.0.1:7447, so `eventstl event set` from
    another terminal reaches the run). With `secure` (a lab PKI directory, made there if it
    has no CA) every process uses TLS with its own certificate, the base enforces access
    control, and `listen` defaults to tls/127.0.0.1:7447; `foxglove` ([HOST:]PORT) has the base
    serve the run live to Foxglove. `world_args` (`--world PROFILE`, `--seed N`) go to the
    world process, `robot_args` to every robot's agent; the scheduled events reach the base
    over `world`'s network (the agents apply it to plans and states themselves, given
    `--sim-world` in `robot_args`). Raises MissionError for what the stack
    cannot run (or a child that refused its input), StackFailed (exit 1) when a process fails,
    KeyboardInterrupt for Ctrl-C before every robot had reported (nothing to judge).
    """
    check_stack_mission(mission, speed)
    console = console if console is not None else Console(stderr=True)
    out_dir = Path(out_dir)
    logs_dir = out_dir / "logs"
    logs_dir.mkdir(parents=True, exist_ok=True)
    pki_dir = None if secure is None else Path(secure)
    security = None if pki_dir is None else lab_pki(pki_dir, mission)
    default_listen = DEFAULT_ENDPOINT if security is None else DEFAULT_SECURE_ENDPOINT
    run = StackRun(str(mission_path), mission, out_dir / "run.mcap", logs_dir / "ports.json",
                   listen or default_listen, FleetKeys(fleet), Stack(logs_dir),
                   time.monotonic() + STARTUP_TIMEOUT_S, pki_dir, security, foxglove,
                   world_args, robot_args)
    check_endpoint_free(run.endpoint, security)
    run.mcap_path.unlink(missing_ok=True)
    shutil.rmtree(run.state_dir, ignore_errors=True)  # each simulation is a new run
    run.ports_path.unlink(missing_ok=True)
    schedule = tuple(sorted(mission.sim.events if schedule is None else schedule,
                            key=lambda event: event.t))
    arriving = delayed_schedule(schedule, world.network,
                                np.random.default_rng([world.seed, EVENTS_STREAM]))
    duration_s = mission.sim.duration_s
    started_s = time.monotonic()
    mission_done = False
    ready_t_s = None
    # SIGINT and SIGTERM unwind the launcher like Ctrl-C, at its next poll, so the children
    # are stopped in order and the outputs cover what ran; one during the final stop is
    # honoured once the children are gone.
    with Termination() as termination, RunProgress(console, "sim", duration_s) as progress:
        termination.on_request(run.stack.interrupted.set)
        termination.on_request(lambda: console.print(
            "interrupted: stopping the stack, then writing the outputs of what ran",
            markup=False, highlight=False))
        progress.stage("starting the stack")
        try:
            session = run.start_base()
            if foxglove is not None:
                console.print(f"Foxglove: the base station serves the run on {foxglove} "
                              f"(its URL is in {logs_dir / 'base.log'})", highlight=False)
            try:
                t0_ns = run.start_world_and_robots(session)
                ready_t_s = (time.time_ns() - t0_ns) / 1e9
                if ready_t_s > 0.0:
                    console.print(f"[yellow]warning:[/] the robots came up {ready_t_s:.1f} s "
                                  "after the mission started (a slow or busy machine)")
                progress.stage("mission")
                run.follow_mission(session, t0_ns, arriving, progress.update)
                mission_done = True
            finally:
                session.close()
        except KeyboardInterrupt:
            if not run.stack.interrupted.is_set():
                raise
        finally:
            codes = run.stack.stop_all(mission_done)
    interrupted = run.stack.interrupted.is_set()
    extra = {
        "simulator": "stack",
        "interrupted": interrupted,
        "duration_s": duration_s,
        "rate_hz": mission.sim.rate_hz,
        "endpoint": run.listen,
        "secure": pki_dir is not None,
        "robots_ready_t_s": ready_t_s,
        "wall_time_s": time.monotonic() - started_s,
        "exit_codes": codes,
        "logs": str(logs_dir),
        "events": [{"t": event.t, **dict(event.values)} for event in schedule],
    }
    try:
        return write_outputs(out_dir, run.mcap_path, extra)
    except MissionError:
        if interrupted:  # stopped before every robot had reported: nothing to judge
            raise KeyboardInterrupt from None
        raise

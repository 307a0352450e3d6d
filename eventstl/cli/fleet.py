"""Fleet commands over Zenoh: `base`, `robot`, `event set|clear`, `estop`, `resume`, `status`.

Each subcommand is one `_add_*` function (its arguments) and one `run_*` function (what it
does, returning the exit code). `base` is the Zenoh router and base station of a run; the
others connect as Zenoh clients to `--connect` (the base station or a router) and use the keys
of `--fleet`. `base` and `robot` are long-running: SIGINT or SIGTERM ends them cleanly.
"""

from __future__ import annotations

import argparse
import logging
import os
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import zenoh

from eventstl.cli.confirm import Watch, send_and_confirm
from eventstl.cli.console_state import estop_origin
from eventstl.cli.endpoints import CONNECT_ENDPOINT, LISTEN_ENDPOINT
from eventstl.cli.numbers import ANGLE_RAD, POSITION_M, SEED, TIMEOUT_S, number_in
from eventstl.cli.ports import check_serial_device
from eventstl.cli.security import (
    add_security_options,
    connection_watch,
    operator_name,
    router_security,
    security_from_args,
)
from eventstl.drivers.calibration import WheelCalibration
from eventstl.feedback import VIOLATION_KINDS, FeedbackKind, Severity
from eventstl.onboard.limits import (
    DEFAULT_RATE_HZ,
    DEFAULT_SKEW_LIMIT_S,
    MAX_RATE_HZ,
    MAX_WHEEL_ACCEL_M_S2,
    MAX_WHEEL_LAG_S,
    MIN_RATE_HZ,
    POSE_SOURCES,
)
from eventstl.signals import Termination
from eventstl.spec.errors import MissionError
from eventstl.spec.limits import MAX_SIM_RATE_HZ
from eventstl.wire.identity import BASE_IDENTITY, OPERATOR_IDENTITY
from eventstl.wire.keys import (
    DEFAULT_ENDPOINT,
    DEFAULT_FLEET,
    DEFAULT_SECURE_ENDPOINT,
    FleetKeys,
    check_chunk,
)
from eventstl.wire.messages import (
    DropCounter,
    EstopStatePayload,
    EventsPayload,
    FeedbackPayload,
    PlanPayload,
    RobotStatePayload,
    estop_payload,
    event_payload,
    set_pose_payload,
)
from eventstl.wire.session import (
    Security,
    ZenohUnavailable,
    declare_json_subscriber,
    fetch_mission,
    open_client,
    open_session,
)
from eventstl.wire.watch import declare_fleet_watch

if TYPE_CHECKING:  # rich is imported by `status` only: every other command starts faster
    from rich.console import Group
    from rich.table import Table

DEFAULT_TIMEOUT_S = 3.0
DEFAULT_STATUS_WINDOW_S = 1.5
STATUS_REFRESH_S = 0.25
DEFAULT_PORT = "/dev/ttyUSB0"
LEASE_MS = 1000
"""Zenoh lease of the base and the robots: a frozen process (or a dead link) is noticed in
about 1 s, not Zenoh's 10 s. The end-to-end fleet tests (tests/test_e2e_fleet.py) ran the
commands with this lease, so deploy/zenoh-*.json5 set the same 1000 ms: the lab then behaves
as tested. Shorter would report Wi-Fi hiccups as lost robots."""
MAX_DURATION_S = 1e7
"""The longest `base --duration`: about 4 months of mission time."""
MAX_START_DELAY_S = 3600.0
ROUTER_RETRY_S = 1.0
"""How long a robot waits for its router per attempt, between checks for Ctrl-C."""


def add_connect_option(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--connect", metavar="EP", type=CONNECT_ENDPOINT, default=None,
        help=f"Zenoh endpoint of the base station or a router (default {DEFAULT_ENDPOINT}, "
        f"with --secure {DEFAULT_SECURE_ENDPOINT})",
    )


def add_fleet_option(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--fleet", metavar="NAME", default=DEFAULT_FLEET,
        help=f"fleet name, the second chunk of every key (default {DEFAULT_FLEET!r})",
    )


def add_foxglove_option(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--foxglove", metavar="[HOST:]PORT", default=None,
        help="serve the run live to Foxglove (WebSocket) on HOST:PORT (HOST default "
        "127.0.0.1; 0.0.0.0 for every interface; PORT 0 picks one); default off",
    )


def add_timeout_option(parser: argparse.ArgumentParser, also: str = "") -> None:
    parser.add_argument(
        "--timeout", metavar="S", type=TIMEOUT_S, default=DEFAULT_TIMEOUT_S,
        help=f"seconds to wait for a Zenoh router to answer{also} "
        f"(default {DEFAULT_TIMEOUT_S:g})",
    )


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    _add_base(subparsers)
    _add_robot(subparsers)
    _add_robot_stop(subparsers)
    _add_pose(subparsers)
    _add_event(subparsers)
    _add_stop(subparsers, "estop", stop=True, help_text="stop every robot of the fleet now")
    _add_stop(subparsers, "resume", stop=False, help_text="release an estop")
    _add_status(subparsers)


def _log_to_stderr(name: str) -> None:
    """Show the long-running commands' log (joins, losses, feedback) on stderr."""
    logger = logging.getLogger("eventstl")
    if not logger.handlers:
        handler = logging.StreamHandler(sys.stderr)
        handler.setFormatter(logging.Formatter(f"%(asctime)s {name}: %(message)s", "%H:%M:%S"))
        logger.addHandler(handler)
        logger.setLevel(logging.INFO)


# --- base ----------------------------------------------------------------------------------------


def _add_base(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "base", help="the base station: Zenoh router, automaton, plan broadcast, recorder",
        description="Run MISSION's base station: a Zenoh router that serves the mission "
        "(with t0, the mission start in Unix ns) on eventstl/FLEET/mission, holds the "
        "environment events put on event/NAME, follows the robots (liveliness and "
        "robot/ID/state), ticks the automaton and publishes plan (>= 5 Hz heartbeat), events "
        "and feedback. Every process computes mission time as its Unix time minus t0, so the "
        "machines' clocks must be synchronised (chrony or NTP); a robot whose mission time "
        "strays more than 0.25 s gets a clock_skew feedback. The fleet's estop latch and "
        "the journal of the run in progress live in --state-dir: a base station restarted "
        "after a crash with the same mission continues the run (same t0, events, automaton "
        "state, obligations; the log goes on in RUN.seg1.mcap, ...) and comes back estopped "
        "if the fleet was. Runs until Ctrl-C/SIGTERM or --duration (either ends the run); "
        "exit 0.",
    )
    parser.add_argument("mission", metavar="MISSION", help="mission file (YAML)")
    parser.add_argument(
        "--listen", metavar="EP", type=LISTEN_ENDPOINT, default=None,
        help=f"Zenoh endpoint to listen on (default {DEFAULT_ENDPOINT}, with --secure "
        f"{DEFAULT_SECURE_ENDPOINT})",
    )
    parser.add_argument("--config", metavar="FILE", default=None,
                        help="Zenoh JSON5 config file; --listen and --secure, if given, "
                        "override its settings")
    parser.add_argument("--record", metavar="FILE", default=None,
                        help="write the run log (MCAP) to FILE, for verify and plot")
    parser.add_argument(
        "--state-dir", metavar="DIR", default=None,
        help="where the estop latch (estop.json) and the run journal (run.json) are kept "
        "(default $XDG_STATE_HOME/eventstl/FLEET, i.e. ~/.local/state/eventstl/FLEET)")
    add_foxglove_option(parser)
    parser.add_argument("--record-truth", action="store_true",
                        help="simulations only: also log the world's true poses (sim/*/truth)")
    add_fleet_option(parser)
    add_security_options(parser, BASE_IDENTITY)
    parser.add_argument("--rate", metavar="HZ", default=None,
                        type=number_in(0.0, MAX_SIM_RATE_HZ, "Hz", above_low=True),
                        help="planner rate (default: the mission's sim.rate_hz)")
    parser.add_argument("--duration", metavar="S", type=number_in(0.0, MAX_DURATION_S, "s"),
                        default=None,
                        help="stop after S s of mission time (default: run until stopped)")
    parser.add_argument(
        "--start-delay", metavar="S", type=number_in(0.0, MAX_START_DELAY_S, "s"), default=0.0,
        help="mission time 0 is S s after start: the mission is served at once, the plan "
        "only from t=0, so robots that come up meanwhile start together (default 0)",
    )
    parser.set_defaults(run=run_base)


def _build_automata(mission: Any, abstraction: Any) -> tuple[Any, list[str]]:
    """The mission's automata and a few lines on what the base station is about to run, with
    the a-priori warnings. Run in a child process (`run_in_child`): Spot holds the GIL while
    it works, deaf to Ctrl-C."""
    from eventstl.base_station.apriori import apriori_feedback
    from eventstl.base_station.automaton import build_product

    started_s = time.perf_counter()
    automaton = build_product(abstraction)
    build_s = time.perf_counter() - started_s
    robots = ", ".join(f"{robot.name} ({robot.model})" for robot in mission.robots)
    lines = [
        f"mission {mission.name}: robots {robots}; events {', '.join(mission.events) or 'none'}; "
        f"{len(mission.spec.items)} items, {len(abstraction.propositions)} propositions",
        f"automata: {len(automaton.components)} components, "
        f"{automaton.num_states} states, {automaton.num_edges} edges "
        f"(built in {build_s:.2f} s)",
    ]
    feedback = apriori_feedback(mission, abstraction, automaton)
    warnings = [entry for entry in feedback if entry.severity == Severity.WARNING]
    lines.append(f"a-priori feedback: {len(warnings)} warning(s), "
                 f"{len(feedback) - len(warnings)} note(s) (details: eventstl check)")
    lines.extend(f"  warning [{entry.kind}]: {entry.message}" for entry in warnings)
    return automaton, lines


def run_base(args: argparse.Namespace) -> int:
    from eventstl.base_station.core import CompiledMission
    from eventstl.base_station.foxglove_out import FoxgloveLive, FoxgloveTee, parse_address
    from eventstl.base_station.journal import FleetState, default_state_dir
    from eventstl.base_station.recorder import RunRecorder, next_segment_path
    from eventstl.base_station.scene import SceneFeed
    from eventstl.base_station.station import BaseStation
    from eventstl.cli.interruptible import run_in_child  # multiprocessing: the base's only
    from eventstl.spec.abstraction import abstract
    from eventstl.spec.mission import load_mission

    keys = FleetKeys(args.fleet)
    security = security_from_args(args, BASE_IDENTITY, endpoint_attr="listen")
    foxglove_address = None if args.foxglove is None else parse_address(args.foxglove)
    mission = load_mission(args.mission)
    if security is not None:
        security = router_security(security, args.secure, keys, mission)
    abstraction = abstract(mission)
    # In a child process, so Ctrl-C ends a long build at once (nothing is written before it).
    automaton, summary = run_in_child(_build_automata, mission, abstraction)
    compiled = CompiledMission(mission, abstraction, automaton)
    for line in summary:
        sys.stderr.write(line + "\n")
    _log_to_stderr("base")
    zenoh.try_init_log_from_env()  # Zenoh's own log on stdout, only if RUST_LOG asks for it
    fleet_state = FleetState(args.state_dir or default_state_dir(args.fleet))
    try:
        fleet_state.prepare()
    except OSError as error:
        raise MissionError(f"cannot use the state directory: {error.strerror}",
                           str(fleet_state.directory)) from None
    core, run_log, note = _continued_run(compiled, fleet_state)
    if note is not None:
        sys.stderr.write(f"eventstl base: {note}\n")
    if args.record is not None and run_log is None:
        run_log = os.path.abspath(args.record)  # journaled: a restart may run elsewhere
    listen = args.listen  # security_from_args has filled in the default
    try:
        session = open_session("router", listen=listen, config_file=args.config,
                               lease_ms=LEASE_MS, security=security)
    except ZenohUnavailable as error:
        where = args.config or listen
        sys.stderr.write(f"eventstl base: cannot listen on {where}: {error}\n")
        return 1
    recorder = live = payload_log = None
    with session, Termination() as termination, connection_watch(session, security):
        if foxglove_address is not None:
            try:
                live = FoxgloveLive(*foxglove_address)
            except RuntimeError as error:
                sys.stderr.write(f"eventstl base: cannot serve Foxglove on "
                                 f"{args.foxglove}: {error}\n")
                return 1
            sys.stderr.write(f"Foxglove live on {live.url} (Foxglove: Open connection > "
                             f"Foxglove WebSocket; or open {live.app_url})\n")
        if args.record is not None:
            record_path = run_log if core is None else next_segment_path(run_log)
            try:
                recorder = RunRecorder(record_path)
            except OSError as error:
                if live is not None:
                    live.close()
                raise MissionError(f"cannot write the run log: {error.strerror}",
                                   str(record_path)) from None
        if recorder is not None or live is not None:
            payload_log = FoxgloveTee(SceneFeed(compiled), recorder, live)
        try:
            violations: list[FeedbackPayload] = []

            def note_violation(record: FeedbackPayload) -> None:
                if record.kind in VIOLATION_KINDS:
                    violations.append(record)

            station = BaseStation(session, compiled, keys=keys, rate_hz=args.rate,
                                  recorder=payload_log, start_delay_s=args.start_delay,
                                  on_feedback=note_violation, fleet_state=fleet_state,
                                  core=core, run_log=None if recorder is None else run_log,
                                  record_truth=args.record_truth)
            with station:
                termination.on_request(station.stop)
                sys.stderr.write(
                    f"base station of fleet {args.fleet!r} on {args.config or listen}: "
                    f"t0 = {station.t0_ns} ns, planning at {station.rate_hz:g} Hz"
                    + (f" for {args.duration:g} s" if args.duration is not None else "")
                    + (", continuing the journaled run" if station.continued else "")
                    + ("" if recorder is None else f", recording to {recorder.path}")
                    + "; Ctrl-C stops\n")
                station.run(args.duration)
                station.end_run()
        finally:
            if payload_log is not None:
                payload_log.close()
    if station.drops.total:
        sys.stderr.write(station.drops.summary() + "\n")
    if violations:
        items = sorted({item for record in violations for item in record.items})
        sys.stderr.write(f"the run violated {', '.join(items) or 'the spec'}\n")
        return 1
    return 0


def _continued_run(compiled: Any, fleet_state: Any) -> tuple[Any, str | None, str | None]:
    """The restored core of the journaled run of this mission (None for a new run), the
    first segment of its log (None if none), and a line for the operator on what was found.

    A continued run's log goes on beside its first segment, whatever --record says now (a
    systemd unit names each start's log after the time)."""
    from eventstl.base_station.core import BaseStationCore
    from eventstl.base_station.journal import mission_digest

    journal, note = fleet_state.open_run(mission_digest(compiled.mission.source_text))
    if journal is None:
        return None, None, note
    core = BaseStationCore(compiled, journal.t0_ns)
    try:
        core.restore(journal.core)
    except ValueError as error:
        return None, None, (f"{fleet_state.run_path}: cannot continue the run ({error}): "
                            "starting a new run")
    age_s = (time.time_ns() - journal.t0_ns) / 1e9
    # Only an existing first segment is continued (beside it, never over it); otherwise the
    # log starts where --record says.
    run_log = journal.run_log
    if run_log is not None and not Path(run_log).is_file():
        run_log = None
    return core, run_log, (
        f"continuing the run journaled in {fleet_state.run_path} (t0 = {journal.t0_ns} ns, "
        f"mission time {age_s:.1f} s)")


# --- robot ---------------------------------------------------------------------------------------


def _add_robot(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "robot", help="one onboard agent: fetches the mission, drives its Create 2",
        description="Run robot ID's onboard agent: open the Create 2 on --port, stop its "
        "wheels and start the deadman watchdog (a process of its own that stops the wheels "
        "within 0.15 s if this agent dies or hangs), then wait for the Zenoh router and the "
        "base station, fetch the mission and drive the robot with the CBF "
        "controller at --rate, publishing robot/ID/state. The wheels stop when the plan "
        "heartbeat is missing for 0.4 s or the base station goes, on estop (until resume), "
        "and on a bump, cliff or wheel drop (until it clears). When a base station comes back "
        "(restarted: a new run), the agent asks for its mission again: the same mission is "
        "followed from the new run's t0; another mission keeps the robot stopped until the "
        "agent is restarted. Mission time is Unix time "
        "minus the mission's t0: keep the clocks synchronised (chrony or NTP); the robot holds "
        "while its clock is off the base station's by more than --skew-limit. Ctrl-C/SIGTERM "
        "stops the wheels and leaves the robot in Passive; exit 0. Exit 2 for a robot the "
        "mission does not have, or one that is not a Create 2.",
    )
    parser.add_argument("id", metavar="ID", help="robot name in the mission")
    add_connect_option(parser)
    parser.add_argument("--config", metavar="FILE", default=None,
                        help="Zenoh JSON5 config file; --connect and --secure, if given, "
                        "override its settings")
    add_fleet_option(parser)
    add_security_options(parser, "the robot id")
    parser.add_argument("--port", metavar="DEV", default=DEFAULT_PORT,
                        help=f"the Create 2's serial port (default {DEFAULT_PORT})")
    parser.add_argument("--pose", choices=POSE_SOURCES, default="odometry",
                        help="where the pose comes from: wheel encoders, or motion capture on "
                        "eventstl/FLEET/mocap/ID (default odometry)")
    parser.add_argument(
        "--rate", metavar="HZ", type=float, default=DEFAULT_RATE_HZ,
        help=f"control rate, {MIN_RATE_HZ:g} to {MAX_RATE_HZ:g} Hz (default {DEFAULT_RATE_HZ:g})",
    )
    parser.add_argument("--mode", choices=("safe", "full"), default="safe",
                        help="OI mode: safe (the firmware stops at cliffs and wheel drops) or "
                        "full (no firmware trips; eventstl still stops) (default safe)")
    parser.add_argument("--brc", choices=("none", "rts", "dtr"), default="none",
                        help="the modem line the cable wires to the Create 2's BRC pin, if "
                        "any: pulsed to wake a sleeping robot and, in Passive mode, every "
                        "minute so it never falls asleep (default none)")
    parser.add_argument("--state-dir", metavar="DIR", default=None,
                        help="where the agent notes the run it joined, so that a restart "
                        "during that run knows its odometry pose is lost (default "
                        "$STATE_DIRECTORY, $XDG_STATE_HOME/eventstl or ~/.local/state/eventstl)")
    parser.add_argument("--skew-limit", metavar="S", type=float, default=DEFAULT_SKEW_LIMIT_S,
                        help="hold the wheels while the mission clock is off the base "
                        "station's by more than this (warning above 0.02 s) "
                        f"(default {DEFAULT_SKEW_LIMIT_S:g})")
    parser.add_argument("--wheel-calibration", metavar=("RIGHT", "LEFT", "WHEELBASE_M"),
                        nargs=3, type=float, default=None,
                        help="per-wheel scales and effective wheelbase from `eventstl "
                        "calibrate` (default: nominal, 1 1 0.235)")
    parser.add_argument("--pose-error", metavar=("STILL_M", "MOVING_M"), nargs=2, type=float,
                        default=None,
                        help="bounds on pose error: goals are reached STILL_M further inside, "
                        "separations and regions kept MOVING_M further (default 0 0)")
    parser.add_argument("--wheel-accel", metavar="M_S2", type=float, default=None,
                        help="largest wheel acceleration, m/s^2: each command stays within "
                        "what the wheels reach from the last one (measure your robots; "
                        "default: no limit)")
    parser.add_argument("--wheel-lag", metavar="S", type=float, default=0.0,
                        help="the wheels' first-order motor time constant, s: a motion-capture "
                        "fix is predicted forward with the lagged wheel speeds (default 0)")
    parser.add_argument("--forward-only", action="store_true",
                        help="never back up to a goal behind (turn round instead): the Create "
                        "2's cliff sensors and bumper are at the front")
    parser.add_argument("--sim-world", metavar="PROFILE", default=None,
                        help="simulation only (`eventstl sim` passes it): plans and states "
                        "cross the profile's network, the clock is off by its offset")
    parser.add_argument("--sim-seed", metavar="N", type=SEED, default=None,
                        help="simulation only: the seed of --sim-world's draws")
    parser.set_defaults(run=run_robot)


def _wait_for_router(endpoint: str, termination: Termination, config: str | None = None,
                     security: Security | None = None) -> zenoh.Session | None:
    """A client session on `endpoint` (or as the Zenoh `config` file says), retrying until a
    router answers; None on Ctrl-C."""
    said = False
    while not termination.requested.is_set():
        session = open_client(endpoint, ROUTER_RETRY_S, config_file=config, lease_ms=LEASE_MS,
                              security=security)
        if session is not None:
            return session
        if not said:
            refused = "" if security is None else " (or one that refuses this certificate)"
            sys.stderr.write(f"waiting for a Zenoh router at {config or endpoint}{refused}...\n")
            said = True
    return None


def wheel_calibration(values: list[float] | None) -> WheelCalibration | None:
    """--wheel-calibration RIGHT LEFT WHEELBASE_M, checked."""
    if values is None:
        return None
    try:
        return WheelCalibration(*values)
    except ValueError as error:
        raise MissionError(f"--wheel-calibration: {error}") from None


def run_robot(args: argparse.Namespace) -> int:
    """Start-up order: the port first (wheels stopped, the deadman watchdog holding them), then
    Zenoh and the mission, so a restarted agent never lets a moving robot move on while it
    waits for a router or a base station."""
    from eventstl.drivers.create2 import (
        BrcLine,
        BrcUnavailable,
        Create2Driver,
        RobotDisconnected,
        RobotNotAnswering,
        RobotTripped,
    )
    from eventstl.drivers.deadman import Deadman, DeadmanError, timeout_for_rate
    from eventstl.onboard.agent import RobotAgent, robot_mission
    from eventstl.onboard.journal import RunJournal, default_state_dir
    from eventstl.onboard.margins import PoseErrorBounds

    robot_id = check_chunk(args.id, "robot id")
    calibration = wheel_calibration(args.wheel_calibration)
    try:
        pose_error = None if args.pose_error is None else PoseErrorBounds(*args.pose_error)
    except ValueError as error:
        raise MissionError(f"--pose-error: {error}") from None
    if not MIN_RATE_HZ <= args.rate <= MAX_RATE_HZ:
        raise MissionError(f"--rate must be within {MIN_RATE_HZ:g}..{MAX_RATE_HZ:g} Hz, "
                           f"got {args.rate:g}")
    if args.wheel_accel is not None and not 0.0 < args.wheel_accel <= MAX_WHEEL_ACCEL_M_S2:
        raise MissionError(f"--wheel-accel must be in (0, {MAX_WHEEL_ACCEL_M_S2:g}] m/s^2, "
                           f"got {args.wheel_accel:g}")
    if not 0.0 <= args.wheel_lag <= MAX_WHEEL_LAG_S:
        raise MissionError(f"--wheel-lag must be in [0, {MAX_WHEEL_LAG_S:g}] s, "
                           f"got {args.wheel_lag:g}")
    stage, clock_offset_s = None, 0.0
    if args.sim_world is not None:
        from eventstl.sim.disturbances import simulated_agent_link
        from eventstl.sim.profiles import resolve_profile

        stage, clock_offset_s = simulated_agent_link(
            resolve_profile(args.sim_world, args.sim_seed), robot_id)
    if not args.skew_limit > 0.0:
        raise MissionError(f"--skew-limit must be a positive number of s, got {args.skew_limit:g}")
    keys = FleetKeys(args.fleet)
    security = security_from_args(args, robot_id)
    journal = RunJournal(args.state_dir or default_state_dir(), args.fleet, robot_id)
    check_serial_device(args.port)
    driver = Create2Driver(args.port, args.mode, frame_wait_s=0.0, not_answering_after_s=0.5,
                           connect_timeout_s=1.0, calibration=calibration,
                           brc=BrcLine(args.brc))
    try:
        driver.connect()
        driver.stop()
    except RobotDisconnected as error:
        raise MissionError(f"cannot open the Create 2: {error}", args.port) from None
    except BrcUnavailable as error:
        driver.shutdown()
        raise MissionError(f"--brc {args.brc}: {error}", args.port) from None
    except (RobotNotAnswering, RobotTripped) as error:
        driver.shutdown()
        sys.stderr.write(f"eventstl robot: the Create 2 on {args.port} is not ready: "
                         f"{error}\n")
        return 1
    try:
        deadman = Deadman.start(args.port, timeout_for_rate(args.rate))
    except DeadmanError as error:
        driver.shutdown()
        sys.stderr.write(f"eventstl robot: {error}\n")
        return 1
    agent = None
    try:
        with Termination() as termination:
            session = _wait_for_router(args.connect, termination, args.config, security)
            if session is None:
                return 0
            with session:
                payload = fetch_mission(
                    session, keys, termination.requested,
                    on_wait=lambda: sys.stderr.write(
                        f"waiting for the base station (nothing answers {keys.mission} "
                        "yet)...\n"),
                )
                if payload is None:
                    return 0
                mission = robot_mission(payload, robot_id)
                driver.set_pose(*mission.robot(robot_id).start)
                _log_to_stderr(f"robot {robot_id}")
                # A simulated clock offset o: this robot's mission time is t + o.
                t0_ns = payload.t0 - round(clock_offset_s * 1e9)
                agent = RobotAgent(session, mission, t0_ns, robot_id, driver, keys=keys,
                                   rate_hz=args.rate, pose_source=args.pose, deadman=deadman,
                                   journal=journal, skew_limit_s=args.skew_limit,
                                   pose_error=pose_error, wheel_accel_m_s2=args.wheel_accel,
                                   motor_lag_s=args.wheel_lag,
                                   reverse=not args.forward_only,
                                   network=None if stage is None else stage.delayed)
                termination.on_request(agent.stop)
                sys.stderr.write(
                    f"robot {robot_id} of mission {mission.name!r} on {args.port} ({args.mode} "
                    f"mode, pose from {args.pose}), controlling at {args.rate:g} Hz; deadman "
                    f"{deadman.timeout_s:g} s (pid {deadman.pid}); Ctrl-C stops\n")
                try:
                    agent.run()
                finally:
                    agent.close()
                    if stage is not None:
                        stage.close()
    finally:
        if agent is None:
            driver.shutdown()
            deadman.close()
    if agent.drops.total:
        sys.stderr.write(agent.drops.summary() + "\n")
    return 0


# --- robot-stop --------------------------------------------------------------------------------


def _add_robot_stop(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "robot-stop", help="stop a Create 2's wheels on its serial port (no Zenoh)",
        description="Open the Create 2's serial port, send Drive Direct (0, 0) and Start "
        "(Passive: drive commands are ignored until a mode is entered). For systemd's "
        "ExecStopPost= after the agent's processes are gone, or by hand. Exit 2 if the port "
        "cannot be opened or written.",
    )
    parser.add_argument("--port", metavar="DEV", default=DEFAULT_PORT,
                        help=f"the Create 2's serial port (default {DEFAULT_PORT})")
    parser.set_defaults(run=run_robot_stop)


def run_robot_stop(args: argparse.Namespace) -> int:
    import serial

    from eventstl.drivers.deadman import stop_wheels

    check_serial_device(args.port)
    try:
        stop_wheels(args.port)
    except (serial.SerialException, OSError) as error:
        raise MissionError(f"cannot stop the Create 2: {error}", args.port) from None
    sys.stderr.write(f"stopped the Create 2 on {args.port} (wheels 0, Passive)\n")
    return 0


# --- event set / clear -------------------------------------------------------------------------


def _add_event(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "event", help="set or clear an environment event",
        description="Set or clear an environment event of the running mission. The event is "
        "put on eventstl/FLEET/event/NAME; the command then waits until the base station's "
        "events broadcast shows the new value.",
    )
    actions = parser.add_subparsers(dest="event_action", metavar="ACTION", required=True)
    for action, value in (("set", True), ("clear", False)):
        action_parser = actions.add_parser(
            action, help=f"make event NAME {str(value).lower()}",
            description=f"Make environment event NAME {str(value).lower()} and wait for the "
            "base station to confirm it. Exit 0 when confirmed, 1 when no base station "
            "confirmed it in time.",
        )
        action_parser.add_argument("name", metavar="NAME", help="event name from the mission")
        add_connect_option(action_parser)
        add_fleet_option(action_parser)
        add_security_options(action_parser, OPERATOR_IDENTITY)
        add_timeout_option(action_parser, ", and then for the base station to confirm")
        action_parser.set_defaults(run=run_event, event_value=value)


class _EventConfirmation:
    """Watches the base station's `events` broadcasts for one event reaching one value."""

    def __init__(self, name: str, value: bool) -> None:
        self.name = name
        self.value = value
        self.done = threading.Event()
        self.heard_base = False
        self.base_events: tuple[str, ...] | None = None
        self.confirmed_at_s: float | None = None

    def on_events(self, _key: str, payload: EventsPayload) -> None:
        self.heard_base = True
        values = payload.values
        if self.name not in values:
            self.base_events = tuple(sorted(values))
            self.done.set()
        elif values[self.name] == self.value:
            self.confirmed_at_s = payload.t
            self.done.set()


def run_event(args: argparse.Namespace) -> int:
    keys = FleetKeys(args.fleet)
    value = bool(args.event_value)
    shown = f"{args.name}={str(value).lower()}"
    watch = _EventConfirmation(args.name, value)
    sent = send_and_confirm(args, shown, keys.event(args.name), "event", event_payload(value),
                            [Watch(keys.events, "events", watch.on_events)], watch.done)
    if sent is None:
        return 1
    if watch.confirmed_at_s is not None:
        sys.stdout.write(f"{shown} (confirmed by the base station at mission time "
                         f"{watch.confirmed_at_s:.2f} s)\n")
        return 0
    if watch.base_events is not None:
        known = ", ".join(watch.base_events) or "none"
        raise MissionError(f"the base station at {args.connect} has no event {args.name!r} "
                           f"(its events: {known})")
    how = "was sent" if sent else f"not sent: nothing subscribes to {keys.event(args.name)}"
    if watch.heard_base:
        sys.stderr.write(f"the base station at {args.connect} did not confirm {shown} "
                         f"within {args.timeout:g} s ({how})\n")
    else:
        sys.stderr.write(f"no base station answered at {args.connect} within "
                         f"{args.timeout:g} s ({shown} {how})\n")
    return 1


# --- estop / resume ----------------------------------------------------------------------------


def _add_stop(subparsers: argparse._SubParsersAction, name: str, stop: bool,
              help_text: str) -> None:
    parser = subparsers.add_parser(
        name, help=help_text,
        description=f"{help_text[0].upper()}{help_text[1:]}: puts "
        f'{{"v": 1, "stop": {str(stop).lower()}, "by": NAME}} on eventstl/FLEET/estop and '
        "waits for the base station's broadcast (eventstl/FLEET/estop/state) to confirm it. "
        "Exit 0 when confirmed, 1 when no base station confirmed it within --timeout (the "
        "robots still act on the command itself).",
    )
    add_connect_option(parser)
    add_fleet_option(parser)
    add_security_options(parser, OPERATOR_IDENTITY)
    add_timeout_option(parser)
    parser.set_defaults(run=run_stop, stop=stop)


def run_stop(args: argparse.Namespace) -> int:
    keys = FleetKeys(args.fleet)
    what = "estop" if args.stop else "resume"
    confirmed = threading.Event()

    def on_estop_state(_key: str, payload: EstopStatePayload) -> None:
        if payload.stop == args.stop:
            confirmed.set()

    sent = send_and_confirm(args, what, keys.estop, "estop",
                            estop_payload(args.stop, operator_name(args, OPERATOR_IDENTITY)),
                            [Watch(keys.estop_state, "estop_state", on_estop_state)], confirmed)
    if sent is None:
        return 1
    if not sent:
        sys.stderr.write(f"nothing subscribes to {keys.estop} at {args.connect} (no base station "
                         f"or robot of fleet {args.fleet!r}?): {what} not sent\n")
        return 1
    sent_text = f"{what} sent to fleet {args.fleet!r} at {args.connect}"
    if not confirmed.is_set():
        sys.stderr.write(f"{sent_text}, but no base station confirmed it within "
                         f"{args.timeout:g} s (is the base station running?)\n")
        return 1
    sys.stdout.write(f"{sent_text}, confirmed by the base station\n")
    return 0


# --- pose --------------------------------------------------------------------------------------


def _add_pose(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "pose", help="tell a robot on odometry its measured pose",
        description="Tell robot ID (an agent with --pose odometry) its pose, as measured in "
        "the mission's frame: its odometry continues from it, and a robot whose pose was "
        "unknown (its agent restarted during the run, or its serial link re-connected) may "
        "drive again. Puts the pose on eventstl/FLEET/robot/ID/pose and waits for the robot's "
        "`pose_set` feedback. Exit 0 when confirmed, 1 when the robot did not confirm in time.",
    )
    parser.add_argument("id", metavar="ID", help="robot name in the mission")
    for name, unit, kind in (("x", "m", POSITION_M), ("y", "m", POSITION_M),
                             ("theta", "rad", ANGLE_RAD)):
        parser.add_argument(name, metavar=name.upper(), type=kind, help=f"{name} ({unit})")
    add_connect_option(parser)
    add_fleet_option(parser)
    add_security_options(parser, OPERATOR_IDENTITY)
    add_timeout_option(parser, ", and then for the robot to confirm")
    parser.set_defaults(run=run_pose)


def run_pose(args: argparse.Namespace) -> int:
    robot_id = check_chunk(args.id, "robot id")
    keys = FleetKeys(args.fleet)
    confirmed = threading.Event()

    def on_feedback(_key: str, payload: FeedbackPayload) -> None:
        if payload.kind == FeedbackKind.POSE_SET and payload.robots == [robot_id]:
            confirmed.set()

    # x, y, theta are finite and in range: checked by argparse
    sent = send_and_confirm(args, "pose", keys.robot_pose(robot_id), "set_pose",
                            set_pose_payload(args.x, args.y, args.theta),
                            [Watch(keys.robot_feedback(robot_id), "feedback", on_feedback)],
                            confirmed)
    if sent is None:
        return 1
    if not confirmed.is_set():
        how = "" if sent else f"; pose not sent: nothing subscribes to {keys.robot_pose(robot_id)}"
        sys.stderr.write(f"robot {robot_id} did not confirm its pose within {args.timeout:g} s "
                         f"(is its agent running, with --pose odometry?{how})\n")
        return 1
    sys.stdout.write(f"robot {robot_id} continues from ({args.x:g} m, {args.y:g} m, "
                     f"{args.theta:g} rad)\n")
    return 0


# --- status ------------------------------------------------------------------------------------


def _add_status(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "status", help="live fleet table: robots, poses, battery, automaton state, active CBFs",
        description="Show the fleet live, refreshing until Ctrl-C: robots (from their "
        "liveliness tokens and states), the automaton state and active CBFs (from the plan), "
        "and the environment events.",
    )
    add_connect_option(parser)
    add_fleet_option(parser)
    add_security_options(parser, OPERATOR_IDENTITY)
    add_timeout_option(parser)
    parser.add_argument("--once", action="store_true",
                        help="collect for --window seconds, print one snapshot and exit")
    parser.add_argument(
        "--window", metavar="S", type=TIMEOUT_S, default=DEFAULT_STATUS_WINDOW_S,
        help=f"collection window of --once in s (default {DEFAULT_STATUS_WINDOW_S:g})",
    )
    parser.set_defaults(run=run_status)


@dataclass
class _RobotView:
    alive: bool = False
    state: RobotStatePayload | None = None
    seen_s: float | None = None  # monotonic time of the last state


@dataclass
class _FleetView:
    robots: dict[str, _RobotView] = field(default_factory=dict)
    bases: set[str] = field(default_factory=set)
    plan: PlanPayload | None = None
    events: EventsPayload | None = None
    estop: EstopStatePayload | None = None  # the base's estop_state broadcast

    @property
    def empty(self) -> bool:
        return not (self.robots or self.bases or self.plan or self.events)


class _FleetWatch:
    """Collects what the fleet broadcasts; callbacks run on Zenoh threads, hence the lock."""

    def __init__(self, session: zenoh.Session, keys: FleetKeys) -> None:
        self._keys = keys
        self._lock = threading.Lock()
        self._view = _FleetView()
        self.drops = DropCounter()
        self._subscribers = [
            *declare_fleet_watch(
                session, keys, self.drops, robot_token=self._on_robot_token,
                base_token=self._on_base_token, state=self._on_state, plan=self._on_plan,
                events=self._on_events),
            declare_json_subscriber(session, keys.estop_state, "estop_state", self._on_estop,
                                    self.drops),
        ]

    def _robot(self, robot_id: str) -> _RobotView:
        return self._view.robots.setdefault(robot_id, _RobotView())

    def _on_robot_token(self, robot_id: str, alive: bool) -> None:
        with self._lock:
            self._robot(robot_id).alive = alive

    def _on_base_token(self, base_id: str, alive: bool) -> None:
        with self._lock:
            if alive:
                self._view.bases.add(base_id)
            else:
                self._view.bases.discard(base_id)

    def _on_state(self, robot_id: str, payload: RobotStatePayload) -> None:
        with self._lock:
            robot = self._robot(robot_id)
            robot.state = payload
            robot.seen_s = time.monotonic()

    def _on_plan(self, payload: PlanPayload) -> None:
        with self._lock:
            self._view.plan = payload

    def _on_events(self, payload: EventsPayload) -> None:
        with self._lock:
            self._view.events = payload

    def _on_estop(self, _key: str, payload: EstopStatePayload) -> None:
        with self._lock:
            self._view.estop = payload

    def snapshot(self) -> _FleetView:
        with self._lock:
            return _FleetView(
                robots={robot_id: _RobotView(view.alive, view.state, view.seen_s)
                        for robot_id, view in self._view.robots.items()},
                bases=set(self._view.bases),
                plan=self._view.plan,
                events=self._view.events,
                estop=self._view.estop,
            )


def _robot_table(view: _FleetView, now_s: float) -> Table:
    from rich.table import Table

    table = Table(title="robots", title_justify="left")
    for column in ("id", "alive", "x m", "y m", "theta rad", "mode", "battery", "last seen"):
        table.add_column(column, justify="left" if column in ("id", "mode") else "right")
    for robot_id, robot in sorted(view.robots.items()):
        state = robot.state
        if state is None:
            pose, mode, battery, seen = ("-", "-", "-"), "-", "-", "never"
        else:
            pose = tuple(f"{value:.2f}" for value in (state.x, state.y, state.theta))
            mode = state.mode
            battery = "?" if state.battery is None else f"{100 * state.battery:.0f}%"
            seen = f"{now_s - robot.seen_s:.1f} s ago"
        table.add_row(robot_id, "yes" if robot.alive else "no", *pose, mode, battery, seen)
    return table


def _joint_state_text(state: list[int], next_state: list[int]) -> str:
    """The joint automaton state and where it heads: in full for a few components, else how
    many components are taking a transition."""
    if len(state) <= 8:
        return (f"automaton state {' '.join(map(str, state))} -> "
                f"{' '.join(map(str, next_state))}")
    moving = sum(now != then for now, then in zip(state, next_state, strict=False))
    return f"automata: {moving} of {len(state)} components heading for a new state"


def _plan_table(plan: PlanPayload) -> Table:
    from rich.table import Table

    table = Table(
        title=f"{_joint_state_text(plan.state, plan.next)} "
        f"(plan #{plan.seq} at t={plan.t:.2f} s)",
        title_justify="left",
    )
    for column in ("item", "proposition", "robot", "window s"):
        table.add_column(column)
    for active in plan.active:
        end = "inf" if active.b is None else f"{active.t_int + active.b:.2f}"
        table.add_row(active.item, active.prop, active.robot,
                      f"[{active.t_int + active.a:.2f}, {end}]")
    return table


def _render(view: _FleetView, now_s: float, drops: DropCounter) -> Group:
    from rich.console import Group
    from rich.text import Text

    parts: list[Any] = []
    bases = ", ".join(sorted(view.bases)) if view.bases else "none seen"
    parts.append(Text(f"base station: {bases}"))
    parts.append(_robot_table(view, now_s) if view.robots else Text("robots: none seen"))
    if view.plan is None:
        parts.append(Text("plan: none received"))
    else:
        parts.append(_plan_table(view.plan))
    if view.events is None:
        parts.append(Text("events: none received"))
    else:
        values = view.events.values
        shown = ", ".join(f"{name}={'on' if values[name] else 'off'}" for name in sorted(values))
        parts.append(Text(f"events at t={view.events.t:.2f} s: {shown or 'none'}"))
    if view.estop is not None:
        parts.append(Text(f"ESTOP{estop_origin(view.estop)} (latched until resume)"
                          if view.estop.stop else "estop: released"))
    if drops.total:
        parts.append(Text(drops.summary()))
    return Group(*parts)


def run_status(args: argparse.Namespace) -> int:
    keys = FleetKeys(args.fleet)
    security = security_from_args(args, OPERATOR_IDENTITY)
    session = open_client(args.connect, args.timeout, security=security)
    silence = f"nothing answered at {args.connect} (fleet {args.fleet!r})"
    if session is None:
        sys.stderr.write(f"{silence}: no Zenoh router there\n")
        return 1
    from rich.console import Console
    from rich.live import Live
    from rich.text import Text

    console = Console()
    with session:
        watch = _FleetWatch(session, keys)
        if args.once:
            time.sleep(args.window)
            view = watch.snapshot()
            if view.empty:
                sys.stderr.write(f"{silence} within {args.window:g} s\n")
                return 1
            console.print(_render(view, time.monotonic(), watch.drops))
            return 0
        try:
            with Live(console=console, refresh_per_second=1 / STATUS_REFRESH_S) as live:
                while True:
                    view = watch.snapshot()
                    live.update(_render(view, time.monotonic(), watch.drops)
                                if not view.empty else Text(f"{silence} yet; waiting..."))
                    time.sleep(STATUS_REFRESH_S)
        except KeyboardInterrupt:
            return 0

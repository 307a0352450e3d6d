"""`eventstl sim MISSION`: run a mission in simulation and write run.mcap, report.json and
trajectory.png. `--fast` runs in one process in virtual time; without it the full stack runs as
separate processes over Zenoh with simulated Create 2s on ptys."""

from __future__ import annotations

import argparse
import re
from pathlib import Path
from typing import TYPE_CHECKING

from rich.console import Console
from rich.table import Table

from eventstl.cli.endpoints import LISTEN_ENDPOINT
from eventstl.cli.interruptible import run_in_child
from eventstl.cli.world import add_world_arguments, world_profile
from eventstl.signals import EXIT_INTERRUPTED, Termination
from eventstl.sim.profiles import IDEAL
from eventstl.sim.progress import RunProgress
from eventstl.spec.abstraction import abstract
from eventstl.spec.ast import Mission, ScheduledEvent
from eventstl.spec.errors import MissionError
from eventstl.spec.mission import load_mission

if TYPE_CHECKING:
    from eventstl.sim.fast import RunOutputs

_EVENT_ARG = re.compile(
    r"^(?P<name>[A-Za-z_][A-Za-z0-9_]*)@(?P<t>[0-9]+(\.[0-9]*)?)(=(?P<value>on|off))?$"
)


def safe_file_name(name: str) -> str:
    """`name` as one path component: letters, digits, `.`, `_` and `-` kept, anything else
    (`/`, `..`, spaces) a `-`; never empty, never hidden. The mission name is user text."""
    kept = re.sub(r"[^A-Za-z0-9._-]+", "-", name).strip(".-")
    return kept or "mission"


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "sim",
        help="run a mission in simulation (full stack, or --fast in virtual time)",
        description="Run MISSION in simulation for its sim.duration and write DIR/run.mcap, "
        "DIR/report.json and DIR/trajectory.png. Exit 0 if every item is satisfied, 1 if not.",
    )
    parser.add_argument("mission", metavar="MISSION", help="mission file (YAML)")
    parser.add_argument("--fast", action="store_true",
                        help="one process, virtual time, no Zenoh (seconds for a whole mission)")
    parser.add_argument("--out", metavar="DIR", default=None,
                        help="output folder (default: runs/MISSION_NAME, made a safe file name)")
    parser.add_argument("--speed", metavar="X", type=float, default=1.0,
                        help="full stack only: the real-time factor; only 1 is supported, since "
                        "the simulated Creates run on the wall clock (use --fast to go faster)")
    parser.add_argument(
        "--event", metavar="NAME@T[=on|off]", action="append", default=[],
        help="schedule an event change at mission time T s (default on); replaces the "
        "mission's sim.events when given; repeatable, e.g. --event alarm@5",
    )
    parser.add_argument("--no-events", action="store_true",
                        help="ignore the mission's sim.events: no event ever happens")
    parser.add_argument("--listen", metavar="EP", type=LISTEN_ENDPOINT, default=None,
                        help="full stack only: Zenoh endpoint of the base station "
                        "(default tcp/127.0.0.1:7447, with --secure tls/127.0.0.1:7447)")
    parser.add_argument("--secure", metavar="DIR", default=None,
                        help="full stack only: every process uses TLS with its own certificate "
                        "of the lab PKI in DIR and the base enforces access control; DIR is "
                        "made (`eventstl pki init` with the mission's robots, an operator and "
                        "mocap) if it has no CA")
    parser.add_argument("--foxglove", metavar="[HOST:]PORT", default=None,
                        help="full stack only: the base station serves the run live to "
                        "Foxglove (WebSocket) on HOST:PORT (HOST default 127.0.0.1)")
    add_world_arguments(parser)
    parser.set_defaults(run=run)


def parse_schedule(args: argparse.Namespace, mission: Mission) -> tuple[ScheduledEvent, ...] | None:
    """The event schedule the command line asks for, None to keep the mission's own."""
    if args.no_events and args.event:
        raise MissionError("--no-events and --event contradict each other")
    if args.no_events:
        return ()
    if not args.event:
        return None
    schedule = []
    for text in args.event:
        match = _EVENT_ARG.match(text)
        if match is None:
            raise MissionError(f"--event {text!r}: expected NAME@T or NAME@T=on|off, e.g. alarm@5")
        name = match["name"]
        if name not in mission.events:
            known = ", ".join(mission.events) or "none"
            raise MissionError(f"--event {text!r}: unknown event {name!r} (events: {known})")
        t = float(match["t"])
        if not 0.0 <= t <= mission.sim.duration_s:  # as sim.events in the mission file
            raise MissionError(f"--event {text!r}: t must be in [0, {mission.sim.duration_s:g}] "
                               f"s, the run's sim duration, got {t:g}")
        schedule.append(ScheduledEvent(t, ((name, match["value"] != "off"),)))
    return tuple(schedule)


def print_summary(outputs: RunOutputs, console: Console) -> None:
    report = outputs.report
    verdict = "satisfied" if report["satisfied"] else "NOT satisfied"
    table = Table(title=f"{report['mission']}: {verdict}")
    for column in ("item", "verdict", "robustness"):
        table.add_column(column)
    for name, item in report["items"].items():
        robustness = "vacuous" if item["vacuous"] else f"{item['robustness']:.3f}"
        table.add_row(name, item["verdict"], robustness)
    console.print(table)
    if report["interrupted"]:
        console.print(f"interrupted at t = {report['end_s']:g} of {report['duration_s']:g} s: "
                      "the verdicts cover what ran", markup=False, highlight=False)
    error = report.get("estimation_error")
    if error is not None:
        console.print(f"judged on the true poses; estimation error p95 "
                      f"{error['position_p95_m']:.3f} m, max {error['position_max_m']:.3f} m",
                      markup=False, highlight=False)
    for record in report["feedback"][:10]:
        line = f"  feedback t={record['t']:.1f} s [{record['kind']}]: {record['message']}"
        console.print(line, markup=False, highlight=False)
    if len(report["feedback"]) > 10:
        more = len(report["feedback"]) - 10
        console.print(f"  ... and {more} more feedback records in report.json")
    written = f"wrote {outputs.mcap_path}, {outputs.report_path}, {outputs.figure_path}"
    console.print(written, markup=False, highlight=False)


def _cache_automata(mission: Mission) -> None:
    """Build the mission's automata into the automaton cache (run in a child process)."""
    from eventstl.base_station.automaton import build_product

    build_product(abstract(mission))


def run(args: argparse.Namespace) -> int:
    mission = load_mission(args.mission)
    schedule = parse_schedule(args, mission)
    out_dir = Path(args.out) if args.out else Path("runs") / safe_file_name(mission.name)
    if not args.speed > 0:
        raise MissionError(f"--speed must be positive, got {args.speed}")
    if args.fast and (args.speed != 1.0 or args.listen is not None or args.secure is not None
                      or args.foxglove is not None):
        raise MissionError("--speed, --listen, --secure and --foxglove are for the full stack; "
                           "--fast runs in virtual time in one process (open its run.mcap in "
                           "Foxglove instead)")
    if args.foxglove is not None:
        from eventstl.base_station.foxglove_out import parse_address

        parse_address(args.foxglove)
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
    except OSError as error:
        raise MissionError(f"--out {out_dir}: cannot create the folder: {error.strerror}") from None
    world = world_profile(args)
    console = Console(stderr=True)
    if args.fast:
        from eventstl.base_station.core import compile_mission
        from eventstl.sim.fast import run_fast

        # Spot holds the GIL while it builds, deaf to Ctrl-C: the automata are built (into the
        # cache) in a child process that Ctrl-C kills, then compiled from the cache here.
        run_in_child(_cache_automata, mission)
        compiled = compile_mission(mission)
        # Ctrl-C (and SIGTERM) end the run at the next tick; the outputs cover what ran.
        with Termination() as termination, \
                RunProgress(console, "sim --fast", mission.sim.duration_s) as progress:
            termination.on_request(lambda: console.print(
                "interrupted: writing the outputs of what ran", markup=False, highlight=False))
            outputs = run_fast(compiled, out_dir, schedule,
                               progress=lambda t, _: progress.update(t), world=world,
                               stop=termination.requested)
    else:
        from eventstl.sim.stack import run_stack

        world_file = Path(args.world)
        world_args = ("--world", str(world_file.resolve()) if world_file.suffix else args.world,
                      "--seed", str(world.seed))
        bounds = world.pose_error_bounds
        robot_args = ("--pose-error", f"{bounds.still_m:.4f}", f"{bounds.moving_m:.4f}")
        if world.network != IDEAL.network or world.clocks != IDEAL.clocks:
            robot_args += ("--sim-world", world_args[1], "--sim-seed", str(world.seed))
        if world.wheels.accel_limit_m_s2:
            robot_args += ("--wheel-accel", f"{world.wheels.accel_limit_m_s2:g}")
        if world.wheels.motor_lag_s:
            robot_args += ("--wheel-lag", f"{world.wheels.motor_lag_s:g}")
        outputs = run_stack(args.mission, mission, out_dir, schedule, speed=args.speed,
                            listen=args.listen, console=console, secure=args.secure,
                            foxglove=args.foxglove, world_args=world_args,
                            robot_args=robot_args, world=world)
    print_summary(outputs, Console())
    if outputs.report["interrupted"]:
        return EXIT_INTERRUPTED
    return 0 if outputs.report["satisfied"] else 1

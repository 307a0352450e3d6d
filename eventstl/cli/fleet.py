"""Fleet commands over Zenoh: `event set|clear`, `estop`, `resume`, `status`.

Each subcommand is one `_add_*` function (its arguments) and one `run_*` function (what it
does, returning the exit code). They connect as Zenoh clients to `--connect` (the base station
or a router) and use the keys of `--fleet`.
"""

from __future__ import annotations

import argparse
import sys
import threading
import time
from dataclasses import dataclass, field
from typing import Any

import zenoh
from rich.console import Console, Group
from rich.live import Live
from rich.table import Table
from rich.text import Text

from eventstl.wire.keys import DEFAULT_ENDPOINT, DEFAULT_FLEET, ROLE_BASE, ROLE_ROBOT, FleetKeys
from eventstl.wire.messages import DropCounter, estop_payload, event_payload
from eventstl.wire.session import (
    ZenohUnavailable,
    declare_json_subscriber,
    open_session,
    put_json,
)

DEFAULT_TIMEOUT_S = 3.0
DEFAULT_STATUS_WINDOW_S = 1.5
STATUS_REFRESH_S = 0.25


def add_connect_option(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--connect", metavar="EP", default=DEFAULT_ENDPOINT,
        help=f"Zenoh endpoint of the base station or a router (default {DEFAULT_ENDPOINT})",
    )


def add_fleet_option(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--fleet", metavar="NAME", default=DEFAULT_FLEET,
        help=f"fleet name, the second chunk of every key (default {DEFAULT_FLEET!r})",
    )


def add_timeout_option(parser: argparse.ArgumentParser, also: str = "") -> None:
    parser.add_argument(
        "--timeout", metavar="S", type=float, default=DEFAULT_TIMEOUT_S,
        help=f"seconds to wait for a Zenoh router to answer{also} "
        f"(default {DEFAULT_TIMEOUT_S:g})",
    )


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    _add_event(subparsers)
    _add_stop(subparsers, "estop", stop=True, help_text="stop every robot of the fleet now")
    _add_stop(subparsers, "resume", stop=False, help_text="release an estop")
    _add_status(subparsers)


def _open_client(args: argparse.Namespace) -> zenoh.Session | None:
    """A client session on `--connect`, or None if no router answers within `--timeout`."""
    try:
        return open_session("client", connect=args.connect, connect_timeout_s=args.timeout)
    except ZenohUnavailable:
        return None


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

    def on_events(self, _key: str, payload: dict[str, Any]) -> None:
        self.heard_base = True
        values = payload["values"]
        if self.name not in values:
            self.base_events = tuple(sorted(values))
            self.done.set()
        elif values[self.name] == self.value:
            self.confirmed_at_s = payload["t"]
            self.done.set()


def run_event(args: argparse.Namespace) -> int:
    keys = FleetKeys(args.fleet)
    key = keys.event(args.name)
    value = bool(args.event_value)
    shown = f"{args.name}={str(value).lower()}"
    session = _open_client(args)
    if session is None:
        sys.stderr.write(f"no base station answered at {args.connect} "
                         f"(no Zenoh router there): {shown} not sent\n")
        return 1
    with session:
        watch = _EventConfirmation(args.name, value)
        subscriber = declare_json_subscriber(session, keys.events, "events", watch.on_events,
                                             DropCounter())
        put_json(session, key, "event", event_payload(value))
        watch.done.wait(args.timeout)
        subscriber.undeclare()
    if watch.confirmed_at_s is not None:
        sys.stdout.write(f"{shown} (confirmed by the base station at mission time "
                         f"{watch.confirmed_at_s:.2f} s)\n")
        return 0
    if watch.base_events is not None:
        known = ", ".join(watch.base_events) or "none"
        sys.stderr.write(f"the base station at {args.connect} has no event {args.name!r} "
                         f"(its events: {known})\n")
    elif watch.heard_base:
        sys.stderr.write(f"the base station at {args.connect} did not confirm {shown} "
                         f"within {args.timeout:g} s\n")
    else:
        sys.stderr.write(f"no base station answered at {args.connect} within "
                         f"{args.timeout:g} s ({shown} was sent)\n")
    return 1


# --- estop / resume ----------------------------------------------------------------------------


def _add_stop(subparsers: argparse._SubParsersAction, name: str, stop: bool,
              help_text: str) -> None:
    parser = subparsers.add_parser(
        name, help=help_text,
        description=f"{help_text[0].upper()}{help_text[1:]}: puts "
        f'{{"v": 1, "stop": {str(stop).lower()}}} on eventstl/FLEET/estop.',
    )
    add_connect_option(parser)
    add_fleet_option(parser)
    add_timeout_option(parser)
    parser.set_defaults(run=run_stop, stop=stop)


def run_stop(args: argparse.Namespace) -> int:
    keys = FleetKeys(args.fleet)
    what = "estop" if args.stop else "resume"
    session = _open_client(args)
    if session is None:
        sys.stderr.write(f"no Zenoh router answered at {args.connect}: {what} not sent\n")
        return 1
    with session:
        put_json(session, keys.estop, "estop", estop_payload(args.stop))
    sys.stdout.write(f"{what} sent to fleet {args.fleet!r} at {args.connect}\n")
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
    add_timeout_option(parser)
    parser.add_argument("--once", action="store_true",
                        help="collect for --window seconds, print one snapshot and exit")
    parser.add_argument(
        "--window", metavar="S", type=float, default=DEFAULT_STATUS_WINDOW_S,
        help=f"collection window of --once in s (default {DEFAULT_STATUS_WINDOW_S:g})",
    )
    parser.set_defaults(run=run_status)


@dataclass
class _RobotView:
    alive: bool = False
    state: dict[str, Any] | None = None
    seen_s: float | None = None  # monotonic time of the last state


@dataclass
class _FleetView:
    robots: dict[str, _RobotView] = field(default_factory=dict)
    bases: set[str] = field(default_factory=set)
    plan: dict[str, Any] | None = None
    events: dict[str, Any] | None = None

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
        liveliness = session.liveliness()
        self._subscribers = [
            liveliness.declare_subscriber(keys.any_alive(ROLE_ROBOT), self._on_robot_token,
                                          history=True),
            liveliness.declare_subscriber(keys.any_alive(ROLE_BASE), self._on_base_token,
                                          history=True),
            declare_json_subscriber(session, keys.any_robot_state, "robot_state",
                                    self._on_state, self.drops),
            declare_json_subscriber(session, keys.plan, "plan", self._on_plan, self.drops),
            declare_json_subscriber(session, keys.events, "events", self._on_events,
                                    self.drops),
        ]

    def _robot(self, robot_id: str) -> _RobotView:
        return self._view.robots.setdefault(robot_id, _RobotView())

    def _on_robot_token(self, sample: zenoh.Sample) -> None:
        robot_id = self._keys.chunk_after(str(sample.key_expr), f"alive/{ROLE_ROBOT}")
        if robot_id is not None:
            with self._lock:
                self._robot(robot_id).alive = sample.kind == zenoh.SampleKind.PUT

    def _on_base_token(self, sample: zenoh.Sample) -> None:
        base_id = self._keys.chunk_after(str(sample.key_expr), f"alive/{ROLE_BASE}")
        if base_id is not None:
            with self._lock:
                if sample.kind == zenoh.SampleKind.PUT:
                    self._view.bases.add(base_id)
                else:
                    self._view.bases.discard(base_id)

    def _on_state(self, key: str, payload: dict[str, Any]) -> None:
        robot_id = self._keys.chunk_after(key, "robot")
        if robot_id is not None:
            with self._lock:
                robot = self._robot(robot_id)
                robot.state = payload
                robot.seen_s = time.monotonic()

    def _on_plan(self, _key: str, payload: dict[str, Any]) -> None:
        with self._lock:
            self._view.plan = payload

    def _on_events(self, _key: str, payload: dict[str, Any]) -> None:
        with self._lock:
            self._view.events = payload

    def snapshot(self) -> _FleetView:
        with self._lock:
            return _FleetView(
                robots={robot_id: _RobotView(view.alive, view.state, view.seen_s)
                        for robot_id, view in self._view.robots.items()},
                bases=set(self._view.bases),
                plan=self._view.plan,
                events=self._view.events,
            )


def _robot_table(view: _FleetView, now_s: float) -> Table:
    table = Table(title="robots", title_justify="left")
    for column in ("id", "alive", "x m", "y m", "theta rad", "mode", "battery", "last seen"):
        table.add_column(column, justify="left" if column in ("id", "mode") else "right")
    for robot_id, robot in sorted(view.robots.items()):
        state = robot.state
        if state is None:
            pose, mode, battery, seen = ("-", "-", "-"), "-", "-", "never"
        else:
            pose = tuple(f"{state[name]:.2f}" for name in ("x", "y", "theta"))
            mode = state["mode"]
            battery = "?" if state["battery"] is None else f"{100 * state['battery']:.0f}%"
            seen = f"{now_s - robot.seen_s:.1f} s ago"
        table.add_row(robot_id, "yes" if robot.alive else "no", *pose, mode, battery, seen)
    return table


def _plan_table(plan: dict[str, Any]) -> Table:
    table = Table(
        title=f"automaton state {plan['state']} -> {plan['next']} "
        f"(plan #{plan['seq']} at t={plan['t']:.2f} s)",
        title_justify="left",
    )
    for column in ("item", "proposition", "robot", "window s"):
        table.add_column(column)
    for active in plan["active"]:
        end = "inf" if active["b"] is None else f"{active['t_int'] + active['b']:.2f}"
        table.add_row(active["item"], active["prop"], active["robot"],
                      f"[{active['t_int'] + active['a']:.2f}, {end}]")
    return table


def _render(view: _FleetView, now_s: float, drops: DropCounter) -> Group:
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
        values = view.events["values"]
        shown = ", ".join(f"{name}={'on' if values[name] else 'off'}" for name in sorted(values))
        parts.append(Text(f"events at t={view.events['t']:.2f} s: {shown or 'none'}"))
    if drops.total:
        parts.append(Text(drops.summary()))
    return Group(*parts)


def run_status(args: argparse.Namespace) -> int:
    keys = FleetKeys(args.fleet)
    session = _open_client(args)
    silence = f"nothing answered at {args.connect} (fleet {args.fleet!r})"
    if session is None:
        sys.stderr.write(f"{silence}: no Zenoh router there\n")
        return 1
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

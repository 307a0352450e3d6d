"""`eventstl doctor`: is this computer ready for a run? One line per check, with what to do.

On a robot computer (`--port DEV`): the serial port is there and this user may open it, the
udev link is installed, a Create 2 answers (its OI mode and battery). On any computer: the
libraries a role needs import, the base station answers over Zenoh with its mission, and this
clock agrees with the base's (and what chrony says). Exit 1 if a check fails, else 0.
"""

from __future__ import annotations

import argparse
import grp
import importlib
import os
import platform
import re
import shutil
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from enum import Enum
from importlib import metadata
from pathlib import Path
from typing import TYPE_CHECKING, Any

from eventstl import __version__
from eventstl.cli.fleet import add_connect_option, add_fleet_option
from eventstl.cli.ports import serial_device_problem
from eventstl.cli.security import add_security_options, security_from_args
from eventstl.wire.identity import OPERATOR_IDENTITY
from eventstl.wire.keys import FleetKeys

if TYPE_CHECKING:
    from eventstl.wire.messages import PlanPayload
    from eventstl.wire.session import Security

UDEV_LINK = "/dev/create2"
SERIAL_GROUP = "dialout"
LOW_BATTERY_FRACTION = 0.2
CLOCK_WARN_S = 0.05
"""An offset above this is worth fixing; above the base's CLOCK_SKEW_LIMIT_S it reports skew."""
BASE_TIMEOUT_S = 3.0
PLAN_WAIT_S = 1.5
"""How long to listen for the base's plan (5 Hz heartbeat) to compare clocks."""
CHRONY_TIMEOUT_S = 3.0


class Level(Enum):
    OK = "ok"
    WARN = "warn"
    FAIL = "fail"
    SKIP = "skip"


@dataclass(frozen=True)
class Check:
    """One line of the report: what was checked, how it stands, and what to do about it."""

    name: str
    level: Level
    detail: str
    advice: str = ""


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "doctor",
        help="check this computer before a run: serial port, Create 2, base, clock, libraries",
        description="Check a robot computer or the base station before a run: the Create 2's "
        "serial port (present, permitted, udev link), the robot answering (OI mode, battery), "
        "the base station reachable over Zenoh and its mission, the clock offset to the base "
        "(and chrony's view), the libraries each role needs. One line per check: ok, warn, "
        "fail (with what to do) or skip. Exit 1 if any check fails.",
    )
    parser.add_argument("--port", metavar="DEV", default=None,
                        help="the Create 2's serial port to check, e.g. /dev/create2 "
                        "(default: no robot checks, as on the base station)")
    add_connect_option(parser)
    add_fleet_option(parser)
    add_security_options(parser, f"{OPERATOR_IDENTITY}; a robot computer gives its robot id")
    parser.add_argument("--no-base", action="store_true",
                        help="skip the base station and clock checks (a robot on the bench)")
    parser.set_defaults(run=run)


# ---- libraries --------------------------------------------------------------------------------


def _version(distribution: str) -> str | None:
    try:
        return metadata.version(distribution)
    except metadata.PackageNotFoundError:
        return None


def check_libraries(importer: Callable[[str], Any] = importlib.import_module) -> list[Check]:
    """eventstl and Python; Zenoh, PIQP, pycreate2 (every role); Spot (the base only)."""
    checks = [Check("versions", Level.OK, f"eventstl {__version__}, Python "
                    f"{platform.python_version()} on {platform.machine()}")]
    needed = (("zenoh", "eclipse-zenoh", "every role", Level.FAIL),
              ("piqp", "piqp", "the robots' QP", Level.FAIL),
              ("pycreate2", "pycreate2", "the robots' driver", Level.FAIL),
              ("spot", "spottl", "the base station only", Level.WARN))
    for module, distribution, role, missing in needed:
        try:
            importer(module)
        except ImportError as error:
            advice = (f"pip install {distribution}" if missing is Level.FAIL else
                      "fine on a robot computer; the base station needs it: pip install spottl "
                      "(x86-64 Linux wheels)")
            checks.append(Check(module, missing, f"cannot import {module} ({role}): {error}",
                                advice))
            continue
        version = _version(distribution)
        checks.append(Check(module, Level.OK, f"{distribution} {version or '(version unknown)'}"
                            f" imports ({role})"))
    return checks


# ---- serial port and robot --------------------------------------------------------------------


def _user_in_group(group: str) -> bool:
    try:
        gid = grp.getgrnam(group).gr_gid
    except KeyError:
        return False
    return gid in os.getgroups() or os.getgid() == gid


def check_port(port: str) -> list[Check]:
    """The port exists, this user may read and write it, and the udev link is there."""
    path = Path(port)
    if not path.exists():
        return [Check("serial port", Level.FAIL, f"{port} does not exist",
                      "plug the Create 2 cable in and switch the robot on; `ls -l /dev/ttyUSB* "
                      f"{UDEV_LINK}*` shows what is there; give --port that device")]
    where = f"{port} -> {path.resolve()}" if path.is_symlink() else port
    if not os.access(port, os.R_OK | os.W_OK):
        in_group = _user_in_group(SERIAL_GROUP)
        advice = (f"{where} is not open to you: check its group (`ls -l {path.resolve()}`) and "
                  "the udev rule" if in_group else
                  f"sudo usermod -aG {SERIAL_GROUP} $USER, then log out and in again")
        return [Check("serial port", Level.FAIL, f"{where} is not readable and writable by "
                      f"{_user_name()}", advice)]
    problem = serial_device_problem(port)
    if problem is not None:
        return [Check("serial port", Level.FAIL, f"{where}: {problem}",
                      "give --port the Create 2's device")]
    checks = [Check("serial port", Level.OK, f"{where} present, read/write")]
    if port.startswith("/dev/ttyUSB") or port.startswith("/dev/ttyACM"):
        if Path(UDEV_LINK).exists():
            checks.append(Check("udev link", Level.OK, f"{UDEV_LINK} -> "
                                f"{Path(UDEV_LINK).resolve()}"))
        else:
            checks.append(Check("udev link", Level.WARN, f"no {UDEV_LINK}",
                                "install deploy/99-create2.rules (see the file) for a stable "
                                "name and the 1 ms FTDI latency"))
    return checks


def _user_name() -> str:
    try:
        return os.getlogin()
    except OSError:
        return f"uid {os.getuid()}"


def check_create2(port: str) -> list[Check]:
    """The robot answers a sensor query; its OI mode and battery."""
    from eventstl.drivers.create2 import Create2Error
    from eventstl.drivers.probe import probe_create2

    try:
        probe = probe_create2(port)
    except (Create2Error, ValueError) as error:
        return [Check("Create 2", Level.FAIL, str(error),
                      "is it switched on (press Power; a robot asleep on its dock wakes with "
                      "Clean)? is the cable seated in the robot's port? is `eventstl robot` "
                      "already using the port (stop it first)?")]
    mode = probe.oi_mode.name.capitalize()
    found = ("was Off (OI not started), answers after Start, now Passive"
             if probe.oi_mode_found != probe.oi_mode else f"answers, OI mode {mode}")
    checks = [Check("Create 2", Level.OK, found)]
    fraction = probe.battery_fraction
    battery = (f"{probe.voltage_mv / 1000:.1f} V, " +
               ("capacity unknown" if fraction is None else f"{fraction:.0%} charged") +
               (", charging" if probe.charging_state in (1, 2, 3) else ""))
    if fraction is None or fraction < LOW_BATTERY_FRACTION:
        checks.append(Check("battery", Level.WARN, battery,
                            "charge the robot before a run (a low battery browns out the OI)"))
    else:
        checks.append(Check("battery", Level.OK, battery))
    return checks


# ---- base station and clock -------------------------------------------------------------------


_CHRONY_OFFSET = re.compile(r"^System time\s*:\s*([0-9.]+) seconds (fast|slow) of NTP time",
                            re.MULTILINE)


def chrony_offset_s(tracking: str) -> float | None:
    """This clock minus NTP time (s) from `chronyc tracking` output; None if not in it."""
    match = _CHRONY_OFFSET.search(tracking)
    if match is None:
        return None
    return float(match[1]) * (1.0 if match[2] == "fast" else -1.0)


def check_chrony(run: Callable[..., subprocess.CompletedProcess] = subprocess.run) -> Check:
    if shutil.which("chronyc") is None:
        return Check("chrony", Level.WARN, "chronyc not found",
                     "synchronise every clock of the fleet: install chrony (deploy/README.md, "
                     "clock synchronisation)")
    try:
        done = run(["chronyc", "tracking"], capture_output=True, text=True,
                   timeout=CHRONY_TIMEOUT_S)
    except (OSError, subprocess.TimeoutExpired) as error:
        return Check("chrony", Level.WARN, f"chronyc tracking failed: {error}",
                     "is chronyd running? `systemctl status chrony`")
    offset = chrony_offset_s(done.stdout)
    if done.returncode != 0 or offset is None:
        return Check("chrony", Level.WARN, "chronyc tracking gave no offset "
                     f"({(done.stderr or done.stdout).strip()[:80]})",
                     "is chronyd running? `systemctl status chrony`")
    level = Level.OK if abs(offset) <= CLOCK_WARN_S else Level.WARN
    return Check("chrony", level, f"{abs(offset) * 1000:.1f} ms "
                 f"{'fast' if offset >= 0 else 'slow'} of NTP time",
                 "" if level is Level.OK else "wait for chrony to converge, or check its "
                 "servers (`chronyc sources`)")


class _PlanClock:
    """This clock's mission time minus the base's, from its plans (s, transport included)."""

    def __init__(self, t0_ns: int) -> None:
        self._t0_ns = t0_ns
        self.offsets_s: list[float] = []
        self.arrived = threading.Event()

    def on_plan(self, _key: str, payload: PlanPayload) -> None:
        self.offsets_s.append((time.time_ns() - self._t0_ns) / 1e9 - payload.t)
        self.arrived.set()


def check_base(connect: str, keys: FleetKeys, security: Security | None = None) -> list[Check]:
    """The base station answers with its mission, and its plans say how far the clocks are
    (over TLS as `security`'s identity on a secure lab network)."""
    from eventstl.base_station.station import CLOCK_SKEW_LIMIT_S
    from eventstl.wire.messages import DropCounter
    from eventstl.wire.session import declare_json_subscriber, open_client, query_mission

    session = open_client(connect, BASE_TIMEOUT_S, security=security)
    if session is None:
        return [Check("base station", Level.FAIL, f"no Zenoh router answers on {connect}",
                      "is `eventstl base` running there? is --connect its address (tcp/HOST:"
                      "7447)? does a firewall block the port?")]
    with session:
        mission = query_mission(session, keys, BASE_TIMEOUT_S)
        if mission is None:
            return [Check("base station", Level.FAIL, f"a router answers on {connect}, but no "
                          f"base station of fleet {keys.fleet!r} serves a mission",
                          "start `eventstl base MISSION` (with the same --fleet)")]
        robots = ", ".join(robot.id for robot in mission.robots)
        checks = [Check("base station", Level.OK, f"{connect}: mission {mission.name!r} "
                        f"(robots {robots}; events {', '.join(mission.events) or 'none'})")]
        clock = _PlanClock(int(mission.t0))
        subscriber = declare_json_subscriber(session, keys.plan, "plan", clock.on_plan,
                                             DropCounter())
        clock.arrived.wait(PLAN_WAIT_S)
        subscriber.undeclare()
    if not clock.offsets_s:
        checks.append(Check("clock offset", Level.WARN, "no plan from the base within "
                            f"{PLAN_WAIT_S:g} s (the mission has not started?)",
                            "run doctor again once the mission runs to compare clocks"))
        return checks
    offset_s = min(clock.offsets_s, key=abs)
    level = (Level.OK if abs(offset_s) <= CLOCK_WARN_S else
             Level.WARN if abs(offset_s) <= CLOCK_SKEW_LIMIT_S else Level.FAIL)
    checks.append(Check("clock offset", level, f"{offset_s * 1000:+.0f} ms against the base's "
                        "mission time (network delay included)",
                        "" if level is Level.OK else "synchronise the clocks with chrony "
                        "(deploy/README.md); deadlines and activations are off by that much"))
    return checks


# ---- the report -------------------------------------------------------------------------------


def checks(args: argparse.Namespace) -> Iterator[Check]:
    yield from check_libraries()
    if args.port is None:
        yield Check("serial port", Level.SKIP, "no --port (the base station needs none)")
    else:
        port_checks = check_port(args.port)
        yield from port_checks
        if all(check.level is not Level.FAIL for check in port_checks):
            yield from check_create2(args.port)
    if args.no_base:
        yield Check("base station", Level.SKIP, "--no-base")
    else:
        security = security_from_args(args, OPERATOR_IDENTITY)
        yield from check_base(args.connect, FleetKeys(args.fleet), security)
    yield check_chrony()


def run(args: argparse.Namespace) -> int:
    failed = False
    for check in checks(args):
        sys.stdout.write(f"{check.level.value:<5} {check.name:<13} {check.detail}\n")
        if check.advice:
            sys.stdout.write(f"{'':<19}-> {check.advice}\n")
        sys.stdout.flush()
        failed |= check.level is Level.FAIL
    return 1 if failed else 0

"""`eventstl calibrate ID --port DEV`: fit one Create 2's wheel scales and wheelbase under
motion capture, and write them to the lab's fleet file for `eventstl robot` to apply."""

from __future__ import annotations

import argparse
import sys
import threading
import time
from pathlib import Path
from typing import TYPE_CHECKING, Any

import yaml
from yaml.nodes import MappingNode, ScalarNode

from eventstl.cli.fleet import DEFAULT_PORT, add_connect_option, add_fleet_option
from eventstl.cli.security import add_security_options, security_from_args
from eventstl.drivers.calibration import WheelCalibration
from eventstl.drivers.odometry import Pose
from eventstl.spec.errors import MissionError
from eventstl.wire.keys import FleetKeys, check_chunk

if TYPE_CHECKING:
    from eventstl.wire.messages import MocapPayload

FIRST_FIX_TIMEOUT_S = 5.0
MAX_FIX_AGE_S = 0.5


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "calibrate",
        help="fit a Create 2's wheel scales and wheelbase under motion capture",
        description="Drive robot ID (on DEV) around a square and a full spin, to its left, "
        "while watching its true pose on eventstl/FLEET/mocap/ID; fit the per-wheel scales "
        "(true / commanded speed) and the effective wheelbase, print them and, with "
        "--fleet-file, write them as robots.ID.calibration, which `eventstl robot "
        "--wheel-calibration` (deploy/fleet_env.py) applies. Needs about 1 m x 1 m of clear "
        "floor. Exit 0 on success, 1 if the robot or motion capture failed, 2 for bad input.",
    )
    parser.add_argument("id", metavar="ID", help="robot id (as in the fleet file)")
    parser.add_argument("--port", metavar="DEV", default=DEFAULT_PORT,
                        help=f"the Create 2's serial port (default {DEFAULT_PORT})")
    add_connect_option(parser)
    add_fleet_option(parser)
    # the robot's own identity may watch its motion capture (eventstl.wire.acl)
    add_security_options(parser, "the robot id")
    parser.add_argument("--fleet-file", metavar="FILE", default=None,
                        help="the lab's fleet file to write the calibration into")
    parser.add_argument("--side", metavar="M", type=float, default=0.5,
                        help="side of the square, 0.2 to 2 m (default 0.5)")
    parser.add_argument("--speed", metavar="MM_S", type=float, default=150.0,
                        help="wheel speed, 50 to 400 mm/s (default 150)")
    parser.set_defaults(run=run)


class MocapLost(RuntimeError):
    """Motion capture stopped seeing the robot during the calibration."""


class _LatestFix:
    """The newest mocap pose of one robot, from a Zenoh callback thread."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._pose: Pose | None = None
        self._received_s = -float("inf")

    def __call__(self, _key: str, payload: MocapPayload) -> None:
        with self._lock:
            self._pose = (payload.x, payload.y, payload.theta)
            self._received_s = time.monotonic()

    def pose(self) -> Pose:
        with self._lock:
            pose, age_s = self._pose, time.monotonic() - self._received_s
        if pose is None or age_s > MAX_FIX_AGE_S:
            raise MocapLost(f"no motion-capture pose for {age_s:.1f} s")
        return pose


def run(args: argparse.Namespace) -> int:
    from eventstl.drivers.calibration import fit_calibration, run_calibration
    from eventstl.drivers.create2 import Create2Driver, Create2Error
    from eventstl.wire.messages import DropCounter
    from eventstl.wire.session import ZenohUnavailable, declare_json_subscriber, open_session

    robot_id = check_chunk(args.id, "robot id")
    if not 0.2 <= args.side <= 2.0:
        raise MissionError(f"--side must be in [0.2, 2] m, got {args.side:g}")
    if not 50.0 <= args.speed <= 400.0:
        raise MissionError(f"--speed must be in [50, 400] mm/s, got {args.speed:g}")
    if args.fleet_file is not None:
        fleet_text = read_fleet_file(args.fleet_file)
        calibration_span(fleet_text, args.fleet_file, robot_id)  # refuse before driving
    keys = FleetKeys(args.fleet)
    security = security_from_args(args, robot_id)
    try:
        session = open_session("client", connect=args.connect, connect_timeout_s=3.0,
                               security=security)
    except ZenohUnavailable as error:
        raise MissionError(f"no Zenoh router answered at {args.connect}: {error}") from None
    fix = _LatestFix()
    with session:
        subscriber = declare_json_subscriber(session, keys.mocap(robot_id), "mocap", fix,
                                             DropCounter())
        deadline = time.monotonic() + FIRST_FIX_TIMEOUT_S
        while True:
            try:
                fix.pose()
                break
            except MocapLost:
                if time.monotonic() > deadline:
                    raise MissionError(f"no motion capture on {keys.mocap(robot_id)} within "
                                       f"{FIRST_FIX_TIMEOUT_S:g} s") from None
                time.sleep(0.05)
        try:
            with Create2Driver(args.port, "safe") as driver:
                segments = run_calibration(driver.drive_wheels, fix.pose, side_m=args.side,
                                           speed_mm_s=args.speed)
        except (Create2Error, MocapLost) as error:
            sys.stderr.write(f"eventstl calibrate: stopped: {error}\n")
            return 1
        finally:
            subscriber.undeclare()
    try:
        calibration = fit_calibration(segments)
    except ValueError as error:
        sys.stderr.write(f"eventstl calibrate: the fit failed: {error}\n")
        return 1
    print(f"{robot_id}: right_scale {calibration.right_scale:.4f}, left_scale "
          f"{calibration.left_scale:.4f}, wheelbase_m {calibration.wheelbase_m:.4f}")
    if args.fleet_file is not None:
        Path(args.fleet_file).write_text(with_calibration(fleet_text, args.fleet_file,
                                                          robot_id, calibration))
        print(f"wrote robots.{robot_id}.calibration to {args.fleet_file}")
    return 0


def read_fleet_file(path: str) -> str:
    try:
        return Path(path).read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as error:
        reason = getattr(error, "strerror", None) or "not UTF-8 text"
        raise MissionError(f"cannot read the fleet file: {reason}", path) from None


def calibration_span(text: str, path: str, robot_id: str) -> tuple[int, int, str]:
    """Where robots.ID.calibration goes in the fleet file: (start, end) character offsets to
    replace, and what to put before the entry (a new line and the robot's indentation when it
    is new). The rest of the file, comments too, is kept as it is."""
    try:
        root = yaml.compose(text, Loader=yaml.SafeLoader)
    except yaml.YAMLError as error:
        raise MissionError(f"the fleet file is not valid YAML: {error}", path) from None
    robot = _child(_child(root, "robots"), robot_id)
    if robot is None:
        raise MissionError(f"the fleet file has no robots.{robot_id}", path)
    if not isinstance(robot, MappingNode) or robot.flow_style or not robot.value:
        raise MissionError(f"robots.{robot_id} must be a block mapping (one key per line) "
                           "to take a calibration", path)
    for key, value in robot.value:
        if isinstance(key, ScalarNode) and key.value == "calibration":
            return key.start_mark.index, value.end_mark.index, ""
    last = robot.value[-1][1]
    end = text.find("\n", last.end_mark.index)
    end = len(text) if end < 0 else end
    column = robot.value[0][0].start_mark.column
    return end, end, "\n" + " " * column


def _child(node: Any, key: str) -> Any:
    if isinstance(node, MappingNode):
        for key_node, value in node.value:
            if isinstance(key_node, ScalarNode) and key_node.value == key:
                return value
    return None


def with_calibration(text: str, path: str, robot_id: str, calibration: WheelCalibration) -> str:
    """The fleet file text with robots.ID.calibration set (added or replaced)."""
    start, end, lead = calibration_span(text, path, robot_id)
    entry = (f"calibration: {{right_scale: {calibration.right_scale:.4f}, left_scale: "
             f"{calibration.left_scale:.4f}, wheelbase_m: {calibration.wheelbase_m:.4f}}}")
    return text[:start] + lead + entry + text[end:]

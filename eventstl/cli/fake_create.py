"""`eventstl fake-create`: one simulated Create 2 on a pty, until SIGINT/SIGTERM."""

from __future__ import annotations

import argparse
import math
import sys

from eventstl.cli.numbers import number_in
from eventstl.drivers.fake_create import FakeCreate2
from eventstl.signals import Termination
from eventstl.spec.errors import MissionError

_EPILOG = """\
The robot speaks the Create 2 Open Interface (115200 8N1, modes, drive commands, sensors,
the 15 ms stream) on a pseudo-terminal, so pycreate2, pyserial or `eventstl robot --port` open
it like /dev/ttyUSB0. It starts in Off mode, like a robot just switched on.

examples:
  eventstl fake-create --link /tmp/create0
  eventstl robot r1 --port /tmp/create0          (in another terminal)
  python -c "import pycreate2; r = pycreate2.Create2('/tmp/create0'); r.start(); r.safe()"
"""


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "fake-create",
        help="a simulated Create 2 on a pty, for pycreate2 or any OI client",
        description="Serve one simulated iRobot Create 2 on a pseudo-terminal until interrupted\n"
        "(Ctrl-C or SIGTERM, exit status 0); prints the pty's path.",
        epilog=_EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument(
        "--link",
        metavar="PATH",
        help="also make PATH a symlink to the pty (a stable name; removed on exit)",
    )
    parser.add_argument(
        "--start",
        nargs=3,
        type=number_in(-1e4, 1e4, "m (x, y) or rad (theta)"),
        metavar=("X", "Y", "THETA"),
        default=(0.0, 0.0, 0.0),
        help="start pose: x m, y m, theta rad (default 0 0 0)",
    )
    parser.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    if not all(math.isfinite(value) for value in args.start):  # a caller other than argparse
        raise MissionError(f"--start must be three finite numbers, got {args.start}")
    with Termination() as termination:
        try:
            robot = FakeCreate2(tuple(args.start), link=args.link)
        except OSError as error:
            # strerror only: the error names the driver's temporary link beside PATH
            reason = error.strerror or str(error)
            raise MissionError(f"cannot make the link to the pty: {reason}",
                               path=args.link) from None
        with robot:
            where = f"{robot.port_path} (link {args.link})" if args.link else robot.port_path
            sys.stdout.write(f"simulated Create 2 on {where}\n")
            sys.stdout.flush()
            termination.requested.wait()
    return 0

"""`eventstl console`: a resident operator console in the terminal.

The fleet table (poses, modes, battery), the plan and its active items, the events and the
feedback as it arrives; one key per event (1-9) toggles it, `s` sends an estop (latched in
every agent; the banner says when the base station's broadcast confirms it), `r` asks before
it resumes;
a banner says when the base station or a robot is lost. The console keeps one Zenoh session
open, so a key press is one put: it reaches the robots as fast as the message itself, with no
process start-up. The screen is in console_app.py, loaded only when the console runs.
"""

from __future__ import annotations

import argparse
import sys

from eventstl.cli.fleet import add_connect_option, add_fleet_option
from eventstl.cli.security import add_security_options, operator_name, security_from_args
from eventstl.wire.identity import OPERATOR_IDENTITY
from eventstl.wire.keys import FleetKeys

CONNECT_TIMEOUT_S = 3.0


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "console",
        help="operator console: live fleet table, a key per event, estop and resume keys",
        description="A resident operator console in the terminal: the fleet (poses, modes, "
        "battery), the plan and active items, events and feedback as they arrive. Keys: 1-9 "
        "toggle the mission's events, s estop (every robot stops and latches), r resume "
        "(asks first), q quit. A banner shows a lost base station or robot.",
    )
    add_connect_option(parser)
    add_fleet_option(parser)
    add_security_options(parser, OPERATOR_IDENTITY)
    parser.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    from eventstl.cli.console_app import ConsoleApp, ConsoleLink
    from eventstl.cli.console_state import ConsoleState
    from eventstl.wire.session import open_client

    keys = FleetKeys(args.fleet)
    security = security_from_args(args, OPERATOR_IDENTITY)
    session = open_client(args.connect, CONNECT_TIMEOUT_S, security=security)
    if session is None:
        sys.stderr.write(f"no Zenoh router answered at {args.connect}\n")
        return 1
    with session:
        link = ConsoleLink(session, keys, ConsoleState(),
                           operator=operator_name(args, OPERATOR_IDENTITY))
        try:
            ConsoleApp(link).run()
        finally:
            link.close()
    return 0

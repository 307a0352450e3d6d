"""`eventstl world`: the world of a full-stack simulation, as `eventstl sim` starts it.

Simulation only: one simulated Create 2 per robot of the base station's mission on a pty, and
their true poses on mocap/{id} (`eventstl.sim.world`). Its flags are checked like every
networked command's: a malformed endpoint or number exits 2 saying what is wrong.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from eventstl.cli.fleet import add_connect_option, add_fleet_option
from eventstl.cli.numbers import TIMEOUT_S, number_in
from eventstl.cli.security import add_security_options, security_from_args
from eventstl.cli.sim import add_world_arguments, world_profile
from eventstl.sim.world import DEFAULT_MOCAP_RATE_HZ, DEFAULT_TIMEOUT_S, MOCAP_IDENTITY, run_world

MAX_RATE_HZ = 1000.0


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "world",
        help="simulation only: simulated Create 2s on ptys and their motion capture",
        description="The world of `eventstl sim`: fetch the base station's mission, serve a "
        "simulated Create 2 on a pty at each robot's start pose, write "
        '{"robots": {id: pty path}} to --ports FILE, and publish their true poses on '
        "eventstl/FLEET/mocap/ID until Ctrl-C/SIGTERM (exit 0). Exit 2 for bad input or no "
        "mission within --timeout.",
    )
    add_connect_option(parser)
    add_fleet_option(parser)
    add_security_options(parser, MOCAP_IDENTITY)
    parser.add_argument("--ports", metavar="FILE", required=True, type=Path,
                        help='where to write {"robots": {id: pty path}} once the robots exist')
    parser.add_argument("--rate", metavar="HZ", type=number_in(0.0, MAX_RATE_HZ, "Hz",
                                                               above_low=True),
                        default=None, help="how often the world looks at the robots (default: "
                        f"the world profile's mocap rate, {DEFAULT_MOCAP_RATE_HZ:g} Hz in the "
                        "ideal world)")
    parser.add_argument("--timeout", metavar="S", type=TIMEOUT_S, default=DEFAULT_TIMEOUT_S,
                        help="seconds to wait for the router and the base station's mission "
                        f"(default {DEFAULT_TIMEOUT_S:g})")
    add_world_arguments(parser)
    parser.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    security = security_from_args(args, MOCAP_IDENTITY)
    return run_world(args.connect, args.fleet, args.ports, args.rate, args.timeout,
                     world_profile(args), security)

"""`eventstl world`: the world of a full-stack simulation, as `eventstl sim` starts it.

Simulation only: one simulated Create 2 per robot of the base station's mission on a pty, and
their true poses on mocap/{id} (`eventstl.sim.world`). Its flags are checked like every
networked command's: a malformed endpoint or number exits 2 saying what is wrong. The stack
starts it as `python -m eventstl.cli.world`, which loads this command alone, not the whole
CLI: on a loaded machine every import delays the robots' start. Also home of --world/--seed,
which `sim` and `sweep` share.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from eventstl.cli import _Parser, run_command
from eventstl.cli.endpoints import CONNECT_ENDPOINT
from eventstl.cli.numbers import TIMEOUT_S, number_in
from eventstl.cli.security import add_security_options, security_from_args
from eventstl.sim.profiles import WorldProfile, resolve_profile
from eventstl.sim.world import DEFAULT_MOCAP_RATE_HZ, DEFAULT_TIMEOUT_S, MOCAP_IDENTITY, run_world
from eventstl.spec.errors import MissionError
from eventstl.wire.keys import DEFAULT_ENDPOINT, DEFAULT_FLEET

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
    add_arguments(parser)
    parser.set_defaults(run=run)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--connect", metavar="EP", type=CONNECT_ENDPOINT, default=None,
                        help=f"Zenoh endpoint of the base station (default {DEFAULT_ENDPOINT})")
    parser.add_argument("--fleet", metavar="NAME", default=DEFAULT_FLEET,
                        help=f"fleet name (default {DEFAULT_FLEET!r})")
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


def run(args: argparse.Namespace) -> int:
    security = security_from_args(args, MOCAP_IDENTITY)
    return run_world(args.connect, args.fleet, args.ports, args.rate, args.timeout,
                     world_profile(args), security)


def add_world_arguments(parser: argparse.ArgumentParser) -> None:
    """--world and --seed, shared by `sim` and `sweep`."""
    parser.add_argument("--world", metavar="PROFILE", default="ideal",
                        help="world profile: ideal (default), realistic, harsh or FILE.yaml "
                        "(wheel lag and slip, mocap latency and dropouts, network, clocks; "
                        "see docs/world-profiles.md)")
    parser.add_argument("--seed", metavar="N", type=int, default=None,
                        help="seed of the world's random draws (default: the profile's)")


def world_profile(args: argparse.Namespace) -> WorldProfile:
    """The profile of --world and --seed (MissionError for a bad seed or profile)."""
    if args.seed is not None and not 0 <= args.seed < 2**32:
        raise MissionError(f"--seed must be in [0, 2^32), got {args.seed}")
    return resolve_profile(args.world, args.seed)


def main(argv: list[str] | None = None) -> int:
    """`python -m eventstl.cli.world ...`: the same command as `eventstl world ...`."""
    parser = _Parser(prog="eventstl world")
    add_arguments(parser)
    parser.set_defaults(run=run, command="world")
    return run_command(parser.parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())

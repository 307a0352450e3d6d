"""`eventstl pki init|issue`: the lab's CA and one key and certificate per identity."""

from __future__ import annotations

import argparse
import sys

from eventstl.spec.errors import MissionError
from eventstl.spec.parser import is_identifier
from eventstl.wire.identity import BASE_IDENTITY, OPERATOR_IDENTITY, Identity, Role
from eventstl.wire.pki import DEFAULT_BASE_HOSTS, init_lab, issue

_ISSUABLE = [role.value for role in Role if role is not Role.BASE]


def _names(text: str, option: str) -> list[str]:
    """NAME,NAME,... of --robots or another role; robot ids must be names a mission can have."""
    names = [name.strip() for name in text.split(",")] if text else []
    if any(not name for name in names):
        raise MissionError(f"{option} {text!r}: expected NAME,NAME,... with no empty names")
    if option == "--robots":
        if not names:
            raise MissionError("--robots: a lab needs at least one robot id, e.g. --robots r1,r2")
        for name in names:
            _check_robot_id(name, option)
    return names


def _check_robot_id(name: str, option: str) -> None:
    if not is_identifier(name):
        raise MissionError(f"{option}: {name!r} is not a robot id a mission can have (ASCII "
                           "letters, digits and _, not starting with a digit)")


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "pki", help="make the lab's CA and certificates for `--secure`",
        description="Make the certificates of a secure lab network. Every identity gets "
        "DIR/NAME.key (mode 0600) and DIR/NAME.pem, signed by the lab CA DIR/ca.pem; the "
        "certificate's common name is NAME and its role decides what NAME may do. DIR/ca.key "
        "signs new identities: keep it on the machine that made it and never copy it to a "
        "robot or the base station (see deploy/README.md).",
    )
    actions = parser.add_subparsers(dest="pki_action", metavar="ACTION", required=True)
    init = actions.add_parser(
        "init", help="a new CA and the base's, robots' and operators' certificates",
        description="Create a new lab CA in DIR and the certificates of the base station "
        "(identity base), of every robot (identity = robot id) and of the named operators, "
        "observers and motion-capture sources. Refuses a DIR that already has a CA.",
    )
    init.add_argument("directory", metavar="DIR", help="where to write the CA and certificates")
    init.add_argument("--robots", metavar="ID,...", required=True,
                      help="robot ids (as in the missions), e.g. r1,r2")
    init.add_argument("--operators", metavar="NAME,...", default=OPERATOR_IDENTITY,
                      help=f"may set events, estop and resume (default {OPERATOR_IDENTITY})")
    init.add_argument("--observers", metavar="NAME,...", default="",
                      help="may only watch (status, recorders); default none")
    init.add_argument("--mocap", metavar="NAME,...", default="",
                      help="motion-capture sources, may publish mocap/* only; default none")
    init.add_argument("--base-host", metavar="HOST", action="append", default=None,
                      help="a host name or address robots use to reach the base station, "
                      f"repeatable (default {' '.join(DEFAULT_BASE_HOSTS)})")
    init.set_defaults(run=run_init)
    add = actions.add_parser(
        "issue", help="add (or re-issue) one identity",
        description="Issue identity NAME with role ROLE from the CA in DIR (which needs "
        "DIR/ca.key), replacing NAME's old key and certificate.",
    )
    add.add_argument("directory", metavar="DIR", help="a directory made by `eventstl pki init`")
    add.add_argument("name", metavar="NAME", help="the identity (a robot's is its id)")
    add.add_argument("--role", choices=_ISSUABLE, required=True, help="what NAME may do")
    add.set_defaults(run=run_issue)


def _cannot_write(error: OSError) -> MissionError:
    return MissionError(f"cannot write: {error.strerror}", error.filename)


def _report(identities: list[Identity]) -> None:
    for identity in identities:
        sys.stdout.write(f"{identity.role.value:9} {identity.name:12} {identity.certificate}  "
                         f"{identity.key}\n")


def run_init(args: argparse.Namespace) -> int:
    try:
        identities = init_lab(
            args.directory, _names(args.robots, "--robots"),
            _names(args.operators, "--operators"), _names(args.observers, "--observers"),
            _names(args.mocap, "--mocap"), hosts=args.base_host or DEFAULT_BASE_HOSTS)
    except OSError as error:
        raise _cannot_write(error) from None
    sys.stdout.write(f"lab CA {args.directory}/ca.pem (its key ca.key stays here)\n")
    _report(identities)
    return 0


def run_issue(args: argparse.Namespace) -> int:
    if args.name == BASE_IDENTITY:
        raise MissionError("the base station's certificate comes from `eventstl pki init` "
                           "(it carries the base's host names)")
    if args.role == Role.ROBOT.value:
        _check_robot_id(args.name, "NAME")
    try:
        _report([issue(args.directory, args.name, Role(args.role))])
    except OSError as error:
        raise _cannot_write(error) from None
    return 0

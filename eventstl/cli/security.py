"""`--secure DIR --identity NAME` for every fleet command, in one place.

With `--secure` a command connects (or, for `base`, listens) over TLS with mutual certificate
authentication as NAME of the lab PKI in DIR (`eventstl pki init`), and its default endpoint is
tls/127.0.0.1:7447 instead of tcp/127.0.0.1:7447. Without it nothing changes: an open network.
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import getpass
import socket
from typing import TYPE_CHECKING

import zenoh

from eventstl.base_station.connections import ConnectionWatch
from eventstl.spec.errors import MissionError
from eventstl.wire.acl import access_control
from eventstl.wire.keys import DEFAULT_ENDPOINT, DEFAULT_SECURE_ENDPOINT, FleetKeys
from eventstl.wire.session import Security

if TYPE_CHECKING:  # the mission parser is the base station's: the option parser needs none
    from eventstl.spec.ast import Mission


def add_security_options(parser: argparse.ArgumentParser, identity: str) -> None:
    """Add `--secure DIR` and `--identity NAME`; `identity` says what NAME defaults to."""
    parser.add_argument(
        "--secure", metavar="DIR", default=None,
        help="use TLS with mutual certificate authentication, with the lab PKI in DIR "
        f"(from `eventstl pki init`); endpoints are then tls/HOST:PORT (default "
        f"{DEFAULT_SECURE_ENDPOINT})",
    )
    parser.add_argument("--identity", metavar="NAME", default=None,
                        help=f"with --secure: whose certificate DIR/NAME.pem to use "
                        f"(default {identity})")


def security_from_args(args: argparse.Namespace, identity: str,
                       endpoint_attr: str = "connect") -> Security | None:
    """The Security of `--secure/--identity` (None without --secure); fills in the default
    endpoint `args.<endpoint_attr>` for the transport chosen, unless a `--config` file says
    where. Bad PKI files raise MissionError.
    """
    if getattr(args, endpoint_attr) is None and getattr(args, "config", None) is None:
        setattr(args, endpoint_attr,
                DEFAULT_ENDPOINT if args.secure is None else DEFAULT_SECURE_ENDPOINT)
    if args.secure is None:
        if args.identity is not None:
            raise MissionError("--identity names a certificate of the lab PKI: give --secure "
                               "DIR as well")
        return None
    return Security.from_directory(args.secure, args.identity or identity)


def operator_name(args: argparse.Namespace, identity: str) -> str:
    """Who sends an operator's command, for the base station's estop broadcast: the identity
    of `--secure` (default `identity`), else user@host on an open network."""
    if args.secure is not None:
        return args.identity or identity
    try:
        user = getpass.getuser()
    except (OSError, KeyError):  # no login name (a container without one): still say where
        user = "?"
    return f"{user}@{socket.gethostname()}"


def router_security(security: Security, directory: str, keys: FleetKeys,
                    mission: Mission) -> Security:
    """The base station's `security` with the access control its router enforces: the
    rights of every identity whose certificate is in `directory`, for `mission`."""
    from eventstl.wire.pki import identities  # X.509: only a secure base station reads it

    rules = access_control(identities(directory), keys,
                           [robot.name for robot in mission.robots], mission.events)
    return dataclasses.replace(security, access_control=rules)


def connection_watch(session: zenoh.Session,
                     security: Security | None) -> contextlib.AbstractContextManager:
    """While entered, the base station reports identities that connect to its router with
    no rights (nothing to watch on an open network)."""
    if security is None or security.access_control is None:
        return contextlib.nullcontext()
    entitled = [subject["id"] for subject in security.access_control["subjects"]]
    return ConnectionWatch(session, entitled)

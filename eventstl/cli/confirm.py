"""An operator's command, put once it can be heard, and the wait for its confirmation.

`event set|clear`, `estop`, `resume` and `pose` all do the same: open a client on --connect as
the operator, listen where the confirmation comes, put the command as soon as a subscriber of
its key is known, and wait for the confirmation until --timeout. A put before any subscriber
is known reaches nobody (a Zenoh session drops samples that no subscriber it knows of wants),
so on a loaded machine a command put right after connecting could be lost without a word.

The command is put once, never repeated: a repeated `resume` could release an estop sent
meanwhile by someone else, a repeated pose would pull back odometry that has moved on. The
confirmations repeat instead (the base station's events and estop broadcasts every second, a
robot's states at its control rate), so a missed first one costs at most one period.
"""

from __future__ import annotations

import argparse
import sys
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import msgspec

from eventstl.cli.security import security_from_args
from eventstl.wire.identity import OPERATOR_IDENTITY
from eventstl.wire.messages import DropCounter
from eventstl.wire.session import declare_json_subscriber, open_client, put_json

MATCH_POLL_S = 0.01
"""How often to look whether a subscriber of the command's key is known yet (s)."""


@dataclass(frozen=True)
class Watch:
    """Where a confirmation may come: `on_payload(key, payload)` gets each valid `kind`
    payload on `key`, decoded into its struct (on a Zenoh thread), and sets the command's
    `done` when it decides."""

    key: str
    kind: str
    on_payload: Callable[[str, Any], None]


def send_and_confirm(args: argparse.Namespace, what: str, key: str, kind: str,
                     payload: msgspec.Struct, watches: Sequence[Watch],
                     done: threading.Event) -> bool | None:
    """Put `payload` (`kind`) on `key` once someone subscribes to it, and wait until `done`
    is set or `args.timeout` (s) has passed since the router answered. Returns whether it
    was put; None when no Zenoh router answered at `args.connect` within `args.timeout`
    (said on stderr: `what` was not sent)."""
    security = security_from_args(args, OPERATOR_IDENTITY)
    session = open_client(args.connect, args.timeout, security=security)
    if session is None:
        sys.stderr.write(f"no Zenoh router answered at {args.connect} within "
                         f"{args.timeout:g} s: {what} not sent\n")
        return None
    sent = False
    with session:
        deadline = time.monotonic() + args.timeout
        subscribers = [declare_json_subscriber(session, watch.key, watch.kind,
                                               watch.on_payload, DropCounter())
                       for watch in watches]
        audience = session.declare_publisher(key)  # asked only who subscribes to `key`
        try:
            while not done.is_set() and (remaining := deadline - time.monotonic()) > 0:
                if not sent and audience.matching_status.matching:
                    put_json(session, key, kind, payload)
                    sent = True
                done.wait(remaining if sent else min(remaining, MATCH_POLL_S))
        finally:
            audience.undeclare()
            for subscriber in subscribers:
                subscriber.undeclare()
    return sent

"""Following the fleet from outside it: who is alive, and what it broadcasts.

The operator tools (`eventstl status`, `eventstl console`) and the launcher all need the same
subscriptions: robots' and base stations' liveliness tokens (with their history, so a tool
that starts late still sees who is up), robot states, the plan and the events. Declared here
once, so the key parsing and sample kinds are read in one place. Callbacks run on Zenoh
threads: keep them short and thread-safe.
"""

from __future__ import annotations

from collections.abc import Callable

import zenoh

from eventstl.wire.keys import ROLE_BASE, ROLE_ROBOT, FleetKeys
from eventstl.wire.messages import DropCounter, EventsPayload, PlanPayload, RobotStatePayload
from eventstl.wire.session import declare_json_subscriber


def declare_alive_subscriber(
    session: zenoh.Session, keys: FleetKeys, role: str, on_change: Callable[[str, bool], None]
) -> zenoh.Subscriber:
    """Follow the liveliness tokens of `role`: `on_change(node_id, alive)` for every token
    that is up when declared and every one that comes or goes after."""

    def on_sample(sample: zenoh.Sample) -> None:
        node = keys.chunk_after(str(sample.key_expr), f"alive/{role}")
        if node is not None:
            on_change(node, sample.kind == zenoh.SampleKind.PUT)

    return session.liveliness().declare_subscriber(keys.any_alive(role), on_sample, history=True)


def declare_fleet_watch(
    session: zenoh.Session,
    keys: FleetKeys,
    drops: DropCounter,
    *,
    robot_token: Callable[[str, bool], None],
    base_token: Callable[[str, bool], None],
    state: Callable[[str, RobotStatePayload], None],
    plan: Callable[[PlanPayload], None],
    events: Callable[[EventsPayload], None],
) -> list[zenoh.Subscriber]:
    """Subscribe to the fleet: robot and base liveliness (`robot_token(id, alive)`,
    `base_token(id, alive)`), robot states (`state(robot_id, payload)`), the plan and the
    events; malformed payloads are counted in `drops`. Undeclare the list to stop."""

    def on_state(key: str, payload: RobotStatePayload) -> None:
        robot = keys.chunk_after(key, "robot")
        if robot is not None:
            state(robot, payload)

    return [
        declare_alive_subscriber(session, keys, ROLE_ROBOT, robot_token),
        declare_alive_subscriber(session, keys, ROLE_BASE, base_token),
        declare_json_subscriber(session, keys.any_robot_state, "robot_state", on_state, drops),
        declare_json_subscriber(session, keys.plan, "plan",
                                lambda _key, payload: plan(payload), drops),
        declare_json_subscriber(session, keys.events, "events",
                                lambda _key, payload: events(payload), drops),
    ]

"""Who may do what on a fleet's keys: the base station router's Zenoh access control, as data.

Rights come from the mission (its robots and events) and the lab's identities (eventstl.wire.pki):
the base publishes the plan, the events broadcast, the feedback broadcast, the estop broadcast
(`estop/state`) and answers the mission query from inside the router, so no remote identity is
granted any of those. A robot publishes only its own state and feedback keys. Everything not
granted here is denied: the router drops it before it reaches any robot.

A right is one `Grant`: a Zenoh message kind, a direction seen from the router (ingress: from
the identity; egress: to it) and the key expressions it covers. `rights()` lists an identity's
grants; `access_control()` is the `access_control` section of the router's Zenoh config;
`allows()` answers "may NAME do this on KEY" the way the router will, without a network.
"""

from __future__ import annotations

import enum
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from typing import Any

import zenoh

from eventstl.wire.identity import Identity, Role
from eventstl.wire.keys import ROLE_BASE, ROLE_ROBOT, ROLE_WORLD, FleetKeys


class Message(enum.Enum):
    """Zenoh's access-control message kinds (zenoh 1.x `AclMessage`)."""

    PUT = "put"
    DELETE = "delete"
    DECLARE_SUBSCRIBER = "declare_subscriber"
    QUERY = "query"
    DECLARE_QUERYABLE = "declare_queryable"
    REPLY = "reply"
    LIVELINESS_TOKEN = "liveliness_token"
    DECLARE_LIVELINESS_SUBSCRIBER = "declare_liveliness_subscriber"
    LIVELINESS_QUERY = "liveliness_query"


class Flow(enum.Enum):
    """Seen from the router: ingress comes from the identity, egress goes to it."""

    INGRESS = "ingress"
    EGRESS = "egress"


@dataclass(frozen=True)
class Grant:
    """`message` in direction `flow` is allowed on every key inside `key_exprs`."""

    message: Message
    flow: Flow
    key_exprs: tuple[str, ...]


@dataclass(frozen=True)
class Uses:
    """What one identity's processes do on the wire, as key expressions."""

    publish: tuple[str, ...] = ()
    subscribe: tuple[str, ...] = ()
    query: tuple[str, ...] = ()
    tokens: tuple[str, ...] = ()
    watch_tokens: tuple[str, ...] = ()


def _grants(uses: Uses, keys: FleetKeys) -> list[Grant]:
    """The grants that let `uses` work through the router, and nothing more."""
    grants = []
    if uses.publish:
        grants.append(Grant(Message.PUT, Flow.INGRESS, uses.publish))
        # A publisher asks the router which subscribers exist and drops samples nobody wants:
        # without this its puts would never leave the process. Knowing who subscribes to
        # what is no secret among the lab's identities.
        grants.append(Grant(Message.DECLARE_SUBSCRIBER, Flow.EGRESS, (f"{keys.prefix}/**",)))
    if uses.subscribe:
        grants.append(Grant(Message.DECLARE_SUBSCRIBER, Flow.INGRESS, uses.subscribe))
        grants.append(Grant(Message.PUT, Flow.EGRESS, uses.subscribe))
    if uses.query:
        grants.append(Grant(Message.QUERY, Flow.INGRESS, uses.query))
        grants.append(Grant(Message.DECLARE_QUERYABLE, Flow.EGRESS, uses.query))
        grants.append(Grant(Message.REPLY, Flow.EGRESS, uses.query))
    if uses.tokens:
        grants.append(Grant(Message.LIVELINESS_TOKEN, Flow.INGRESS, uses.tokens))
    if uses.watch_tokens:
        grants.append(Grant(Message.DECLARE_LIVELINESS_SUBSCRIBER, Flow.INGRESS,
                            uses.watch_tokens))
        grants.append(Grant(Message.LIVELINESS_QUERY, Flow.INGRESS, uses.watch_tokens))
        grants.append(Grant(Message.LIVELINESS_TOKEN, Flow.EGRESS, uses.watch_tokens))
    return grants


def uses_of(identity: Identity, keys: FleetKeys, robots: Sequence[str],
            events: Sequence[str]) -> Uses:
    """What `identity` may do in a mission with `robots` and `events`.

    A robot identity the mission does not have, and the base's own certificate used from
    elsewhere, get nothing.
    """
    watch_everything = Uses(subscribe=(f"{keys.prefix}/**",), query=(keys.mission,),
                            watch_tokens=(f"{keys.prefix}/alive/**",))
    if identity.role is Role.ROBOT and identity.name in robots:
        robot = identity.name
        return Uses(
            publish=(keys.robot_state(robot), keys.robot_feedback(robot)),
            # the base's feedback too: it says when the run ended (no `base_lost` then)
            subscribe=(keys.plan, keys.estop, keys.estop_state, keys.feedback,
                       keys.any_robot_state, keys.mocap(robot), keys.robot_pose(robot)),
            query=(keys.mission,),
            # its token carries its Zenoh session (alive/robot/rX/ZID): one id, one robot
            tokens=(keys.alive(ROLE_ROBOT, robot), f"{keys.alive(ROLE_ROBOT, robot)}/*"),
            # the base's, and its own id's: another agent running as it holds it still
            watch_tokens=(keys.any_alive(ROLE_BASE), f"{keys.alive(ROLE_ROBOT, robot)}/*"),
        )
    if identity.role is Role.OPERATOR:
        return Uses(publish=(*(keys.event(name) for name in events), keys.estop,
                             *(keys.robot_pose(robot) for robot in robots)),
                    subscribe=watch_everything.subscribe, query=watch_everything.query,
                    watch_tokens=watch_everything.watch_tokens)
    if identity.role is Role.OBSERVER:
        return watch_everything
    if identity.role is Role.MOCAP:
        # a simulated world also publishes the true poses (sim/rX/truth), which only a base
        # started with --record-truth (a simulation) listens to
        return Uses(publish=(*(keys.mocap(robot) for robot in robots),
                             *(keys.sim_truth(robot) for robot in robots)),
                    query=(keys.mission,),
                    tokens=(keys.any_alive(ROLE_WORLD),))
    return Uses()


def rights(identity: Identity, keys: FleetKeys, robots: Sequence[str],
           events: Sequence[str]) -> list[Grant]:
    """Every grant of `identity` (empty: it can connect, and do nothing)."""
    return _grants(uses_of(identity, keys, robots, events), keys)


def allows(grants: Iterable[Grant], message: Message, flow: Flow, key_expr: str) -> bool:
    """Whether `grants` let `message` on `key_expr` through, as Zenoh decides: a grant
    covers a key expression it includes."""
    key = zenoh.KeyExpr(key_expr)
    return any(grant.message is message and grant.flow is flow
               and any(zenoh.KeyExpr(granted).includes(key) for granted in grant.key_exprs)
               for grant in grants)


def access_control(identities: Iterable[Identity], keys: FleetKeys, robots: Sequence[str],
                   events: Sequence[str]) -> dict[str, Any]:
    """The `access_control` section of the router's Zenoh config: default deny, one subject
    per certificate common name, one rule per grant."""
    rules: list[dict[str, Any]] = []
    subjects: list[dict[str, Any]] = []
    policies: list[dict[str, Any]] = []
    for identity in identities:
        grants = rights(identity, keys, robots, events)
        if not grants:
            continue
        rule_ids = []
        for grant in grants:
            rule_id = f"{identity.name}/{grant.message.value}/{grant.flow.value}"
            rule_ids.append(rule_id)
            rules.append({"id": rule_id, "permission": "allow", "flows": [grant.flow.value],
                          "messages": [grant.message.value],
                          "key_exprs": list(grant.key_exprs)})
        subjects.append({"id": identity.name, "cert_common_names": [identity.name]})
        policies.append({"id": identity.name, "rules": rule_ids, "subjects": [identity.name]})
    return {"enabled": True, "default_permission": "deny", "rules": rules,
            "subjects": subjects, "policies": policies}

"""The wire between the base station, the robots and the CLI: Zenoh keys and JSON payloads.

`keys` names every key of the wire table (docs/architecture.md), `messages` types the
payloads (one msgspec struct per kind) and checks them, `session` opens Zenoh sessions
(plain or TLS) and puts/subscribes JSON on them, `pki` makes and loads the lab's
certificates and `acl` turns a mission and its identities into the router's access control.
"""

from __future__ import annotations

from eventstl.wire.keys import (
    DEFAULT_ENDPOINT,
    DEFAULT_FLEET,
    ROLE_BASE,
    ROLE_ROBOT,
    FleetKeys,
    check_chunk,
)
from eventstl.wire.messages import (
    KINDS,
    SCHEMAS,
    TYPES,
    WIRE_VERSION,
    BadPayload,
    DropCounter,
    DropRecord,
    activation_from_payload,
    activation_to_payload,
    decode,
    encode,
    estop_payload,
    event_payload,
    events_payload,
    feedback_payload,
    mission_from_payload,
    mission_payload,
    mocap_payload,
    plan_activations,
    plan_payload,
    robot_state_payload,
    set_pose_payload,
)
from eventstl.wire.session import (
    ZenohUnavailable,
    declare_json_subscriber,
    open_session,
    put_json,
    session_config,
)

__all__ = [
    "DEFAULT_ENDPOINT",
    "DEFAULT_FLEET",
    "KINDS",
    "ROLE_BASE",
    "ROLE_ROBOT",
    "SCHEMAS",
    "TYPES",
    "WIRE_VERSION",
    "BadPayload",
    "DropCounter",
    "DropRecord",
    "FleetKeys",
    "ZenohUnavailable",
    "activation_from_payload",
    "activation_to_payload",
    "check_chunk",
    "declare_json_subscriber",
    "decode",
    "encode",
    "estop_payload",
    "event_payload",
    "events_payload",
    "feedback_payload",
    "mission_from_payload",
    "mission_payload",
    "mocap_payload",
    "open_session",
    "plan_activations",
    "plan_payload",
    "put_json",
    "robot_state_payload",
    "set_pose_payload",
    "session_config",
]

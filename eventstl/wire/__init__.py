"""The wire between the base station, the robots and the CLI: Zenoh keys and JSON payloads.

`keys` names every key of the wire table (docs/architecture.md), `messages` types the
payloads (one msgspec struct per kind) and checks them, `mission` builds the mission payload
from a parsed mission and reads it back, `session` opens Zenoh sessions (plain or TLS) and
puts/subscribes JSON on them, `watch` follows a fleet's robots, `ratelimit` bounds what a
subscriber takes, `identity` names the lab's identities and roles, `pki` makes and loads their
certificates and `acl` turns a mission and its identities into the router's access control.

Import the module you need (`from eventstl.wire.session import open_client`): the package
imports none of them, so `eventstl estop` loads no mission parser and no X.509.
"""

"""Opening Zenoh sessions the same way in every process, JSON put/subscribe on them, and
asking the base station for its mission.

Multicast scouting is off unless asked for: sessions find each other only through the
endpoints they are given, so tests on free ports never talk to another run on the machine.
Clients wait for their router by default (a robot may boot before the base station).
With a `Security` every session speaks TLS with mutual certificate authentication only.
"""

from __future__ import annotations

import json
import re
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import msgspec
import zenoh

from eventstl.spec.errors import MissionError
from eventstl.wire.identity import CA_NAME, Identity
from eventstl.wire.keys import DEFAULT_ENDPOINT, DEFAULT_SECURE_ENDPOINT, FleetKeys
from eventstl.wire.messages import BadPayload, DropCounter, MissionPayload, decode, encode
from eventstl.wire.ratelimit import RateLimit

MODES = ("client", "peer", "router")
MISSION_QUERY_TIMEOUT_S = 1.0
"""How long one mission query waits for the base station, and how often `fetch_mission` asks."""

# Zenoh appends the Rust source location to its messages; users do not need it.
_RUST_LOCATION = re.compile(r" at /\S+\.rs:\d+\.?")


class ZenohUnavailable(RuntimeError):
    """The session could not connect to its endpoints in time, or could not listen on them."""


@dataclass(frozen=True)
class Security:
    """TLS with mutual certificate authentication as `identity` of a lab PKI (eventstl pki).

    Both ends present a certificate of the CA `ca` and refuse any other; only `tls/`
    endpoints are used. `access_control` (a router's only) is the Zenoh `access_control`
    section it enforces on everyone who connects (eventstl.wire.acl builds it).
    """

    ca: Path
    identity: Identity
    access_control: dict[str, Any] | None = None

    @classmethod
    def from_directory(cls, directory: str | Path, name: str) -> Security:
        """`name`'s identity in the lab PKI `directory`; a bad directory raises MissionError."""
        # X.509 (cryptography) is loaded only here, when a secure session is asked for.
        from eventstl.wire.pki import load_identity

        identity = load_identity(directory, name)
        return cls(Path(directory) / f"{CA_NAME}.pem", identity)

    def settings(self) -> dict[str, Any]:
        """Zenoh config settings (key path -> value) for TLS with client certificates."""
        tls = "transport/link/tls"
        settings: dict[str, Any] = {
            "transport/link/protocols": ["tls"],
            f"{tls}/root_ca_certificate": str(self.ca),
            f"{tls}/enable_mtls": True,
            f"{tls}/verify_name_on_connect": True,
        }
        for side in ("listen", "connect"):
            settings[f"{tls}/{side}_certificate"] = str(self.identity.certificate)
            settings[f"{tls}/{side}_private_key"] = str(self.identity.key)
        if self.access_control is not None:
            settings["access_control"] = self.access_control
        return settings


def _check_tls_endpoints(endpoints: list[str] | None) -> None:
    for endpoint in endpoints or ():
        if not endpoint.startswith("tls/"):
            raise MissionError(f"a secure session uses tls/HOST:PORT endpoints only, got "
                               f"{endpoint!r}")


def zenoh_reason(error: Exception) -> str:
    """A Zenoh error message without the Rust file locations it carries."""
    return _RUST_LOCATION.sub("", str(error)).strip()


def _endpoint_list(endpoints: str | Sequence[str] | None) -> list[str] | None:
    if endpoints is None:
        return None
    return [endpoints] if isinstance(endpoints, str) else list(endpoints)


def session_config(
    mode: str = "client",
    listen: str | Sequence[str] | None = None,
    connect: str | Sequence[str] | None = None,
    config_file: str | Path | None = None,
    *,
    lease_ms: int | None = None,
    connect_timeout_s: float | None = None,
    multicast_scouting: bool = False,
    security: Security | None = None,
) -> zenoh.Config:
    """The zenoh.Config `open_session` uses; see there. Bad settings raise MissionError."""
    if mode not in MODES:
        raise MissionError(f"Zenoh mode must be one of {', '.join(MODES)}, got {mode!r}")
    listen_endpoints = _endpoint_list(listen)
    connect_endpoints = _endpoint_list(connect)
    settings: dict[str, Any] = {}
    if config_file is None:
        default_endpoint = DEFAULT_ENDPOINT if security is None else DEFAULT_SECURE_ENDPOINT
        if mode == "router" and listen_endpoints is None:
            listen_endpoints = [default_endpoint]
        if mode != "router" and connect_endpoints is None:
            connect_endpoints = [default_endpoint]
        settings["mode"] = mode
        settings["scouting/multicast/enabled"] = multicast_scouting
        if not multicast_scouting:
            # Nothing to discover: else a router waits 0.5 s for scouting replies on open.
            settings["scouting/delay"] = 0
        config = zenoh.Config()
    else:
        try:
            config = zenoh.Config.from_file(str(config_file))
        except zenoh.ZError as error:
            raise MissionError(f"bad Zenoh config: {zenoh_reason(error)}", str(config_file)) \
                from None
    if listen_endpoints is not None:
        settings["listen/endpoints"] = listen_endpoints
    if connect_endpoints is not None:
        settings["connect/endpoints"] = connect_endpoints
    if mode == "client" and (config_file is None or connect_timeout_s is not None):
        waits_forever = connect_timeout_s is None
        settings["connect/timeout_ms"] = -1 if waits_forever else int(connect_timeout_s * 1000)
        settings["connect/exit_on_failure"] = not waits_forever
    if lease_ms is not None:
        settings["transport/link/tx/lease"] = int(lease_ms)
    if security is not None:
        _check_tls_endpoints(listen_endpoints)
        _check_tls_endpoints(connect_endpoints)
        settings.update(security.settings())
    for key, value in settings.items():
        try:
            config.insert_json5(key, json.dumps(value))
        except zenoh.ZError as error:
            raise MissionError(f"bad Zenoh setting {key}={value!r}: {zenoh_reason(error)}") \
                from None
    return config


def open_session(
    mode: str = "client",
    listen: str | Sequence[str] | None = None,
    connect: str | Sequence[str] | None = None,
    config_file: str | Path | None = None,
    *,
    lease_ms: int | None = None,
    connect_timeout_s: float | None = None,
    multicast_scouting: bool = False,
    security: Security | None = None,
) -> zenoh.Session:
    """Open a Zenoh session.

    A router listens on `listen` (default tcp/127.0.0.1:7447); clients and peers connect to
    `connect` (same default). A client waits for its router forever unless
    `connect_timeout_s` is given, then raises ZenohUnavailable when it expires. `lease_ms`
    shortens how long others take to notice this process froze (Zenoh's default is 10 s).
    With `security` the session speaks TLS with mutual certificate authentication only
    (default endpoint tls/127.0.0.1:7447). A JSON5 `config_file`, if given, is the base the
    arguments given overlay (endpoints, lease, timeout, security; its mode and scouting are
    kept, and no default endpoint replaces its own). Bad settings raise MissionError;
    unreachable or busy endpoints, and a peer that refuses our certificate, raise
    ZenohUnavailable.
    """
    config = session_config(
        mode,
        listen,
        connect,
        config_file,
        lease_ms=lease_ms,
        connect_timeout_s=connect_timeout_s,
        multicast_scouting=multicast_scouting,
        security=security,
    )
    try:
        return zenoh.open(config)
    except zenoh.ZError as error:
        raise ZenohUnavailable(zenoh_reason(error)) from None


def open_client(
    connect: str | Sequence[str] | None,
    timeout_s: float,
    *,
    config_file: str | Path | None = None,
    lease_ms: int | None = None,
    security: Security | None = None,
) -> zenoh.Session | None:
    """A client session on `connect` (over what the Zenoh `config_file` says), or
    None if no router answers within `timeout_s`. Bad settings raise MissionError."""
    try:
        return open_session("client", connect=connect, config_file=config_file,
                            lease_ms=lease_ms, connect_timeout_s=timeout_s, security=security)
    except ZenohUnavailable:
        return None


RECORD_PRIORITY = zenoh.Priority.INTERACTIVE_HIGH
"""Zenoh priority of records somebody must see and of operator commands: a queue of their own,
above the streams' (`zenoh.Priority.DATA`)."""


def put_json(session: zenoh.Session, key: str, kind: str, payload: msgspec.Struct) -> None:
    """Validate and put one payload of `kind` on `key` (raises BadPayload if it is wrong).

    Operator commands and one-off records: at RECORD_PRIORITY (see `declare_publisher`)."""
    session.put(key, encode(kind, payload), encoding=zenoh.Encoding.APPLICATION_JSON,
                priority=RECORD_PRIORITY)


def declare_publisher(session: zenoh.Session, key: str, *, droppable: bool) -> zenoh.Publisher:
    """A JSON publisher on `key`.

    `droppable`: a stream whose next sample replaces this one (plans, states at 20-50 Hz):
    sent at once, unbatched. Otherwise a record somebody must see (feedback, events, the estop
    state): Zenoh drops a put that finds no free batch in its priority's queue within 1 ms,
    and on a loaded 2-core machine a few unbatched states fill the data queue while the
    sending thread waits for a core (a CI run lost an agent's `base_back` so). Records go in
    their own, higher-priority queue, batched, so a burst of records shares one batch and the
    streams never crowd them out, in the sender and in the router alike. They are not made
    to block instead: a router pushing a blocking sample to a frozen subscriber stalls
    everything else it receives from the same sender.
    """
    if droppable:
        return session.declare_publisher(key, encoding=zenoh.Encoding.APPLICATION_JSON,
                                         express=True)
    return session.declare_publisher(key, encoding=zenoh.Encoding.APPLICATION_JSON,
                                     priority=RECORD_PRIORITY)


def declare_json_subscriber(
    session: zenoh.Session,
    key_expr: str,
    kind: str,
    on_payload: Callable[[str, Any], None],
    drops: DropCounter,
    limit: RateLimit | None = None,
) -> zenoh.Subscriber:
    """Subscribe to `kind` payloads on `key_expr`; `on_payload(key, payload)` gets valid ones
    (decoded into their struct, messages.TYPES[kind]).

    Malformed payloads are counted in `drops` and never reach `on_payload`; so are, before
    any decoding, those over the `limit` of their key. The callback runs on a Zenoh thread:
    keep it short and thread-safe.
    """

    def on_sample(sample: zenoh.Sample) -> None:
        key = str(sample.key_expr)
        if limit is not None and not limit.allow(key):
            drops.drop(key, f"more than {limit.rate_hz:g} payloads/s (burst "
                            f"{limit.burst:g}): dropped unread")
            return
        payload = drops.decode(kind, key, sample.payload.to_bytes())
        if payload is not None:
            on_payload(key, payload)

    return session.declare_subscriber(key_expr, on_sample)


def query_mission(session: zenoh.Session, keys: FleetKeys,
                  timeout_s: float = MISSION_QUERY_TIMEOUT_S) -> MissionPayload | None:
    """Ask once for the mission payload the base station serves (with its t0, Unix ns).

    None if no base station answers within `timeout_s` (a router with no base station of
    this fleet ends the query at once). A malformed payload raises MissionError.
    """
    for reply in session.get(keys.mission, timeout=timeout_s):
        if reply.ok is None:
            continue
        try:
            return decode("mission", reply.ok.payload.to_bytes())
        except BadPayload as error:
            raise MissionError(f"the base station's mission on {keys.mission} is malformed: "
                               f"{error.reason}") from None
    return None


def fetch_mission(
    session: zenoh.Session,
    keys: FleetKeys,
    stop: threading.Event | None = None,
    on_wait: Callable[[], None] | None = None,
    *,
    timeout_s: float | None = None,
) -> MissionPayload | None:
    """The base station's mission payload, asking every MISSION_QUERY_TIMEOUT_S until one
    answers.

    `on_wait()` is called once, after the first unanswered query. Returns None if `stop` is
    set first or `timeout_s` (default: no limit) passes; a malformed payload raises
    MissionError.
    """
    stop = stop if stop is not None else threading.Event()
    deadline_s = None if timeout_s is None else time.monotonic() + timeout_s
    waited = False
    while not stop.is_set():
        asked_s = time.monotonic()
        payload = query_mission(session, keys)
        if payload is not None:
            return payload
        if not waited and on_wait is not None:
            on_wait()
        waited = True
        # A router with no base station of this fleet answers at once: without the wait this
        # loop would spin and flood the router with queries.
        next_query_s = asked_s + MISSION_QUERY_TIMEOUT_S
        if deadline_s is not None:
            if time.monotonic() >= deadline_s:
                return None
            next_query_s = min(next_query_s, deadline_s)
        stop.wait(max(0.0, next_query_s - time.monotonic()))
    return None

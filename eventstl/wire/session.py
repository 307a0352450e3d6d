"""Opening Zenoh sessions the same way in every process, and JSON put/subscribe on them.

Multicast scouting is off unless asked for: sessions find each other only through the
endpoints they are given, so tests on free ports never talk to another run on the machine.
Clients wait for their router by default (a robot may boot before the base station).
"""

from __future__ import annotations

import json
import re
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import zenoh

from eventstl.spec.errors import MissionError
from eventstl.wire.keys import DEFAULT_ENDPOINT
from eventstl.wire.messages import DropCounter, encode

MODES = ("client", "peer", "router")

# Zenoh appends the Rust source location to its messages; users do not need it.
_RUST_LOCATION = re.compile(r" at /\S+\.rs:\d+\.?")


class ZenohUnavailable(RuntimeError):
    """The session could not connect to its endpoints in time, or could not listen on them."""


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
) -> zenoh.Config:
    """The zenoh.Config `open_session` uses; see there. Bad settings raise MissionError."""
    if config_file is not None:
        try:
            return zenoh.Config.from_file(str(config_file))
        except zenoh.ZError as error:
            raise MissionError(f"bad Zenoh config: {zenoh_reason(error)}", str(config_file)) \
                from None
    if mode not in MODES:
        raise MissionError(f"Zenoh mode must be one of {', '.join(MODES)}, got {mode!r}")
    listen_endpoints = _endpoint_list(listen)
    connect_endpoints = _endpoint_list(connect)
    if mode == "router" and listen_endpoints is None:
        listen_endpoints = [DEFAULT_ENDPOINT]
    if mode != "router" and connect_endpoints is None:
        connect_endpoints = [DEFAULT_ENDPOINT]
    settings: dict[str, Any] = {
        "mode": mode,
        "scouting/multicast/enabled": multicast_scouting,
    }
    if not multicast_scouting:
        # Nothing to discover: without this a router waits 0.5 s for scouting replies on open.
        settings["scouting/delay"] = 0
    if listen_endpoints is not None:
        settings["listen/endpoints"] = listen_endpoints
    if connect_endpoints is not None:
        settings["connect/endpoints"] = connect_endpoints
    if mode == "client":
        waits_forever = connect_timeout_s is None
        settings["connect/timeout_ms"] = -1 if waits_forever else int(connect_timeout_s * 1000)
        settings["connect/exit_on_failure"] = not waits_forever
    if lease_ms is not None:
        settings["transport/link/tx/lease"] = int(lease_ms)
    config = zenoh.Config()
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
) -> zenoh.Session:
    """Open a Zenoh session.

    A router listens on `listen` (default tcp/127.0.0.1:7447); clients and peers connect to
    `connect` (same default). A client waits for its router forever unless
    `connect_timeout_s` is given, then raises ZenohUnavailable when it expires. `lease_ms`
    shortens how long others take to notice this process froze (Zenoh's default is 10 s).
    A JSON5 `config_file`, if given, is used as it is and every other argument is ignored.
    Bad settings raise MissionError; unreachable or busy endpoints raise ZenohUnavailable.
    """
    config = session_config(
        mode,
        listen,
        connect,
        config_file,
        lease_ms=lease_ms,
        connect_timeout_s=connect_timeout_s,
        multicast_scouting=multicast_scouting,
    )
    try:
        return zenoh.open(config)
    except zenoh.ZError as error:
        raise ZenohUnavailable(zenoh_reason(error)) from None


def put_json(session: zenoh.Session, key: str, kind: str, payload: dict[str, Any]) -> None:
    """Validate and put one payload of `kind` on `key` (raises BadPayload if it is wrong)."""
    session.put(key, encode(kind, payload), encoding=zenoh.Encoding.APPLICATION_JSON)


def declare_json_subscriber(
    session: zenoh.Session,
    key_expr: str,
    kind: str,
    on_payload: Callable[[str, dict[str, Any]], None],
    drops: DropCounter,
) -> zenoh.Subscriber:
    """Subscribe to `kind` payloads on `key_expr`; `on_payload(key, payload)` gets valid ones.

    Malformed payloads are counted in `drops` and never reach `on_payload`. The callback runs
    on a Zenoh thread: keep it short and thread-safe.
    """

    def on_sample(sample: zenoh.Sample) -> None:
        key = str(sample.key_expr)
        payload = drops.decode(kind, key, sample.payload.to_bytes())
        if payload is not None:
            on_payload(key, payload)

    return session.declare_subscriber(key_expr, on_sample)

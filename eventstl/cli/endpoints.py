"""Zenoh endpoints on the command line (`--listen EP`, `--connect EP`), checked where argparse
reads them.

A malformed endpoint is bad input like any other: argparse prints `error: argument --listen:
...` saying what is wrong, and exits 2, before Zenoh sees it (Zenoh would refuse it with its
own Rust debug text, or a port of 99999 only once the router tries to listen).
"""

from __future__ import annotations

import argparse
import ipaddress
import re
from collections.abc import Callable

IP_PROTOCOLS = ("tcp", "tls", "udp", "quic", "ws")
"""Zenoh link protocols whose address is HOST:PORT."""
PATH_PROTOCOLS = ("unixsock-stream",)
"""Zenoh link protocols whose address is a file path."""
MAX_ENDPOINT_CHARS = 1024
_HOST_NAME = re.compile(r"[A-Za-z0-9]([A-Za-z0-9-]{0,61}[A-Za-z0-9])?"
                        r"(\.[A-Za-z0-9]([A-Za-z0-9-]{0,61}[A-Za-z0-9])?)*")
_EXAMPLE = "e.g. tcp/127.0.0.1:7447"


def _problem(text: str, lowest_port: int) -> str | None:
    """What is wrong with endpoint `text`, None if nothing is."""
    if len(text) > MAX_ENDPOINT_CHARS:
        return f"longer than {MAX_ENDPOINT_CHARS} characters"
    protocol, slash, rest = text.partition("/")
    if not slash:
        return f"expected PROTOCOL/HOST:PORT, {_EXAMPLE}"
    known = IP_PROTOCOLS + PATH_PROTOCOLS
    if protocol not in known:
        return f"unknown protocol {protocol!r} (one of {', '.join(known)}), {_EXAMPLE}"
    address = re.split(r"[?#]", rest, maxsplit=1)[0]  # Zenoh's ?metadata and #config follow
    if protocol in PATH_PROTOCOLS:
        return None if address else f"expected {protocol}/PATH"
    host, colon, port = address.rpartition(":")
    if not colon or not host:
        return f"expected {protocol}/HOST:PORT, {_EXAMPLE}"
    if not (port.isascii() and port.isdigit()) or not lowest_port <= int(port) <= 65535:
        return f"the port must be a number in {lowest_port}-65535, got {port!r}"
    if host.startswith("[") and host.endswith("]"):
        try:
            ipaddress.IPv6Address(host[1:-1])
        except ValueError:
            return f"{host} is not an IPv6 address"
        return None
    if ":" in host:
        return f"an IPv6 address goes in brackets, e.g. {protocol}/[::1]:7447"
    if re.fullmatch(r"[0-9.]+", host):
        try:
            ipaddress.IPv4Address(host)
        except ValueError:
            return f"{host} is not an IPv4 address"
        return None
    if len(host) > 253 or not _HOST_NAME.fullmatch(host):
        return f"{host!r} is not a host name or IP address"
    return None


def endpoint(lowest_port: int) -> Callable[[str], str]:
    """An argparse `type` for a Zenoh endpoint PROTOCOL/HOST:PORT whose port is at least
    `lowest_port` (0 lets a listening router pick a free port)."""

    def parse(text: str) -> str:
        problem = _problem(text, lowest_port)
        if problem is not None:
            raise argparse.ArgumentTypeError(f"{text!r} is not a Zenoh endpoint: {problem}")
        return text

    return parse


LISTEN_ENDPOINT = endpoint(0)
"""Where a router listens (`base --listen`, `sim --listen`)."""
CONNECT_ENDPOINT = endpoint(1)
"""Where a client finds its router (every `--connect`)."""

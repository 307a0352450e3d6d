"""What the benchmarks that start real processes share."""

from __future__ import annotations

import socket


def free_endpoint() -> str:
    """A Zenoh endpoint on a TCP port the OS just handed out on 127.0.0.1 (another process
    may take it before the router listens: fine for a benchmark)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as probe:
        probe.bind(("127.0.0.1", 0))
        return f"tcp/127.0.0.1:{probe.getsockname()[1]}"

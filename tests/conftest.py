"""Shared fixtures for tests over real Zenoh on 127.0.0.1 (never on the default port 7447).

- `free_port`: a TCP port on 127.0.0.1 that was free a moment ago (for subprocesses to listen on).
- `zenoh_router`: a router session listening on a free port; `.endpoint` is what to connect to.
- `zenoh_client`: call it to open a client session on that router; all are closed afterwards.
- `wait_until`: poll a condition instead of sleeping a fixed time (no wall-clock asserts).

Tests run in collection order (`make test`: `-n 4 --dist loadgroup`); tests that share a
module fixture carry one `xdist_group`, so the fixture is made on one worker, once. Running
every end-to-end test first was tried: four workers' real processes on two cores at once
starve their real-time bounds (docs/test-cost.md).
"""

from __future__ import annotations

import os
import shutil
import signal
import socket
import tempfile
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass

import hypothesis
import pytest
import zenoh

from eventstl.cli import BLAS_THREADS
from eventstl.wire.session import ZenohUnavailable, open_session

ROUTER_OPEN_ATTEMPTS = 5


def free_tcp_port() -> int:
    """A port the OS just handed out on 127.0.0.1; another process may take it before us."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as probe:
        probe.bind(("127.0.0.1", 0))
        return probe.getsockname()[1]


@dataclass
class Router:
    endpoint: str
    session: zenoh.Session


@pytest.fixture
def free_port() -> int:
    return free_tcp_port()


@pytest.fixture
def zenoh_router() -> Iterator[Router]:
    """A Zenoh router on tcp/127.0.0.1:<free port>, closed after the test."""
    for attempt in range(ROUTER_OPEN_ATTEMPTS):
        endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"
        try:
            session = open_session("router", listen=endpoint)
            break
        except ZenohUnavailable:
            if attempt == ROUTER_OPEN_ATTEMPTS - 1:
                raise
    try:
        yield Router(endpoint=endpoint, session=session)
    finally:
        session.close()


@pytest.fixture
def zenoh_client(zenoh_router: Router) -> Iterator[Callable[[], zenoh.Session]]:
    """A factory of client sessions connected to `zenoh_router`."""
    sessions: list[zenoh.Session] = []

    def open_client() -> zenoh.Session:
        session = open_session("client", connect=zenoh_router.endpoint, connect_timeout_s=10.0)
        sessions.append(session)
        return session

    try:
        yield open_client
    finally:
        for session in reversed(sessions):
            session.close()


def poll_until(condition: Callable[[], object], timeout_s: float = 10.0,
                poll_s: float = 0.01) -> bool:
    """True as soon as `condition()` is truthy, False if it is not within `timeout_s`."""
    deadline = time.monotonic() + timeout_s
    while True:
        if condition():
            return True
        if time.monotonic() >= deadline:
            return False
        time.sleep(poll_s)


@pytest.fixture
def wait_until() -> Callable[..., bool]:
    """`wait_until(condition, timeout_s=10.0)`: poll until condition() is truthy."""
    return poll_until


@pytest.fixture(autouse=True)
def own_state_dir(tmp_path_factory, monkeypatch) -> None:
    """Every test's base stations keep their estop latch and run journal in a directory of
    their own (the default is under $XDG_STATE_HOME), so no test sees another's estop."""
    monkeypatch.setenv("XDG_STATE_HOME", str(tmp_path_factory.mktemp("state")))


CACHE_DIR_KEY = pytest.StashKey[str]()


def pytest_configure(config: pytest.Config) -> None:
    """Four things a loaded, backgrounded or fresh run must not trip over.

    One BLAS thread in the workers and what they start, as every `eventstl` process has
    (eventstl.cli.BLAS_THREADS; numpy is not imported yet here).

    The automata cache: the suite gets a fresh one of its own, shared by its xdist workers
    (they inherit the environment), so it pays for Spot as a fresh CI machine does and never
    reads or fills the user's ~/.cache/eventstl. An EVENTSTL_CACHE_DIR already set is kept.

    Hypothesis's default deadline (200 ms per example) is a wall-clock assert: on a loaded
    2-core machine one example of test_onboard_models took 262 ms and failed the suite. The
    properties are what the tests check; how long they take is for the benchmarks.

    A suite started in the background (`nohup make test &`, a non-interactive shell's `&`)
    inherits SIGINT ignored, and so would every command it starts: the Ctrl-C tests send SIGINT
    as a terminal does, to commands that must get Python's default handling of it."""
    os.environ.setdefault("OPENBLAS_NUM_THREADS", BLAS_THREADS)  # as `eventstl` sets it
    if "EVENTSTL_CACHE_DIR" not in os.environ:
        config.stash[CACHE_DIR_KEY] = tempfile.mkdtemp(prefix="eventstl-test-cache-")
        os.environ["EVENTSTL_CACHE_DIR"] = config.stash[CACHE_DIR_KEY]
    hypothesis.settings.register_profile("suite", deadline=None)
    hypothesis.settings.load_profile("suite")
    if signal.getsignal(signal.SIGINT) is signal.SIG_IGN:
        signal.signal(signal.SIGINT, signal.default_int_handler)


def pytest_unconfigure(config: pytest.Config) -> None:
    """Remove the suite's automata cache (in the process that made it)."""
    if CACHE_DIR_KEY in config.stash:
        shutil.rmtree(config.stash[CACHE_DIR_KEY], ignore_errors=True)

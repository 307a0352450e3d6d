"""The operator console's estop key to stopped wheels, on loopback.

The console (`ConsoleApp` on its `ConsoleLink`, as `eventstl console` runs them, driven by
textual's pilot) on the stack of bench_latency: a base station on its router, the agent of r1
and a simulated Create 2. Each trial runs on a fresh stack with r1 driving; the time is from
the key press to the first zero Drive Direct the Create receives (its command log and this
bench share the monotonic clock). `eventstl estop` from a fresh shell spends ~1 s starting
Python before its put: the console's session is already open.
"""

from __future__ import annotations

import asyncio
import importlib
import time

from eventstl.base_station.core import compile_mission
from eventstl.cli.console_app import ConsoleApp, ConsoleLink
from eventstl.cli.console_state import ConsoleState
from eventstl.spec.mission import parse_mission_text
from eventstl.wire.session import open_session

TRIALS = 5


def _latency_bench():
    """bench_latency: its stack and timing helpers."""
    return importlib.import_module("eventstl.bench.bench_latency")


def _trial(latency, compiled) -> float:
    stack = latency._Stack(compiled, events={"go": True})
    session = open_session("client", connect=stack.endpoint, connect_timeout_s=10.0)
    link = ConsoleLink(session, latency.KEYS, ConsoleState())
    try:
        stack.wait_until_moving()

        async def press_estop() -> float:
            async with ConsoleApp(link).run_test() as pilot:
                since_s = time.monotonic()
                await pilot.press("s")
                return latency._drive_after(stack.fake, since_s, moving=False) - since_s

        return asyncio.run(press_estop())
    finally:
        link.close()
        session.close()
        stack.close()


def run(json: bool = False) -> dict:
    latency = _latency_bench()
    compiled = compile_mission(parse_mission_text(latency.MISSION_TEXT, "bench-console.yaml"))
    results = {"console_estop_key_to_wheels_stopped": latency._summary_ms(
        [_trial(latency, compiled) for _ in range(TRIALS)])}
    if not json:
        stop = results["console_estop_key_to_wheels_stopped"]
        print(f"console estop key -> wheels stopped: median {stop['median_ms']} ms, p95 "
              f"{stop['p95_ms']} ms over {stop['samples']} trials")
    return results

"""The operator console's estop key to stopped wheels and to the base's confirmation, loopback.

The console (`ConsoleApp` on its `ConsoleLink`, as `eventstl console` runs them, driven by
textual's pilot) on the stack of bench_latency: a base station on its router, the agent of r1
and a simulated Create 2. Each trial runs on a fresh stack with r1 driving; the time is from
the key press to the first zero Drive Direct the Create receives (its command log and this
bench share the monotonic clock), and to the console holding the stop as confirmed by the base
station's estop broadcast (`StopState.CONFIRMED`; the screen shows it at its next refresh,
within REFRESH_S = 0.2 s). `eventstl estop` from a fresh shell spends
~1 s starting Python before its put: the console's session is already open.
"""

from __future__ import annotations

import asyncio
import importlib
import threading
import time

from eventstl.base_station.core import compile_mission
from eventstl.cli.console_app import ConsoleApp, ConsoleLink
from eventstl.cli.console_state import ConsoleState, StopState
from eventstl.spec.mission import parse_mission_text
from eventstl.wire.session import open_session

TRIALS = 5


def _latency_bench():
    """bench_latency: its stack and timing helpers."""
    return importlib.import_module("eventstl.bench.bench_latency")


def _trial(latency, compiled) -> tuple[float, float]:
    """(key to stopped wheels, key to the console holding the base's confirmation), s."""
    stack = latency._Stack(compiled, events={"go": True})
    session = open_session("client", connect=stack.endpoint, connect_timeout_s=10.0)
    link = ConsoleLink(session, latency.KEYS, ConsoleState())
    try:
        stack.wait_until_moving()

        confirmed_at: list[float] = []

        def watch_confirmation() -> None:  # pilot.press returns only once the screen is idle
            deadline = time.monotonic() + latency.TRIAL_TIMEOUT_S
            while time.monotonic() < deadline and not confirmed_at:
                if link.state.snapshot(time.monotonic()).stop is StopState.CONFIRMED:
                    confirmed_at.append(time.monotonic())
                time.sleep(0.001)

        async def press_estop() -> tuple[float, float]:
            async with ConsoleApp(link).run_test() as pilot:
                watcher = threading.Thread(target=watch_confirmation, daemon=True)
                since_s = time.monotonic()
                watcher.start()
                await pilot.press("s")
                stopped_s = latency._drive_after(stack.fake, since_s, moving=False)
                watcher.join()
                if not confirmed_at:
                    raise TimeoutError("the base station never confirmed the estop")
                return stopped_s - since_s, confirmed_at[0] - since_s

        return asyncio.run(press_estop())
    finally:
        link.close()
        session.close()
        stack.close()


def run(json: bool = False) -> dict:
    latency = _latency_bench()
    compiled = compile_mission(parse_mission_text(latency.MISSION_TEXT, "bench-console.yaml"))
    trials = [_trial(latency, compiled) for _ in range(TRIALS)]
    results = {
        "console_estop_key_to_wheels_stopped": latency._summary_ms([t[0] for t in trials]),
        "console_estop_key_to_base_confirmed": latency._summary_ms([t[1] for t in trials]),
    }
    if not json:
        stop = results["console_estop_key_to_wheels_stopped"]
        confirmed = results["console_estop_key_to_base_confirmed"]
        print(f"console estop key -> wheels stopped: median {stop['median_ms']} ms, p95 "
              f"{stop['p95_ms']} ms; -> confirmed by the base: median "
              f"{confirmed['median_ms']} ms, p95 {confirmed['p95_ms']} ms over "
              f"{stop['samples']} trials")
    return results

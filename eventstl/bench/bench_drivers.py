"""Driver benchmarks: the Create 2 adapter against simulated Create 2s over real ptys.

1. Tick cost: an agent loop at 50 Hz; the time of one read_state() + drive() when the stream
   has delivered (the per-tick cost the onboard agent pays).
2. Command latency: from calling drive() to the simulated robot applying the Drive Direct
   (both use the same monotonic clock).
3. Back-to-back loop: read_state() + drive() with no sleep; read_state() waits for each new
   frame, so the loop locks to the 15 ms stream (66.7 Hz).
4. Fleet: four robots served by one FakeCreateFleet thread, four adapters in threads at 50 Hz;
   tick cost and the age of the state each tick sees.
"""

from __future__ import annotations

import statistics
import threading
import time

from eventstl.drivers.create2 import Create2Driver
from eventstl.drivers.fake_create import FakeCreate2, FakeCreateFleet
from eventstl.drivers.oi import Opcode

TICK_S = 0.02


def _summary_us(samples: list[float]) -> dict:
    ordered = sorted(samples)
    return {
        "median_us": round(statistics.median(ordered) * 1e6, 1),
        "p95_us": round(ordered[int(0.95 * (len(ordered) - 1))] * 1e6, 1),
        "max_us": round(ordered[-1] * 1e6, 1),
        "samples": len(ordered),
    }


def _agent_loop(driver: Create2Driver, ticks: int) -> tuple[list[float], list[float], list[float]]:
    """Ticks at 50 Hz; returns per-tick cost (s), when each drive() was called, state ages (s)."""
    costs, sent_at, ages = [], [], []
    next_tick = time.monotonic()
    for tick in range(ticks):
        next_tick += TICK_S
        start = time.perf_counter()
        state = driver.read_state()
        sent_at.append(time.monotonic())
        driver.drive_wheels(100 + tick % 2, 100 + tick % 2)
        costs.append(time.perf_counter() - start)
        ages.append(state.age_s)
        time.sleep(max(0.0, next_tick - time.monotonic()))
    driver.stop()
    return costs, sent_at, ages


def time_one_robot(ticks: int = 300) -> dict:
    with FakeCreate2() as fake, Create2Driver(fake.port_path) as driver:
        costs, sent_at, ages = _agent_loop(driver, ticks)
        applied = [c.t for c in fake.command_log() if c.opcode == Opcode.DRIVE_DIRECT]
        latencies = [a - s for a, s in zip(applied[:ticks], sent_at, strict=True)]
        start = time.monotonic()
        loops = 200
        for _ in range(loops):
            driver.read_state()
            driver.drive(0.0, 0.0)
        rate_hz = loops / (time.monotonic() - start)
        stats = driver.stats
    return {
        "tick_cost": _summary_us(costs),
        "command_latency": _summary_us(latencies),
        "state_age": _summary_us(ages),
        "back_to_back_rate_hz": round(rate_hz, 1),
        "frames": stats.frames,
        "checksum_errors": stats.checksum_errors,
    }


def time_fleet(robots: int = 4, ticks: int = 250) -> dict:
    results: dict[int, tuple[list[float], list[float], list[float]]] = {}
    with FakeCreateFleet() as fleet:
        fakes = [fleet.add((float(i), 0.0, 0.0)) for i in range(robots)]
        drivers = [Create2Driver(fake.port_path) for fake in fakes]
        for driver in drivers:
            driver.connect()

        def agent(index: int) -> None:
            results[index] = _agent_loop(drivers[index], ticks)

        threads = [threading.Thread(target=agent, args=(i,)) for i in range(robots)]
        for thread in threads:
            thread.start()
        for thread in threads:
            thread.join()
        for driver in drivers:
            driver.shutdown()
    costs = [c for index in results for c in results[index][0]]
    ages = [a for index in results for a in results[index][2]]
    return {"robots": robots, "tick_cost": _summary_us(costs), "state_age": _summary_us(ages)}


def run(json: bool = False) -> dict:
    results = {"one_robot": time_one_robot(), "fleet": time_fleet()}
    if not json:
        one, fleet = results["one_robot"], results["fleet"]
        print(
            f"adapter tick (read_state + drive) at 50 Hz: median {one['tick_cost']['median_us']}"
            f" us, p95 {one['tick_cost']['p95_us']} us; drive -> robot: median "
            f"{one['command_latency']['median_us']} us, p95 {one['command_latency']['p95_us']} us"
        )
        print(
            f"state age at read: median {one['state_age']['median_us']} us; back-to-back loop "
            f"{one['back_to_back_rate_hz']} Hz; {one['frames']} frames, "
            f"{one['checksum_errors']} checksum errors"
        )
        print(
            f"{fleet['robots']} robots, one fleet thread: tick median "
            f"{fleet['tick_cost']['median_us']} us, p95 {fleet['tick_cost']['p95_us']} us; "
            f"state age p95 {fleet['state_age']['p95_us']} us"
        )
    return results


if __name__ == "__main__":
    run()

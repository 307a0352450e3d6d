"""Soak of the Create 2 driver: an agent-like control loop against a simulated Create 2 on a
real pty for EVENTSTL_SOAK_S seconds (default 3600), while the robot's sensor stream is damaged
at EVENTSTL_SOAK_FAULTS_PER_S (default 2) faults a second.

The faults, drawn in turn from a seeded generator (EVENTSTL_SOAK_SEED, default 1):
- garbage: 1-40 random bytes between frames (the firmware's unsolicited text, line noise);
- false header: a 19 and the frame's own length byte, then random bytes (a decoy frame);
- garbage inside a frame: random bytes spliced into the middle of the next frame;
- dropped frame: one frame's worth of bytes lost, at a random point of the stream;
- short frame: 1 to (frame length - 1) bytes lost;
- corrupted bytes: 1-4 bytes with flipped bits.

The loop runs in a process of its own (this module with --loop, as `eventstl robot` runs apart
from the Create) with the agent's driver settings (no wait for a frame, not answering after
0.5 s) at the agent's default 20 Hz, Safe mode, driving a slow circle. It counts ticks planned
(elapsed / period), run, and sent (a Drive Direct written), ticks lost to the link (a read or a
write raised), the max gap between sends and the states' ages; the robot side counts the Drive
Directs it received and the max gap between them, and samples the loop process's RSS. The
odometry's final pose against the simulated robot's true pose shows whether damaged bytes were
ever decoded as motion.
"""

from __future__ import annotations

import json as json_module
import math
import os
import random
import struct
import subprocess
import sys
import threading
import time
from collections import Counter
from dataclasses import asdict

from eventstl.drivers import oi
from eventstl.drivers.create2 import STREAM_FRAME_BYTES, Create2Driver, Create2Error
from eventstl.drivers.fake_create import FakeCreate2
from eventstl.drivers.oi import Opcode
from eventstl.onboard.limits import DEFAULT_RATE_HZ
from eventstl.ticker import Ticker

ONLY_WHEN_ASKED = True
"""`eventstl bench` runs it only as `--only soak`: it takes an hour."""
WHEELS_MM_S = (150, 100)
"""(right, left): a circle of 0.59 m radius, so the robot stays near its start."""
DRIVE_DATA = struct.pack(">hh", *WHEELS_MM_S)
"""A tick's Drive Direct as the robot receives it (the final stop is not a tick)."""
STALE_AFTER_S = 3 * oi.STREAM_PERIOD_S
"""A tick whose newest state is older than this missed at least two frames."""
PROGRESS_PERIOD_S = 60.0
FAULT_KINDS = ("garbage", "false_header", "garbage_in_frame", "dropped_frame", "short_frame",
               "corrupted_bytes")


class _Histogram:
    """Durations (s) in bins 1 % wide, so an hour of ticks costs the loop process no memory
    that grows (its RSS is the driver's)."""

    _BASE = math.log(1.01)

    def __init__(self) -> None:
        self._bins: Counter[int] = Counter()
        self.count = 0
        self.max_s = 0.0

    def add(self, value_s: float) -> None:
        self._bins[math.floor(math.log(max(value_s, 1e-7)) / self._BASE)] += 1
        self.count += 1
        self.max_s = max(self.max_s, value_s)

    def quantile(self, q: float) -> float:
        """The bin's lower edge (s) at which a fraction q of the values is reached."""
        seen = 0
        for key in sorted(self._bins):
            seen += self._bins[key]
            if seen >= q * self.count:
                return math.exp(key * self._BASE)
        return 0.0

    def above(self, limit_s: float) -> int:
        """How many values lie in bins above limit_s (to 1 %)."""
        edge = math.floor(math.log(limit_s) / self._BASE)
        return sum(count for key, count in self._bins.items() if key > edge)


def control_loop(port: str, duration_s: float, rate_hz: float) -> dict:
    """The soak's agent process: tick at rate_hz for duration_s, as RobotAgent drives."""
    driver = Create2Driver(port, "safe", frame_wait_s=0.0, not_answering_after_s=0.5,
                           connect_timeout_s=3.0)
    driver.connect()
    ticker = Ticker(rate_hz)
    ran = sent = 0
    lost: Counter[str] = Counter()
    gaps, ages, costs = _Histogram(), _Histogram(), _Histogram()
    last_sent_s: float | None = None
    print("ready", flush=True)
    start_s = time.monotonic()
    next_progress_s = start_s + PROGRESS_PERIOD_S
    while ticker.wait():
        now_s = time.monotonic()
        if now_s - start_s >= duration_s:
            break
        ran += 1
        try:
            state = driver.read_state()
            ages.add(state.age_s)
            driver.drive_wheels(*WHEELS_MM_S)
        except Create2Error as error:
            lost[type(error).__name__] += 1
            continue
        sent_s = time.monotonic()
        costs.add(sent_s - now_s)
        if last_sent_s is not None:
            gaps.add(sent_s - last_sent_s)
        last_sent_s = sent_s
        sent += 1
        if sent_s >= next_progress_s:
            next_progress_s += PROGRESS_PERIOD_S
            sys.stderr.write(f"soak loop {sent_s - start_s:.0f} s: {sent} sent, lost "
                             f"{dict(lost)}, {driver.stats}\n")
    elapsed_s = time.monotonic() - start_s
    driver.stop()
    time.sleep(0.1)
    final = driver.read_state()  # the frames of the stop: the robot is at rest now
    driver.shutdown()
    return {
        "elapsed_s": round(elapsed_s, 1),
        "ticks_planned": math.ceil(duration_s * rate_hz),  # due at k / rate_hz < duration_s
        "ticks_run": ran,
        "ticks_sent": sent,
        "ticks_lost_to_link": dict(lost),
        "max_send_gap_ms": round(gaps.max_s * 1e3, 1),
        "p99_send_gap_ms": round(gaps.quantile(0.99) * 1e3, 1),
        "late_sends": gaps.above(1.5 / rate_hz),
        "max_tick_cost_ms": round(costs.max_s * 1e3, 2),
        "median_tick_cost_us": round(costs.quantile(0.5) * 1e6, 1),
        "max_state_age_ms": round(ages.max_s * 1e3, 1),
        "stale_states": ages.above(STALE_AFTER_S),
        "driver": asdict(driver.stats),
        "odometry_pose": final.pose,
    }


def _rss_mb(pid: int) -> float:
    with open(f"/proc/{pid}/status") as status:
        for line in status:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024.0
    raise ValueError(f"no VmRSS for process {pid}")


def _inject(fake: FakeCreate2, kind: str, rng: random.Random) -> None:
    """One fault of `kind` in the robot's output stream."""
    noise = bytes(rng.randrange(256) for _ in range(rng.randint(1, 40)))
    if kind == "garbage":
        fake.inject_text(noise)
    elif kind == "false_header":
        fake.inject_text(bytes((oi.STREAM_HEADER, STREAM_FRAME_BYTES - 3)) + noise)
    elif kind == "garbage_in_frame":
        fake.inject_text(noise, inside_next_frame=True)
    elif kind == "dropped_frame":
        fake.drop_output_bytes(STREAM_FRAME_BYTES, after=rng.randrange(STREAM_FRAME_BYTES))
    elif kind == "short_frame":
        fake.drop_output_bytes(rng.randint(1, STREAM_FRAME_BYTES - 1),
                               after=rng.randrange(STREAM_FRAME_BYTES))
    else:
        fake.corrupt_output_bytes(rng.randint(1, 4), after=rng.randrange(STREAM_FRAME_BYTES))


class _RobotSide(threading.Thread):
    """Injects the faults, watches the Drive Directs arrive and samples the loop's RSS."""

    def __init__(self, fake: FakeCreate2, pid: int, duration_s: float, faults_per_s: float,
                 seed: int) -> None:
        super().__init__(name="soak-robot-side", daemon=True)
        self.fake, self.pid, self.duration_s = fake, pid, duration_s
        self.faults_per_s, self.seed = faults_per_s, seed
        self.injected = dict.fromkeys(FAULT_KINDS, 0)
        self.drive_times: list[float] = []
        self.rss: list[tuple[float, float]] = []  # (s since start, MB)
        self.done = threading.Event()

    def run(self) -> None:
        rng = random.Random(self.seed)
        start_s = time.monotonic()
        period_s = 1.0 / self.faults_per_s if self.faults_per_s > 0 else math.inf
        next_fault_s = start_s + period_s
        next_watch_s = start_s
        rss_period_s = max(1.0, self.duration_s / 60.0)
        next_rss_s = start_s
        seen_s = -math.inf
        while not self.done.is_set():
            now_s = time.monotonic()
            if now_s >= next_fault_s and now_s - start_s < self.duration_s - 1.0:
                kind = FAULT_KINDS[rng.randrange(len(FAULT_KINDS))]
                _inject(self.fake, kind, rng)
                self.injected[kind] += 1
                next_fault_s += period_s
            if now_s >= next_watch_s:
                arrived = [command.t for command in self.fake.command_log()
                           if command.t > seen_s and command.opcode == Opcode.DRIVE_DIRECT
                           and command.data == DRIVE_DATA]
                self.drive_times.extend(arrived)
                seen_s = max(arrived, default=seen_s)
                next_watch_s = now_s + 0.5
            if now_s >= next_rss_s:
                try:
                    self.rss.append((round(now_s - start_s, 1), round(_rss_mb(self.pid), 1)))
                except (OSError, ValueError):
                    pass  # the loop process is gone: its result tells why
                next_rss_s += rss_period_s
            self.done.wait(max(0.0, min(next_fault_s, next_watch_s, next_rss_s)
                               - time.monotonic()))


def soak(duration_s: float, faults_per_s: float, seed: int,
         rate_hz: float = DEFAULT_RATE_HZ) -> dict:
    with FakeCreate2((0.0, 0.0, 0.0)) as fake:
        loop = subprocess.Popen(
            [sys.executable, "-m", __spec__.name, "--loop", fake.port_path, str(duration_s),
             str(rate_hz)],
            stdout=subprocess.PIPE, text=True)
        try:
            if loop.stdout.readline().strip() != "ready":
                raise RuntimeError("the soak's control loop did not start")
            robot_side = _RobotSide(fake, loop.pid, duration_s, faults_per_s, seed)
            robot_side.start()
            out = loop.stdout.read()
            loop.wait()
        finally:
            if loop.poll() is None:
                loop.kill()
                loop.wait()
        robot_side.done.set()
        robot_side.join()
        if loop.returncode != 0:
            raise RuntimeError(f"the soak's control loop failed (exit {loop.returncode})")
        result = json_module.loads(out)
        truth = fake.pose()
        stats, link = fake.stats, fake.link_stats
    x, y, theta = result.pop("odometry_pose")
    heading_error = math.remainder(theta - truth[2], math.tau)
    times = robot_side.drive_times
    drive_gaps = [later - earlier for earlier, later in zip(times, times[1:], strict=False)]
    rss = robot_side.rss
    settled = [mb for t, mb in rss if t >= 0.1 * duration_s]
    return {
        "duration_s": duration_s,
        "rate_hz": rate_hz,
        "faults_per_s": faults_per_s,
        "faults_injected": robot_side.injected,
        "loop": result,
        "robot": {
            "frames_sent": stats.frames_sent,
            "tick_drive_directs_received": len(robot_side.drive_times),
            "max_drive_gap_ms": round(max(drive_gaps, default=0.0) * 1e3, 1),
            "bytes_lost": link.bytes_lost,
        },
        "frames_not_decoded": stats.frames_sent - result["driver"]["frames"],
        "odometry_error_mm": round(math.hypot(x - truth[0], y - truth[1]) * 1e3, 1),
        "odometry_heading_error_deg": round(math.degrees(heading_error), 2),
        "rss_mb": {"first": rss[0][1] if rss else None, "after_10pct": settled[0] if settled
                   else None, "max": max(mb for _, mb in rss) if rss else None,
                   "last": rss[-1][1] if rss else None, "samples": rss},
    }


def run(json: bool = False) -> dict:
    result = soak(float(os.environ.get("EVENTSTL_SOAK_S", "3600")),
                  float(os.environ.get("EVENTSTL_SOAK_FAULTS_PER_S", "2")),
                  int(os.environ.get("EVENTSTL_SOAK_SEED", "1")))
    if not json:
        loop, robot, rss = result["loop"], result["robot"], result["rss_mb"]
        print(f"soak {result['duration_s']:g} s at {result['rate_hz']:g} Hz, "
              f"{sum(result['faults_injected'].values())} faults ({result['faults_injected']})")
        print(f"ticks planned {loop['ticks_planned']}, run {loop['ticks_run']}, sent "
              f"{loop['ticks_sent']}, lost to the link {loop['ticks_lost_to_link']}; robot got "
              f"{robot['tick_drive_directs_received']} of their Drive Directs; max gap "
              f"{loop['max_send_gap_ms']} ms sent / {robot['max_drive_gap_ms']} ms received, p99 "
              f"{loop['p99_send_gap_ms']} ms, {loop['late_sends']} late (> 1.5 periods)")
        print(f"frames: {robot['frames_sent']} sent, {result['frames_not_decoded']} not decoded; "
              f"driver {loop['driver']}; {loop['stale_states']} stale states (max age "
              f"{loop['max_state_age_ms']} ms)")
        print(f"odometry vs truth: {result['odometry_error_mm']} mm, "
              f"{result['odometry_heading_error_deg']} deg; loop RSS MB first {rss['first']}, "
              f"after 10% {rss['after_10pct']}, max {rss['max']}, last {rss['last']}")
    return result


if __name__ == "__main__":
    if sys.argv[1:2] == ["--loop"]:
        port, duration, rate = sys.argv[2], float(sys.argv[3]), float(sys.argv[4])
        print(json_module.dumps(control_loop(port, duration, rate)), flush=True)
    else:
        run()

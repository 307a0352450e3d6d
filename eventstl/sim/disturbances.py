"""The imperfect world of `sim --fast`, in virtual time: wheels, motion capture and the network.

Each piece is a small state machine driven by the caller's clock (mission s) and a seeded
`numpy.random.Generator`, so the same profile and seed give the same run:

- `WheelPlant`: the true motion of one robot from its command (motor lag, acceleration limit,
  slip, speed scale, turn over-count, speed noise, firmware speed steps);
- `MocapStream`: frames of one robot's true pose at the mocap rate, noisy, lost in bursts, each
  delivered `latency_s` after capture;
- `Link`: messages (plan, events, robot states) delivered after latency plus jitter, or lost.

`DelayStage` is `Link` for the full stack's real processes, on the wall clock: a thread that
calls each delivery after its drawn delay (or never).
"""

from __future__ import annotations

import dataclasses
import heapq
import itertools
import math
import threading
import time
import zlib
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from typing import Any, Generic, TypeVar

import numpy as np

from eventstl.geometry import wrap_angle
from eventstl.onboard.models import Create2Model, RobotModel
from eventstl.sim.profiles import MocapProfile, NetworkProfile, WorldProfile
from eventstl.spec.ast import ScheduledEvent

NOISE_PERIOD_S = 0.015
"""Wheel-speed noise is redrawn on this grid, like the simulated Create 2's (its OI period)."""

_Item = TypeVar("_Item")


class Link(Generic[_Item]):
    """One direction of the network: each message arrives after latency + U(0, jitter) s, or
    never (probability `loss`); messages may overtake each other, as datagrams do."""

    def __init__(self, network: NetworkProfile, rng: np.random.Generator) -> None:
        self._network = network
        self._rng = rng
        self._in_flight: list[tuple[float, int, float, _Item]] = []
        self._order = itertools.count()

    def send(self, t_s: float, item: _Item) -> None:
        if self._network.loss and self._rng.random() < self._network.loss:
            return
        delay_s = self._network.latency_s
        if self._network.jitter_s:
            delay_s += self._rng.uniform(0.0, self._network.jitter_s)
        heapq.heappush(self._in_flight, (t_s + delay_s, next(self._order), t_s, item))

    def arrivals(self, now_s: float) -> Iterator[tuple[float, _Item]]:
        """(send time s, message) of every message arrived by now, in arrival order."""
        while self._in_flight and self._in_flight[0][0] <= now_s + 1e-9:
            _, _, sent_s, item = heapq.heappop(self._in_flight)
            yield sent_s, item


class DelayStage:
    """One process's receive (or send) path through the profile's network, in real time: a
    function wrapped by `delayed` runs `latency + U(0, jitter)` s after it was called, on this
    stage's thread, or not at all (probability `loss`); calls may overtake each other. With
    every knob 0 the wrapped function is the function itself."""

    def __init__(self, network: NetworkProfile, rng: np.random.Generator) -> None:
        self._network = network
        self._rng = rng
        self._due: list[tuple[float, int, Callable[..., None], tuple]] = []
        self._order = itertools.count()
        self._wake = threading.Condition()
        self._closed = False
        self._thread: threading.Thread | None = None

    @property
    def is_ideal(self) -> bool:
        return self._network == NetworkProfile()

    def delayed(self, deliver: Callable[..., None]) -> Callable[..., None]:
        """`deliver` behind this stage."""
        if self.is_ideal:
            return deliver

        def send(*args: Any) -> None:
            self._send(deliver, args)

        return send

    def _send(self, deliver: Callable[..., None], args: tuple) -> None:
        with self._wake:
            network = self._network
            if self._closed or (network.loss and self._rng.random() < network.loss):
                return
            delay_s = network.latency_s + (self._rng.uniform(0.0, network.jitter_s)
                                           if network.jitter_s else 0.0)
            heapq.heappush(self._due, (time.monotonic() + delay_s, next(self._order),
                                       deliver, args))
            if self._thread is None:
                self._thread = threading.Thread(target=self._run, name="delay-stage",
                                                daemon=True)
                self._thread.start()
            self._wake.notify()

    def _run(self) -> None:
        while True:
            with self._wake:
                while not self._closed and (
                        not self._due or self._due[0][0] > time.monotonic()):
                    self._wake.wait(None if not self._due
                                    else self._due[0][0] - time.monotonic())
                if self._closed:
                    return
                _, _, deliver, args = heapq.heappop(self._due)
            deliver(*args)

    def close(self) -> None:
        """Drop what is still in flight and stop the thread."""
        with self._wake:
            self._closed = True
            self._due.clear()
            self._wake.notify()
        if self._thread is not None:
            self._thread.join(timeout=1.0)


def simulated_agent_link(world: WorldProfile, robot_id: str) -> tuple[DelayStage, float]:
    """The network stage and clock offset (s) of one robot's agent in the full stack, drawn
    from the profile's seed and the robot's name (a seed repeats them; the draws are not those
    of `sim --fast`, the distributions are)."""
    rng = np.random.default_rng([world.seed, zlib.crc32(robot_id.encode())])
    limit_s = world.clocks.offset_s
    offset_s = float(rng.uniform(-limit_s, limit_s)) if limit_s else 0.0
    return DelayStage(world.network, rng), offset_s


def delayed_schedule(schedule: Sequence[ScheduledEvent], network: NetworkProfile,
                     rng: np.random.Generator) -> tuple[ScheduledEvent, ...]:
    """Scheduled event changes as the base station receives them over `network`: each later
    by latency + U(0, jitter) s, or lost (the operator's `event/NAME` puts of a full-stack
    run)."""
    arrived = []
    for event in schedule:
        if network.loss and rng.random() < network.loss:
            continue
        delay_s = network.latency_s + (rng.uniform(0.0, network.jitter_s)
                                       if network.jitter_s else 0.0)
        arrived.append(dataclasses.replace(event, t=event.t + delay_s))
    return tuple(sorted(arrived, key=lambda event: event.t))


class Latest(Generic[_Item]):
    """The newest message (by send time) a receiver has seen on a link, and when it was sent."""

    def __init__(self, link: Link[_Item], initial: _Item) -> None:
        self.link = link
        self.value = initial
        self.sent_s = -math.inf

    def update(self, now_s: float) -> _Item:
        for sent_s, item in self.link.arrivals(now_s):
            if sent_s >= self.sent_s:
                self.sent_s, self.value = sent_s, item
        return self.value


@dataclass(frozen=True)
class MocapFrame:
    """One motion-capture fix: captured at t_s (mission s), pose (x m, y m, theta rad)."""

    t_s: float
    pose: np.ndarray


class MocapStream:
    """Frames of one robot's pose: every 1/rate s, noisy, dropped in geometric bursts (mean
    `dropout_burst_frames`, each frame starting one with `dropout_probability`), and readable
    only `latency_s` after capture."""

    def __init__(self, mocap: MocapProfile, rng: np.random.Generator, start_s: float = 0.0
                 ) -> None:
        self._mocap = mocap
        self._rng = rng
        self._period_s = 1.0 / mocap.rate_hz
        self._next_capture_s = start_s
        self._dropping = 0
        self._pending: list[MocapFrame] = []
        self.latest: MocapFrame | None = None

    def capture(self, t_s: float, true_pose: np.ndarray) -> None:
        """Offer the true pose at t_s; a frame is taken when one is due."""
        if t_s + 1e-9 < self._next_capture_s:
            return
        self._next_capture_s += self._period_s * max(
            1, math.floor((t_s + 1e-9 - self._next_capture_s) / self._period_s) + 1)
        mocap = self._mocap
        if self._dropping == 0 and mocap.dropout_probability \
                and self._rng.random() < mocap.dropout_probability:
            self._dropping = int(self._rng.geometric(1.0 / mocap.dropout_burst_frames))
        if self._dropping > 0:
            self._dropping -= 1
            return
        pose = np.array(true_pose, dtype=float)
        if mocap.position_noise_m:
            pose[:2] += self._rng.normal(0.0, mocap.position_noise_m, 2)
        if mocap.heading_noise_rad:
            pose[2] = wrap_angle(pose[2] + self._rng.normal(0.0, mocap.heading_noise_rad))
        self._pending.append(MocapFrame(t_s, pose))

    def deliver(self, now_s: float) -> MocapFrame | None:
        """The newest frame that has arrived by now (None before the first)."""
        while self._pending and self._pending[0].t_s + self._mocap.latency_s <= now_s + 1e-9:
            self.latest = self._pending.pop(0)
        return self.latest


class WheelPlant:
    """How one robot truly moves under a command held for a physics step.

    A Create 2's command (v m/s, omega rad/s) becomes (right, left) wheel speeds, stepped to the
    firmware's speed quantum; each wheel follows its command through a first-order lag, at most
    `accel_limit_m_s2`; the ground moves by speed_scale * (1 - slip) of the wheel travel plus
    noise, and turns 1/turn_overcount of what the wheels imply. A holonomic robot's (vx, vy,
    omega) goes through the same lag, limit, scale and noise per axis.
    """

    def __init__(self, model: RobotModel, profile: WorldProfile, rng: np.random.Generator) -> None:
        self.model = model
        self._wheels = profile.wheels
        self._create = profile.create
        self._rng = rng
        self._differential = isinstance(model, Create2Model)
        # Plain floats: this runs at every physics step of every robot of every sweep run.
        self._speeds = [0.0] * (2 if self._differential else 3)  # wheels (r, l) or (vx, vy, w)
        self._noise = [0.0] * len(self._speeds)
        self._next_noise_s = 0.0

    def _targets(self, u: np.ndarray) -> list[float]:
        if not self._differential:
            return [float(value) for value in u]
        half = self.model.half_wheelbase_m  # type: ignore[union-attr]
        targets = [float(u[0] + u[1] * half), float(u[0] - u[1] * half)]
        step_m_s = self._wheels.speed_step_mm_s / 1000.0
        return [round(target / step_m_s) * step_m_s for target in targets] if step_m_s else targets

    def step(self, t_s: float, state: np.ndarray, u: np.ndarray, dt_s: float) -> np.ndarray:
        """The true state after holding command u from t_s for dt_s."""
        wheels = self._wheels
        follow = -math.expm1(-dt_s / wheels.motor_lag_s) if wheels.motor_lag_s else 1.0
        limit = wheels.accel_limit_m_s2 * dt_s if wheels.accel_limit_m_s2 else math.inf
        speeds = []
        for speed, target in zip(self._speeds, self._targets(u), strict=True):
            speed += min(max((target - speed) * follow, -limit), limit)
            # A motor told to stop stops: the lag's tail below 1 mm/s is not left to creep.
            speeds.append(0.0 if target == 0.0 and abs(speed) < 1e-3 else speed)
        self._speeds = speeds
        if wheels.speed_noise_mm_s and t_s + 1e-9 >= self._next_noise_s:
            self._noise = list(self._rng.normal(0.0, wheels.speed_noise_mm_s / 1000.0,
                                                len(speeds)))
            self._next_noise_s = t_s + NOISE_PERIOD_S
        keep = (1.0 - wheels.slip_fraction) * self._create.speed_scale
        ground = [speed * keep + noise if speed else 0.0
                  for speed, noise in zip(speeds, self._noise, strict=True)]
        if self._differential:
            half = self.model.half_wheelbase_m  # type: ignore[union-attr]
            command = (0.5 * (ground[0] + ground[1]),
                       (ground[0] - ground[1]) / (2.0 * half) / self._create.turn_overcount)
        else:
            command = (ground[0], ground[1], ground[2] / self._create.turn_overcount)
        return self.model.integrate(state, command, dt_s)  # type: ignore[arg-type]

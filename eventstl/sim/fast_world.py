"""What `sim --fast` puts between the planner, the controllers and the robots: a world profile.

`FastWorld` holds the true poses and, per robot, a `WheelPlant`, a `MocapStream`, the links
that carry its state to the base station and the other robots and the plan back, and its clock
offset. Each robot acts as an onboard agent does with `--pose mocap`: it takes the newest mocap
fix, predicts it forward to now with the commands it sent since the fix was captured, lagged by
the profile's motor lag (latency compensation), knows the others only by the states they
published, and holds still (with feedback) when its fix is older than the agent's
MOCAP_TIMEOUT_S (onboard/safety.py). In the ideal world every link is instant and every
estimate is the truth, so a run is exactly the undisturbed one: there the poses and plans skip
the links (an instant link hands on what it was given, and N x N sends per tick cost more than
the control step) and every robot sees the one joint state of this tick.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np

from eventstl.activation import Activation
from eventstl.feedback import FeedbackKind
from eventstl.onboard.controller import activations_by_robot
from eventstl.onboard.models import make_model
from eventstl.onboard.prediction import CommandHistory
from eventstl.onboard.safety import MOCAP_TIMEOUT_S
from eventstl.sim.disturbances import Latest, Link, MocapStream, WheelPlant
from eventstl.sim.profiles import WorldProfile
from eventstl.spec.ast import Mission
from eventstl.wire.messages import feedback_payload

PHYSICS_STEP_S = 0.01
"""Wheel dynamics and mocap frames are stepped this finely between control ticks, s (one
frame per step at 100 Hz mocap)."""

NO_FIX_YET = "no motion-capture fix yet"
OVERRUN_STREAM = 0x0CE5
"""Overrun draws come from their own stream of the seed, so turning them on leaves every other
draw of a seed as it was."""


class FastWorld:
    """The true world and every robot's view of it, stepped by `run_fast`."""

    def __init__(self, mission: Mission, start: np.ndarray, world: WorldProfile) -> None:
        self.world = world
        self.ideal = world.is_ideal
        self.names = mission.robot_names
        count = len(self.names)
        seeds = np.random.SeedSequence(world.seed).spawn(count * count + 4 * count + 2)
        rngs = iter(np.random.default_rng(seed) for seed in seeds)
        self.models = [make_model(robot) for robot in mission.robots]
        self.truth = [np.array(start[3 * i:3 * i + 3], dtype=float) for i in range(count)]
        self.plants = [WheelPlant(model, world, next(rngs)) for model in self.models]
        self.mocap = [MocapStream(world.mocap, next(rngs)) for _ in range(count)]
        offsets = next(rngs).uniform(-world.clocks.offset_s, world.clocks.offset_s, count)
        self.offsets_s = offsets if world.clocks.offset_s else np.zeros(count)
        self.events: Link[Any] = Link(world.network, next(rngs))
        # states[i][j]: what receiver i (count = the base station) last heard from robot j.
        self._states = [[Latest(Link(world.network, next(rngs)), self.truth[j].copy())
                         for j in range(count)] for _ in range(count + 1)]
        self._plans = [Latest(Link(world.network, next(rngs)), ()) for _ in range(count)]
        self._commands = [CommandHistory(world.wheels.motor_lag_s) for _ in range(count)]
        self._joint: np.ndarray | None = None
        """Ideal world: this tick's estimates stacked, the state every robot sees."""
        self._estimates: list[np.ndarray] = [pose.copy() for pose in self.truth]
        self._sent_s = -math.inf
        self._active: Sequence[Activation] | None = None
        self._own_plans: dict[str, tuple[Activation, ...]] = {}
        """Ideal world: the last plan split by robot, kept while the planner hands the same
        activations (the controllers then skip re-reading an unchanged plan)."""
        self._holding: list[str | None] = [None] * count
        self._overruns = np.random.default_rng([world.seed, OVERRUN_STREAM])
        self._fix_t = [-math.inf] * count
        for stream, pose in zip(self.mocap, self.truth, strict=True):
            stream.capture(0.0, pose)

    def event_arrivals(self, t: float) -> list[Any]:
        return [values for _, values in self.events.arrivals(t)]

    def sense(self, t: float) -> list[np.ndarray]:
        """Every robot's own pose estimate at t, also published as its state message."""
        estimates = [pose.copy() for pose in self.truth]
        if not self.ideal:
            for index, stream in enumerate(self.mocap):
                frame = stream.deliver(t)
                if frame is None:
                    estimates[index] = self._states[index][index].value.copy()
                    continue
                self._fix_t[index] = frame.t_s
                estimates[index] = self._commands[index].predict(self.models[index], frame.pose,
                                                                 frame.t_s, t)
        if self.ideal:
            self._estimates, self._joint, self._sent_s = estimates, None, t
            return estimates
        for index, pose in enumerate(estimates):
            for receiver in self._states:
                receiver[index].link.send(t, pose.copy())
        return estimates

    def states_at_base(self, t: float) -> dict[str, tuple[np.ndarray, float]]:
        """Each robot's newest state the base station has heard by t: (pose, sent at s)."""
        if self.ideal:
            return {name: (pose, self._sent_s)
                    for name, pose in zip(self.names, self._estimates, strict=True)}
        return {name: (latest.update(t), latest.sent_s)
                for name, latest in zip(self.names, self._states[-1], strict=True)}

    def view(self, index: int, t: float, own: np.ndarray) -> np.ndarray:
        """The joint state robot `index` controls with: its estimate, the others' last states
        (ideal world: the same read-only array for every robot, `own` among the estimates)."""
        if self.ideal:
            if self._joint is None:
                self._joint = np.concatenate(self._estimates)
                self._joint.flags.writeable = False
            return self._joint
        poses = [latest.update(t) for latest in self._states[index]]
        poses[index] = own
        return np.concatenate(poses)

    def send_plan(self, t: float, active: Sequence[Activation]) -> None:
        """Send each robot its own CBFs of the plan (what its controller acts on)."""
        if self.ideal:
            if active is not self._active:
                self._active = active
                self._own_plans = {name: tuple(plan)
                                   for name, plan in activations_by_robot(active).items()}
            return
        own = activations_by_robot(active)
        for name, latest in zip(self.names, self._plans, strict=True):
            latest.link.send(t, own.get(name, ()))

    def plan_at(self, index: int, t: float) -> tuple[Activation, ...]:
        if self.ideal:
            return self._own_plans.get(self.names[index], ())
        return self._plans[index].update(t)

    def robot_time(self, index: int, t: float) -> float:
        """Mission time on robot `index`'s own clock."""
        return t + float(self.offsets_s[index])

    def overrun_periods(self, dt: float) -> int:
        """Control periods (dt s) a robot's tick that starts now takes past its own (0: on
        time): `timing.overrun_s` rounded up to whole periods, with `overrun_probability`."""
        timing = self.world.timing
        if not (timing.overrun_probability and timing.overrun_s) or \
                self._overruns.random() >= timing.overrun_probability:
            return 0
        return max(1, math.ceil(timing.overrun_s / dt - 1e-9))

    def hold_reason(self, index: int, t: float) -> str | None:
        """Why robot `index` must hold still now (its fix is missing or stale), or None."""
        if self.ideal:
            return None
        age_s = t - self._fix_t[index]
        if age_s == math.inf:
            return NO_FIX_YET
        if age_s > MOCAP_TIMEOUT_S:
            return (f"{self.names[index]} stopped: no motion-capture pose for more than "
                    f"{MOCAP_TIMEOUT_S:g} s")
        return None

    def hold_feedback(self, index: int, t: float, hold: str | None) -> list[dict[str, Any]]:
        """Feedback when a stale-pose hold starts or ends, as the onboard agent sends it."""
        was, self._holding[index] = self._holding[index], hold
        name = self.names[index]
        if hold is not None and hold != NO_FIX_YET and was is None:
            return [feedback_payload(t, FeedbackKind.NO_POSE, [], hold)]
        if hold is None and was is not None and was != NO_FIX_YET:
            message = f"{name}: motion-capture poses are back"
            return [feedback_payload(t, FeedbackKind.POSE_BACK, [], message)]
        return []

    def advance(self, t: float, commands: Sequence[np.ndarray], dt: float) -> None:
        """Move the true world from t to t + dt under the commands, taking mocap frames."""
        if self.ideal:
            self.truth = [model.integrate(pose, u, dt)
                          for model, pose, u in zip(self.models, self.truth, commands,
                                                    strict=True)]
            return
        for index, u in enumerate(commands):
            self._commands[index].record(t, u)
        substeps = max(1, math.ceil(dt / PHYSICS_STEP_S - 1e-9))
        step_s = dt / substeps
        for k in range(substeps):
            now_s = t + k * step_s
            for index, (plant, u) in enumerate(zip(self.plants, commands, strict=True)):
                self.truth[index] = plant.step(now_s, self.truth[index], u, step_s)
                self.mocap[index].capture(now_s + step_s, self.truth[index])

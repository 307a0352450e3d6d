"""The nominal controller (paper Sec. V-C): where a robot would go if no CBF held it back.

It heads at full speed for a goal point inside the active reach set(s), slowing down near it;
the QP then bends that command as little as it can to satisfy the CBFs. A reach is dropped
from the plan the moment it holds, at the edge of its disk; a robot that stopped there would
wall off the goals behind it (a ring of them in a dense crossing), so once no reach is open
the robot settles on into the goal point it was heading for. Goals come in two
kinds: disks around a point (`dist(r, [x, y]) < r`), which give a goal point, and any other
predicate, for which the robot follows the gradient of h until h clears its goal level.
The result is a desired velocity of the control point (x, y, theta); the robot model turns it
into a command within its bounds. A Create 2 whose goal lies behind it backs up to it instead
of turning around (a 180-degree turn costs it about 1.3 s, which a deadline such as the
physical demo's 10 s round trip cannot spare: docs/world-profiles.md), but not in a crowd
(a separation barrier below `reverse_clearance_m`), where it would lead with its blind side
into its neighbours; `reverse=False` keeps it driving forwards, where a robot must not back up
blind (no cliff sensors or bumper at the back).

A CBF-QP alone deadlocks when two robots meet head-on: the separation row cancels exactly the
part of the command that points at the other robot and nothing is left to go around it. So
near a shared HOLD barrier (a separation) the nominal command also steers to the robot's
right, in proportion to how hard it pushes into the barrier. Every robot follows the same rule,
so two robots on a collision course pass each other left shoulder to left shoulder.

A parked robot (no reach open, and settled) gives way: a neighbour that comes within
`give_way_m` of their separation's barrier makes it back away. Robots with a goal to reach, or
still settling into the one they met, go first; the parked one has nothing to lose (its safety
rows still hold). Without it a robot parked on a goal that another robot must reach later
walls the goal off (r4 on r2's goal in the paper's four-robot example, on Create 2s).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from eventstl.onboard.models import Create2Model, RobotModel


@dataclass(frozen=True)
class NominalSettings:
    slow_radius_m: float = 0.3
    """Within this distance of the goal point the speed falls linearly to zero."""
    settle_time_s: float = 0.5
    """Predicates without a goal point: close the gap to the goal level in about this time."""
    intersection_rounds: int = 20
    """Alternating projections used to find a point inside several goal disks at once."""
    pass_distance_m: float = 1.0
    """Within this barrier value of a shared HOLD the robot starts steering to its right."""
    settle_radius_m: float = 0.05
    """A robot settling into the goal point it met stops settling this close to it."""
    give_way_m: float = 0.15
    """A parked robot (no reach open, settled) backs away from a neighbour whose shared HOLD
    barrier is below this (m), at full speed as the barrier reaches 0; 0: never."""
    reverse: bool = True
    """A Create 2 backs towards a goal behind it instead of turning around."""
    reverse_hysteresis_rad: float = 0.3
    """Bearing error beyond 90 deg + this: drive backwards; below 90 deg - this: forwards."""
    reverse_clearance_m: float = 0.5
    """A Create 2 backs up only while every shared HOLD barrier (a separation) is at least this
    (m): in a crowd it turns on the spot instead."""


def disk_goal_point(
    centers: list[tuple[float, float]], radii: list[float], rounds: int
) -> tuple[float, float]:
    """A point inside every disk (centre, radius m) if they overlap, else a compromise.

    One disk: its centre. Several: alternating projections from the mean of the centres onto
    the disks shrunk to half their radius, so the point sits well inside the intersection.
    """
    if len(centers) == 1:
        return centers[0]
    px = sum(c[0] for c in centers) / len(centers)
    py = sum(c[1] for c in centers) / len(centers)
    for _ in range(rounds):
        for (cx, cy), radius in zip(centers, radii, strict=True):
            reach = max(radius, 0.0) / 2.0
            dx, dy = px - cx, py - cy
            distance = math.hypot(dx, dy)
            if distance > reach:
                px, py = cx + dx * reach / distance, cy + dy * reach / distance
    return px, py


class NominalController:
    """Desired control-point velocity from the active reach goals, as a model command.

    Gradients are (d/dx, d/dy, d/dtheta) of h at this robot's control point, as floats.
    """

    def __init__(self, model: RobotModel, settings: NominalSettings) -> None:
        self.model = model
        self.settings = settings
        self._velocity = [0.0, 0.0, 0.0]
        self._centers: list[tuple[float, float]] = []
        self._radii: list[float] = []
        self._neighbours: list[tuple[float, float, float, float]] = []
        """(closeness, away x, away y, barrier m) of each shared HOLD barrier near enough to
        steer by (`add_neighbour`)."""
        self._reversing = False
        self._settle_point: tuple[float, float] | None = None
        """The goal point of the last open disk goals, until settled there."""

    @property
    def settling(self) -> bool:
        """Whether `command(..., settle=True)` would head for a goal point met before."""
        return self._settle_point is not None

    def begin(self) -> None:
        """Forget the previous tick's goals."""
        self._velocity = [0.0, 0.0, 0.0]
        self._centers.clear()
        self._radii.clear()
        self._neighbours.clear()

    def add_disk(self, center: tuple[float, float], radius_m: float) -> None:
        """Reach a disk: the control point should end within radius_m of center."""
        self._centers.append(center)
        self._radii.append(radius_m)

    def add_gradient_goal(
        self, h: float, gradient: tuple[float, float, float], goal_level: float
    ) -> None:
        """Reach h >= goal_level along the gradient of h."""
        shortfall = goal_level - h
        gx, gy, gtheta = gradient
        norm_sq = gx * gx + gy * gy + gtheta * gtheta
        if shortfall <= 0.0 or norm_sq < 1e-12:
            return
        scale = shortfall / self.settings.settle_time_s / norm_sq
        velocity = self._velocity
        velocity[0] += scale * gx
        velocity[1] += scale * gy
        velocity[2] += scale * gtheta

    def add_neighbour(self, barrier: float, gradient: tuple[float, float, float]) -> None:
        """A shared HOLD barrier of value `barrier` and this robot's gradient of it."""
        closeness = 1.0 - barrier / self.settings.pass_distance_m
        norm = math.hypot(gradient[0], gradient[1])
        if (closeness <= 0.0 and barrier >= self.settings.give_way_m) or norm < 1e-9:
            return
        self._neighbours.append((min(max(closeness, 0.0), 1.0), gradient[0] / norm,
                                 gradient[1] / norm, barrier))

    def command(
        self, state: np.ndarray, point_xy: tuple[float, float], detour_rad: float = 0.0,
        settle: bool = False,
    ) -> np.ndarray:
        """The nominal command for the robot at `state` (axle pose) whose control point is at
        `point_xy` (m); zero with no goals.

        `detour_rad` turns the planar velocity that far clockwise (to the robot's right): the
        deadlock detour (see `eventstl.onboard.deadlock`). `settle`: no reach is open, so head
        for the goal point of the disks last open, if not there yet; else that point is
        forgotten.
        """
        velocity = self._velocity
        parked = not self._centers and not any(velocity) and not (settle and self.settling)
        if parked and self._give_way(velocity):
            return self._drive(state, velocity)
        goal = None
        if self._centers:
            goal = self._settle_point = disk_goal_point(
                self._centers, self._radii, self.settings.intersection_rounds
            )
        elif settle:
            goal = self._settle_point
        else:
            self._settle_point = None
        if goal is not None:
            goal_x, goal_y = goal
            dx, dy = goal_x - point_xy[0], goal_y - point_xy[1]
            distance = math.hypot(dx, dy)
            if not self._centers and distance < self.settings.settle_radius_m:
                self._settle_point = None  # settled
            elif distance > 1e-9:
                speed = self.model.max_speed_m_s * min(1.0, distance / self.settings.slow_radius_m)
                velocity[0] += speed * dx / distance
                velocity[1] += speed * dy / distance
        for closeness, away_x, away_y, _ in self._neighbours:
            push = -(velocity[0] * away_x + velocity[1] * away_y)
            if push > 0.0:
                # The right-hand side of the direction (-away_x, -away_y) into the barrier.
                velocity[0] -= closeness * push * away_y
                velocity[1] += closeness * push * away_x
        if detour_rad:
            cos_d, sin_d = math.cos(detour_rad), math.sin(detour_rad)
            velocity[0], velocity[1] = (
                cos_d * velocity[0] + sin_d * velocity[1],
                -sin_d * velocity[0] + cos_d * velocity[1],
            )
        return self._drive(state, velocity)

    def _give_way(self, velocity: list[float]) -> bool:
        """Add to `velocity` (no goal of its own) a push away from every neighbour closer than
        `give_way_m` of their barrier; whether there was one."""
        give_way_m = self.settings.give_way_m
        pushed = False
        for _, away_x, away_y, barrier in self._neighbours:
            if barrier < give_way_m:
                speed = self.model.max_speed_m_s * min(1.0, 1.0 - barrier / give_way_m)
                velocity[0] += speed * away_x
                velocity[1] += speed * away_y
                pushed = True
        return pushed

    def _drive(self, state: np.ndarray, velocity: list[float]) -> np.ndarray:
        """The model's go-to-goal command; a Create 2 backs up to a goal behind it (beyond
        90 deg plus the hysteresis) by driving "forwards" with its heading turned round."""
        if not self.settings.reverse or not isinstance(self.model, Create2Model) or \
                math.hypot(velocity[0], velocity[1]) < 1e-9:
            return self.model.command_from_velocity(state, velocity)
        bearing_error = abs(math.remainder(
            math.atan2(velocity[1], velocity[0]) - float(state[2]), 2.0 * math.pi))
        if bearing_error > 0.5 * math.pi + self.settings.reverse_hysteresis_rad:
            self._reversing = True
        elif bearing_error < 0.5 * math.pi - self.settings.reverse_hysteresis_rad:
            self._reversing = False
        if self._reversing:  # but not in a crowd
            clearance_m = self.settings.reverse_clearance_m
            self._reversing = not any(barrier < clearance_m for *_, barrier in self._neighbours)
        if not self._reversing:
            return self.model.command_from_velocity(state, velocity)
        flipped = np.array([state[0], state[1], float(state[2]) + math.pi])
        u = self.model.command_from_velocity(flipped, velocity)
        u[0] = -u[0]
        return u

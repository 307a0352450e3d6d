"""Create 2 dimensions and plane geometry, in one place (like libcreate's util.h).

Imported by spec, drivers, onboard and sim so that a dimension has one value, an angle one
wrapping convention, a goal disk one type and one rule for how far a robot is from it.
Depends on nothing else in eventstl.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

# --- the Create 2 (iRobot Create 2 OI spec and its drawings) ------------------------------

CREATE2_BODY_RADIUS_M = 0.174
"""Half the Create 2's 348 mm diameter."""
CREATE2_WHEELBASE_M = 0.235
"""Distance between the wheels' contact points."""
CREATE2_WHEEL_DIAMETER_MM = 72.0
CREATE2_COUNTS_PER_REVOLUTION = 508.8
CREATE2_MM_PER_COUNT = math.pi * CREATE2_WHEEL_DIAMETER_MM / CREATE2_COUNTS_PER_REVOLUTION
CREATE2_MAX_WHEEL_SPEED_MM_S = 500
"""The OI's limit on each wheel's speed (Drive, Drive Direct)."""
CREATE2_MAX_WHEEL_SPEED_M_S = CREATE2_MAX_WHEEL_SPEED_MM_S / 1000.0
CREATE2_MAX_DRIVE_RADIUS_MM = 2000
"""The OI's largest turn radius for Drive (larger ones are straight specials)."""

# --- angles -------------------------------------------------------------------------------


def wrap_angle(theta_rad: float) -> float:
    """The same angle in (-pi, pi], rad (atan2's range)."""
    wrapped = math.remainder(theta_rad, 2.0 * math.pi)
    return math.pi if wrapped == -math.pi else wrapped


# --- goal disks ---------------------------------------------------------------------------

REACH_MARGIN_M = 0.05
"""A REACH proposition counts as met at run time once h >= this (units of h: m, rad).

The onboard REACH template drives h to this margin by its deadline, and the planner keeps the
CBF on until the robot is that far inside, rather than dropping it on the boundary where a
little odometry drift would undo it. The monitor still judges h >= 0."""


@dataclass(frozen=True)
class Disk:
    """`dist(robot, center) < radius` (inside) or `> radius` (outside); m."""

    robot: str
    center: tuple[float, float]
    radius: float
    inside: bool


def arrival_margin_m(disk: Disk) -> float:
    """How far past the edge of `disk` a robot must be to have met it: REACH_MARGIN_M, or half
    the radius of an inside disk too small for it."""
    return min(REACH_MARGIN_M, 0.5 * disk.radius) if disk.inside else REACH_MARGIN_M


def disk_travel_m(point: tuple[float, float], disk: Disk) -> float:
    """The shortest distance (m) from `point` to where `disk` counts as met (its edge plus the
    arrival margin); 0 when it is met already."""
    gap = math.dist(point, disk.center) - disk.radius
    return max(0.0, (gap if disk.inside else -gap) + arrival_margin_m(disk))

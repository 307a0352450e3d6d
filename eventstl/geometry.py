"""Create 2 dimensions and plane geometry, in one place (like libcreate's util.h).

Imported by spec, drivers, onboard and sim so that a dimension has one value, an angle one
wrapping convention, a goal disk one type and one rule for how far a robot is from it.
Depends on nothing else in eventstl.
"""

from __future__ import annotations

import itertools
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



def wheel_speeds_mm_s(v_m_s: float, omega_rad_s: float) -> tuple[float, float]:
    """(right, left) wheel speeds in mm/s for a unicycle command (forward m/s, turn rad/s
    counter-clockwise), both scaled down together when one would exceed the wheels' limit, so
    the path's curvature is kept. The one saturation of a Create 2 command."""
    right = v_m_s + 0.5 * CREATE2_WHEELBASE_M * omega_rad_s
    left = v_m_s - 0.5 * CREATE2_WHEELBASE_M * omega_rad_s
    fastest = max(abs(right), abs(left))
    if fastest > CREATE2_MAX_WHEEL_SPEED_M_S:
        right, left = (w * CREATE2_MAX_WHEEL_SPEED_M_S / fastest for w in (right, left))
    return right * 1000.0, left * 1000.0


# --- angles -------------------------------------------------------------------------------


def wrap_angle(theta_rad: float) -> float:
    """The same angle in (-pi, pi], rad (atan2's range)."""
    wrapped = math.remainder(theta_rad, 2.0 * math.pi)
    return math.pi if wrapped == -math.pi else wrapped


# --- goal disks ---------------------------------------------------------------------------

GEOMETRY_TOLERANCE = 1e-9
"""Touching disks count as meeting (h >= 0 is a closed set)."""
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


def disk_region_point(disks: list[Disk]) -> tuple[float, float] | None:
    """A point inside every inside-disk and outside every outside-disk, or None if none exists.

    Exact: with an inside disk the region is compact, so if it is not empty its lowest point
    exists; there only one circle (then it is that inside circle's bottom point) or two
    circles (then it is one of their intersection points) bound it. Checking those finitely
    many candidates decides emptiness. Outside-disks alone never cover the plane.
    """
    if not any(disk.inside for disk in disks):
        right = max(disk.center[0] + disk.radius for disk in disks) + 1.0
        return (right, disks[0].center[1])
    candidates = []
    for disk in disks:
        candidates.append((disk.center[0], disk.center[1] - disk.radius))
        candidates.append(disk.center)
    for first, second in itertools.combinations(disks, 2):
        candidates += circle_intersections(first, second)
    for point in candidates:
        if all(disk_contains(disk, point) for disk in disks):
            return point
    return None


def disk_contains(disk: Disk, point: tuple[float, float]) -> bool:
    distance = math.dist(point, disk.center)
    tolerance = GEOMETRY_TOLERANCE * (1.0 + disk.radius)
    if disk.inside:
        return distance <= disk.radius + tolerance
    return distance >= disk.radius - tolerance


def circle_intersections(first: Disk, second: Disk) -> list[tuple[float, float]]:
    (x1, y1), (x2, y2) = first.center, second.center
    r1, r2 = first.radius, second.radius
    d = math.hypot(x2 - x1, y2 - y1)
    if d == 0.0 or d > r1 + r2 + GEOMETRY_TOLERANCE or d < abs(r1 - r2) - GEOMETRY_TOLERANCE:
        return []
    along = (d * d + r1 * r1 - r2 * r2) / (2.0 * d)
    across = math.sqrt(max(0.0, r1 * r1 - along * along))
    ux, uy = (x2 - x1) / d, (y2 - y1) / d
    mx, my = x1 + along * ux, y1 + along * uy
    return [(mx - across * uy, my + across * ux), (mx + across * uy, my - across * ux)]


def minimal_empty_disk_sets(disks: list[tuple[int, Disk]]) -> list[list[tuple[int, Disk]]]:
    """Every conflicting pair, or else one minimal conflicting subset (by deletion)."""
    pairs = [
        [first, second]
        for first, second in itertools.combinations(disks, 2)
        if disk_region_point([first[1], second[1]]) is None
    ]
    if pairs:
        return pairs
    subset = list(disks)
    for entry in list(subset):
        smaller = [other for other in subset if other is not entry]
        if smaller and disk_region_point([disk for _, disk in smaller]) is None:
            subset = smaller
    return [subset]

"""Wheel calibration of one Create 2 against motion capture: per-wheel scale and wheelbase.

A real Create 2 does not move as commanded: each wheel covers a fraction of the commanded
travel (tyre wear, floor, firmware) and it turns as if its wheels were further apart than
235 mm. `run_calibration` drives straight legs and on-the-spot turns (a square, then a full
spin) while watching the true pose (`pose_now`, motion capture), and `fit_calibration` fits

    true right speed = right_scale * commanded, true left speed = left_scale * commanded,
    turn rate = (true right - true left) / wheelbase_m

from the legs' distances and heading drift and the turns' angles. `WheelCalibration.command`
inverts it: the wheel speeds to send so the robot moves as the nominal model (235 mm, exact
wheels) asked. No I/O here but the driver and the clock the caller passes.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass

from eventstl.drivers.odometry import Pose
from eventstl.geometry import CREATE2_WHEELBASE_M, wrap_angle

SETTLE_S = 0.5
"""Wait after each stop so the robot is still (and the latest mocap fix is of the still robot)."""
SAMPLE_PERIOD_S = 0.02
"""How often the heading is read during a turn, s (unwrapping needs < half a turn between)."""


@dataclass(frozen=True)
class WheelCalibration:
    """Per-wheel scale (true / commanded) and effective wheelbase (m) of one Create 2."""

    right_scale: float = 1.0
    left_scale: float = 1.0
    wheelbase_m: float = CREATE2_WHEELBASE_M

    def __post_init__(self) -> None:
        for name in ("right_scale", "left_scale"):
            if not 0.5 <= getattr(self, name) <= 1.5:
                raise ValueError(f"{name} must be in [0.5, 1.5], got {getattr(self, name):g}")
        if not 0.15 <= self.wheelbase_m <= 0.35:
            raise ValueError(f"wheelbase_m must be in [0.15, 0.35], got {self.wheelbase_m:g}")

    def command(self, right_mm_s: float, left_mm_s: float) -> tuple[float, float]:
        """The (right, left) speeds to send for the nominal robot to do (right, left)."""
        mean = 0.5 * (right_mm_s + left_mm_s)
        half_difference = (0.5 * (right_mm_s - left_mm_s) * self.wheelbase_m
                           / CREATE2_WHEELBASE_M)
        return (mean + half_difference) / self.right_scale, \
            (mean - half_difference) / self.left_scale


@dataclass(frozen=True)
class Segment:
    """One motion of the calibration: wheel speeds (mm/s) held for duration_s, the true pose
    before and after, and the heading turned on the way (rad, unwrapped)."""

    right_mm_s: float
    left_mm_s: float
    duration_s: float
    start: Pose
    end: Pose
    turned_rad: float

    @property
    def straight(self) -> bool:
        return self.right_mm_s == self.left_mm_s


def fit_calibration(segments: list[Segment]) -> WheelCalibration:
    """Scales and wheelbase from straight legs (mean scale from distance, scale difference from
    heading drift) and on-the-spot turns (scale sum over wheelbase from the angle)."""
    legs = [segment for segment in segments if segment.straight]
    turns = [segment for segment in segments
             if segment.right_mm_s == -segment.left_mm_s and segment.right_mm_s != 0]
    if not legs or not turns:
        raise ValueError("calibration needs at least one straight leg and one turn")
    commanded_m = [abs(leg.right_mm_s) / 1000.0 * leg.duration_s for leg in legs]
    travelled_m = [math.dist(leg.start[:2], leg.end[:2]) for leg in legs]
    mean_scale = sum(travelled_m) / sum(commanded_m)
    # (s_r + s_l) / W per turn: turned = (s_r c + s_l c) T / W with c the wheel speed.
    turn_ratio = sum(abs(turn.turned_rad) for turn in turns) / sum(
        abs(turn.right_mm_s) / 1000.0 * turn.duration_s for turn in turns)
    wheelbase_m = 2.0 * mean_scale / turn_ratio
    # Heading drift on a leg: (s_r - s_l) c T / W.
    drift = sum(math.copysign(1.0, leg.right_mm_s) * leg.turned_rad for leg in legs)
    scale_difference = drift * wheelbase_m / sum(commanded_m)
    return WheelCalibration(mean_scale + 0.5 * scale_difference,
                            mean_scale - 0.5 * scale_difference, wheelbase_m)


def run_calibration(
    drive_wheels: Callable[[float, float], object],
    pose_now: Callable[[], Pose],
    *,
    side_m: float = 0.5,
    speed_mm_s: float = 150.0,
    sleep: Callable[[float], None] = time.sleep,
    clock: Callable[[], float] = time.monotonic,
) -> list[Segment]:
    """Drive a square of side_m (four legs, four quarter turns to the left) and one full spin
    at speed_mm_s per wheel; returns every segment with its true poses."""
    leg_s = side_m / (speed_mm_s / 1000.0)
    quarter_s = (math.pi / 2.0) * (CREATE2_WHEELBASE_M / 2.0) / (speed_mm_s / 1000.0)
    plan = [(speed_mm_s, speed_mm_s, leg_s), (speed_mm_s, -speed_mm_s, quarter_s)] * 4
    plan.append((speed_mm_s, -speed_mm_s, 4.0 * quarter_s))
    segments = []
    for right, left, duration_s in plan:
        segments.append(_drive_segment(drive_wheels, pose_now, right, left, duration_s, sleep,
                                       clock))
    return segments


def _drive_segment(drive_wheels: Callable[[float, float], object], pose_now: Callable[[], Pose],
                   right: float, left: float, duration_s: float,
                   sleep: Callable[[float], None], clock: Callable[[], float]) -> Segment:
    start = pose_now()
    turned, heading = 0.0, start[2]
    drive_wheels(right, left)
    began = clock()
    try:
        while clock() - began < duration_s:
            sleep(min(SAMPLE_PERIOD_S, max(0.0, duration_s - (clock() - began))))
            theta = pose_now()[2]
            turned += wrap_angle(theta - heading)
            heading = theta
    finally:
        drive_wheels(0.0, 0.0)
    elapsed_s = clock() - began
    sleep(SETTLE_S)
    end = pose_now()
    turned += wrap_angle(end[2] - heading)
    return Segment(right, left, elapsed_s, start, end, turned)

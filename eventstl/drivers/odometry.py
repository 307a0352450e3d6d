"""Create 2 wheel geometry and encoder odometry (the arc model), shared by the adapter and the
simulated robot so both integrate wheel motion with the same formula."""

from __future__ import annotations

import math

from eventstl.geometry import (
    CREATE2_MAX_WHEEL_SPEED_M_S,
    CREATE2_MM_PER_COUNT,
    CREATE2_WHEELBASE_M,
    wrap_angle,
)

ENCODER_MODULUS = 1 << 16

Pose = tuple[float, float, float]


def arc_step(
    pose: Pose, right_m: float, left_m: float, wheelbase_m: float = CREATE2_WHEELBASE_M
) -> Pose:
    """Pose after the wheels roll right_m and left_m along a circular arc (exact for constant
    wheel speeds over the step); theta is wrapped to (-pi, pi]."""
    x, y, theta = pose
    distance = 0.5 * (right_m + left_m)
    turn = (right_m - left_m) / wheelbase_m
    if abs(turn) < 1e-9:
        x += distance * math.cos(theta + 0.5 * turn)
        y += distance * math.sin(theta + 0.5 * turn)
    else:
        radius = distance / turn
        x += radius * (math.sin(theta + turn) - math.sin(theta))
        y -= radius * (math.cos(theta + turn) - math.cos(theta))
    return x, y, wrap_angle(theta + turn)


def encoder_delta(new_counts: int, old_counts: int) -> int:
    """Signed counts between two 16-bit encoder readings, across the wrap at 65535 -> 0."""
    half = ENCODER_MODULUS // 2
    return (new_counts - old_counts + half) % ENCODER_MODULUS - half


MAX_ENCODER_SPEED_M_S = 1.1 * CREATE2_MAX_WHEEL_SPEED_M_S
"""The fastest a wheel's encoder can count (m/s): the OI's 0.5 m/s limit plus 10 % (the
firmware's speed controller quantises and overshoots its target)."""


class EncoderOdometry:
    """Pose from successive (left, right) encoder readings (packets 43/44).

    Each reading comes with when it was sampled at the earliest and at the latest (monotonic
    s; the caller knows from when it read the port). The first reading only sets the baseline.
    A reading that implies a step longer than the wheels can roll (MAX_ENCODER_SPEED_M_S) from
    the earliest the last ACCEPTED reading was sampled to the latest this one was is set aside
    as suspect and the baseline kept, so a corrupted reading that slipped past the checksum
    costs nothing while frames lost in a row, however many, cost no real motion; if the next
    reading agrees with the suspect one (the counts really jumped, as after a robot reset), the
    baseline moves there. Steps are taken across the 16-bit wrap (`encoder_delta`), which is
    unambiguous for gaps under 27 s at full speed (half the counts: 14.6 m); the driver calls
    a robot silent long before that, and a reconnect rebaselines.
    """

    def __init__(
        self, pose: Pose = (0.0, 0.0, 0.0), wheelbase_m: float = CREATE2_WHEELBASE_M
    ) -> None:
        self._pose: Pose = (float(pose[0]), float(pose[1]), wrap_angle(float(pose[2])))
        self._wheelbase_m = wheelbase_m
        # (left, right) counts and the earliest they were sampled (monotonic s):
        self._last: tuple[tuple[int, int], float] | None = None
        self._suspect: tuple[tuple[int, int], float] | None = None
        self.rejected_steps = 0

    @property
    def pose(self) -> Pose:
        return self._pose

    def set_pose(self, pose: Pose) -> None:
        self._pose = (float(pose[0]), float(pose[1]), wrap_angle(float(pose[2])))

    def rebaseline(self) -> None:
        """Forget the last reading (after a reconnect or robot reset the counts start afresh)."""
        self._last = None
        self._suspect = None

    def update(self, left_counts: int, right_counts: int, sampled_after_s: float = -math.inf,
               sampled_by_s: float = math.inf) -> bool:
        """Integrate one reading, sampled within [sampled_after_s, sampled_by_s] (monotonic s;
        the defaults bound nothing); False if it was set aside as implausible."""
        counts = (left_counts, right_counts)
        reading = (counts, sampled_after_s)
        if self._last is None:
            self._last = reading
            return True
        left_m, right_m = _step_m(self._last[0], counts)
        if max(abs(left_m), abs(right_m)) > _max_step_m(self._last[1], sampled_by_s):
            self.rejected_steps += 1
            suspect, self._suspect = self._suspect, reading
            if suspect is not None and (max(map(abs, _step_m(suspect[0], counts)))
                                        <= _max_step_m(suspect[1], sampled_by_s)):
                self._last = reading
                self._suspect = None
            return False
        self._last = reading
        self._suspect = None
        self._pose = arc_step(self._pose, right_m, left_m, self._wheelbase_m)
        return True


def _max_step_m(earliest_s: float, latest_s: float) -> float:
    """The longest a wheel can roll between readings sampled no earlier than earliest_s and
    no later than latest_s (m)."""
    return MAX_ENCODER_SPEED_M_S * max(0.0, latest_s - earliest_s)


def _step_m(old_counts: tuple[int, int], new_counts: tuple[int, int]) -> tuple[float, float]:
    """(left, right) metres rolled between two encoder readings."""
    return (
        encoder_delta(new_counts[0], old_counts[0]) * CREATE2_MM_PER_COUNT / 1000.0,
        encoder_delta(new_counts[1], old_counts[1]) * CREATE2_MM_PER_COUNT / 1000.0,
    )

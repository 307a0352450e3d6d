"""Create 2 wheel geometry and encoder odometry (the arc model), shared by the adapter and the
simulated robot so both integrate wheel motion with the same formula."""

from __future__ import annotations

import math

from eventstl.geometry import CREATE2_MM_PER_COUNT, CREATE2_WHEELBASE_M, wrap_angle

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


class EncoderOdometry:
    """Pose from successive (left, right) encoder readings (packets 43/44).

    The first reading only sets the baseline. A reading that implies a step longer than
    max_step_m (what the wheels can roll since the last reading; the caller's bound) is set aside
    as suspect and the baseline kept, so one corrupted reading that slipped past the checksum
    costs nothing; if the next reading agrees with the suspect one (the counts really jumped, as
    after a robot reset), the baseline moves there.
    """

    def __init__(
        self, pose: Pose = (0.0, 0.0, 0.0), wheelbase_m: float = CREATE2_WHEELBASE_M
    ) -> None:
        self._pose: Pose = (float(pose[0]), float(pose[1]), wrap_angle(float(pose[2])))
        self._wheelbase_m = wheelbase_m
        self._last_counts: tuple[int, int] | None = None
        self._suspect_counts: tuple[int, int] | None = None
        self.rejected_steps = 0

    @property
    def pose(self) -> Pose:
        return self._pose

    def set_pose(self, pose: Pose) -> None:
        self._pose = (float(pose[0]), float(pose[1]), wrap_angle(float(pose[2])))

    def rebaseline(self) -> None:
        """Forget the last reading (after a reconnect or robot reset the counts start afresh)."""
        self._last_counts = None
        self._suspect_counts = None

    def update(self, left_counts: int, right_counts: int, max_step_m: float = math.inf) -> bool:
        """Integrate one reading; False if it was set aside as implausible."""
        counts = (left_counts, right_counts)
        if self._last_counts is None:
            self._last_counts = counts
            return True
        left_m, right_m = _step_m(self._last_counts, counts)
        if max(abs(left_m), abs(right_m)) > max_step_m:
            self.rejected_steps += 1
            suspect, self._suspect_counts = self._suspect_counts, counts
            if suspect is not None and max(map(abs, _step_m(suspect, counts))) <= max_step_m:
                self._last_counts = counts
                self._suspect_counts = None
            return False
        self._last_counts = counts
        self._suspect_counts = None
        self._pose = arc_step(self._pose, right_m, left_m, self._wheelbase_m)
        return True


def _step_m(old_counts: tuple[int, int], new_counts: tuple[int, int]) -> tuple[float, float]:
    """(left, right) metres rolled between two encoder readings."""
    return (
        encoder_delta(new_counts[0], old_counts[0]) * CREATE2_MM_PER_COUNT / 1000.0,
        encoder_delta(new_counts[1], old_counts[1]) * CREATE2_MM_PER_COUNT / 1000.0,
    )

"""Encoder odometry: the 16-bit wrap, the arc model, and implausible readings."""

from __future__ import annotations

import math

import pytest

from eventstl.drivers.odometry import EncoderOdometry, arc_step, encoder_delta
from eventstl.geometry import CREATE2_MM_PER_COUNT, CREATE2_WHEELBASE_M, wrap_angle

COUNTS_PER_M = 1000.0 / CREATE2_MM_PER_COUNT


@pytest.mark.parametrize(
    ("new", "old", "delta"),
    [(10, 0, 10), (5, 65530, 11), (65530, 5, -11), (0, 0, 0), (32767, 0, 32767)],
)
def test_encoder_delta_wraps_at_16_bits(new, old, delta):
    assert encoder_delta(new, old) == delta


def test_arc_step_straight_turn_and_quarter_circle():
    assert arc_step((0.0, 0.0, 0.0), 0.1, 0.1) == pytest.approx((0.1, 0.0, 0.0))
    turn = arc_step((1.0, 1.0, 0.0), 0.1, -0.1)
    assert turn == pytest.approx((1.0, 1.0, 0.2 / CREATE2_WHEELBASE_M))
    # a quarter circle of radius 1 m, counter-clockwise
    half = CREATE2_WHEELBASE_M / 2
    inner, outer = (1.0 - half) * math.pi / 2, (1.0 + half) * math.pi / 2
    assert arc_step((0.0, 0.0, 0.0), outer, inner) == pytest.approx((1.0, 1.0, math.pi / 2))


def test_wrap_angle_range():
    assert wrap_angle(3 * math.pi / 2) == pytest.approx(-math.pi / 2)
    assert wrap_angle(-math.pi) == math.pi  # (-pi, pi], as atan2


FRAME_S = 0.015
"""The Create's stream period: a frame's encoders are sampled within one of these."""


def frame_window(k: int) -> tuple[float, float]:
    """When frame k (every 15 ms) was sampled at the earliest and the latest (s)."""
    return (k - 1) * FRAME_S, k * FRAME_S


def full_speed_counts(k: int) -> int:
    """Encoder counts after k frames at the 500 mm/s limit."""
    return round(0.5 * k * FRAME_S * COUNTS_PER_M)


def test_odometry_integrates_across_the_wrap():
    odometry = EncoderOdometry((0.0, 0.0, 0.0))
    start = 65536 - 100
    odometry.update(start, start, *frame_window(0))
    for step in range(1, 11):
        counts = (start + 16 * step) % 65536  # 16 counts a frame: nearly full speed
        assert odometry.update(counts, counts, *frame_window(step))
    assert odometry.pose == pytest.approx((160 / COUNTS_PER_M, 0.0, 0.0))


def test_a_step_at_full_speed_is_bounded_by_the_time_since_the_last_accepted_reading():
    odometry = EncoderOdometry()
    odometry.update(0, 0, *frame_window(0))
    # frames 1..9 lost: frame 10 rolled ten frames' worth, which the wheels can
    assert odometry.update(full_speed_counts(10), full_speed_counts(10), *frame_window(10))
    # a corrupted frame 11 (0.2 m in 15 ms) is rejected, and does not become the reference:
    assert not odometry.update(full_speed_counts(11) + 450, full_speed_counts(11),
                               *frame_window(11))
    # frames 12..29 lost: frame 30's step is measured from frame 10, the last accepted one
    assert odometry.update(full_speed_counts(30), full_speed_counts(30), *frame_window(30))
    assert odometry.pose[0] == pytest.approx(full_speed_counts(30) / COUNTS_PER_M)
    assert odometry.rejected_steps == 1


def test_frames_read_together_are_bounded_by_the_whole_read_window():
    """Frames that arrive in one read were each sampled anywhere since the read before it."""
    odometry = EncoderOdometry()
    odometry.update(0, 0, -0.05, 0.0)
    read_after_s, read_at_s = -0.05, 0.3  # late: 3 frames, 8 lost, 9 more, read at once
    counts = [full_speed_counts(k) for k in (*range(1, 4), *range(12, 21))]
    for count in counts:
        assert odometry.update(count, count, read_after_s, read_at_s)
    assert odometry.pose[0] == pytest.approx(counts[-1] / COUNTS_PER_M)


def test_one_corrupted_reading_costs_no_motion():
    odometry = EncoderOdometry()
    odometry.update(1000, 1000, *frame_window(0))
    assert odometry.update(1020, 1020, *frame_window(1))
    assert not odometry.update(1040 + 4096, 1040, *frame_window(2))  # a flipped high bit
    assert odometry.update(1060, 1060, *frame_window(3))
    assert odometry.pose[0] == pytest.approx(60 / COUNTS_PER_M)
    assert odometry.rejected_steps == 1


def test_a_real_jump_is_adopted_after_one_confirming_reading():
    odometry = EncoderOdometry()
    odometry.update(30000, 30000, *frame_window(0))
    assert not odometry.update(0, 0, *frame_window(1))  # the robot was reset
    assert not odometry.update(10, 10, *frame_window(2))  # agrees with the suspect: adopted
    assert odometry.update(30, 30, *frame_window(3))
    assert odometry.pose[0] == pytest.approx(20 / COUNTS_PER_M)


def test_without_sample_times_nothing_is_bounded():
    odometry = EncoderOdometry()
    odometry.update(0, 0)
    assert odometry.update(20000, 20000)
    assert odometry.rejected_steps == 0

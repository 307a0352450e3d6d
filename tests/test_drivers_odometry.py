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


def test_odometry_integrates_across_the_wrap():
    odometry = EncoderOdometry((0.0, 0.0, 0.0))
    start = 65536 - 100
    odometry.update(start, start)
    for step in range(1, 11):
        counts = (start + 50 * step) % 65536
        assert odometry.update(counts, counts, max_step_m=0.05)
    assert odometry.pose == pytest.approx((500 / COUNTS_PER_M, 0.0, 0.0))


def test_one_corrupted_reading_costs_no_motion():
    odometry = EncoderOdometry()
    odometry.update(1000, 1000)
    assert odometry.update(1020, 1020, max_step_m=0.02)
    assert not odometry.update(1040 + 4096, 1040, max_step_m=0.02)  # a flipped high bit
    assert odometry.update(1060, 1060, max_step_m=0.02)
    assert odometry.pose[0] == pytest.approx(60 / COUNTS_PER_M)
    assert odometry.rejected_steps == 1


def test_a_real_jump_is_adopted_after_one_confirming_reading():
    odometry = EncoderOdometry()
    odometry.update(30000, 30000)
    assert not odometry.update(0, 0, max_step_m=0.02)  # the robot was reset
    assert not odometry.update(10, 10, max_step_m=0.02)  # agrees with the suspect: adopted
    assert odometry.update(30, 30, max_step_m=0.02)
    assert odometry.pose[0] == pytest.approx(20 / COUNTS_PER_M)

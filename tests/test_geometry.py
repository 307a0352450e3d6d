"""The neutral geometry: one angle convention, one rule for the distance to a goal disk."""

from __future__ import annotations

import math

import pytest
from hypothesis import given
from hypothesis import strategies as st

from eventstl.geometry import REACH_MARGIN_M, Disk, arrival_margin_m, disk_travel_m, wrap_angle


@given(st.floats(-100.0, 100.0))
def test_wrap_angle_is_the_same_direction_in_minus_pi_exclusive_to_pi(theta):
    wrapped = wrap_angle(theta)
    assert -math.pi < wrapped <= math.pi
    assert math.cos(wrapped) == pytest.approx(math.cos(theta), abs=1e-9)
    assert math.sin(wrapped) == pytest.approx(math.sin(theta), abs=1e-9)


def test_wrap_angle_maps_both_ends_to_pi():
    assert wrap_angle(math.pi) == math.pi
    assert wrap_angle(-math.pi) == math.pi
    assert wrap_angle(3 * math.pi) == pytest.approx(math.pi)


def test_disk_travel_counts_to_the_arrival_margin_inside_the_edge():
    goal = Disk("r1", (2.0, 0.0), 0.5, inside=True)
    assert disk_travel_m((0.0, 0.0), goal) == pytest.approx(1.5 + REACH_MARGIN_M)
    assert disk_travel_m((2.0, 0.0), goal) == 0.0
    assert disk_travel_m((1.5 + 0.5 * REACH_MARGIN_M, 0.0), goal) == pytest.approx(
        0.5 * REACH_MARGIN_M)


def test_a_tiny_goal_disk_asks_half_its_radius_and_an_outside_disk_the_margin_beyond():
    tiny = Disk("r1", (0.0, 0.0), 0.04, inside=True)
    assert arrival_margin_m(tiny) == pytest.approx(0.02)
    assert disk_travel_m((1.0, 0.0), tiny) == pytest.approx(1.0 - 0.04 + 0.02)
    keep_out = Disk("r1", (0.0, 0.0), 1.0, inside=False)
    assert disk_travel_m((0.5, 0.0), keep_out) == pytest.approx(0.5 + REACH_MARGIN_M)
    assert disk_travel_m((3.0, 0.0), keep_out) == 0.0

"""CBF templates and their composition into QP rows."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from eventstl.onboard.cbf import (
    TemplateSettings,
    compose_lse,
    compose_rows,
    hold_barrier,
    reach_barrier,
    reach_deadline,
)

SETTINGS = TemplateSettings()


def test_reach_template_starts_at_zero_and_ends_at_the_margin():
    """At t_int + a the barrier is h - h0 (0 at the activation state); from the deadline on
    it is h - margin, so b >= 0 then means h >= margin."""
    t_int, a, b, h0 = 2.0, 1.0, 11.0, -2.5
    start, start_rate = reach_barrier(h0, t_int + a, t_int, a, b, h0, 0.0, SETTINGS)
    assert start == pytest.approx(0.0)
    end_time = reach_deadline(t_int, a, b, SETTINGS)
    assert end_time == pytest.approx(t_int + b - SETTINGS.finish_early_s)
    rate = (SETTINGS.reach_margin - h0) / (end_time - t_int - a)
    assert start_rate == pytest.approx(-rate)
    for t in (end_time, t_int + b):
        value, value_rate = reach_barrier(0.3, t, t_int, a, b, h0, 0.0, SETTINGS)
        assert value == pytest.approx(0.3 - SETTINGS.reach_margin)
        assert value_rate == 0.0


def test_reach_template_is_linear_in_between():
    t_int, a, b, h0 = 0.0, 0.0, 10.0, -1.0
    end_time = reach_deadline(t_int, a, b, SETTINGS)
    middle = (t_int + a + end_time) / 2
    value, _ = reach_barrier(0.0, middle, t_int, a, b, h0, 0.0, SETTINGS)
    assert value == pytest.approx(-(h0 + SETTINGS.reach_margin) / 2)


def test_short_windows_finish_early_by_a_fraction():
    assert reach_deadline(0.0, 0.0, 2.0, SETTINGS) == pytest.approx(2.0 * 0.9)


def test_offset_makes_the_template_pessimistic_at_both_ends():
    """A Create 2's control point sits l ahead: the level starts l lower and ends l higher."""
    offset = 0.1
    start, _ = reach_barrier(-1.0, 0.0, 0.0, 0.0, 10.0, -1.0, offset, SETTINGS)
    assert start == pytest.approx(offset)
    end, _ = reach_barrier(0.0, 10.0, 0.0, 0.0, 10.0, -1.0, offset, SETTINGS)
    assert end == pytest.approx(-SETTINGS.reach_margin - offset)


def test_unbounded_reach_holds_its_ground():
    value, rate = reach_barrier(-0.5, 100.0, 0.0, 0.0, math.inf, -1.0, 0.0, SETTINGS)
    assert (value, rate) == (pytest.approx(0.5), 0.0)


def test_hold_template_is_h_minus_margin():
    value, rate = hold_barrier(0.4, 0.1, SETTINGS)
    assert value == pytest.approx(0.4 - SETTINGS.hold_margin - 0.1)
    assert rate == 0.0


def test_row_bounds_are_the_cbf_condition_with_shares():
    lower = compose_rows([0.2, -0.1], [0.0, -0.3], [0.5, 1.0], 2.0)
    assert lower == pytest.approx([0.5 * (-2.0 * 0.2), 1.0 * (0.3 + 2.0 * 0.1)])


@given(st.lists(st.floats(-2, 2), min_size=1, max_size=6), st.sampled_from([1.0, 5.0, 20.0]))
def test_log_sum_exp_is_below_the_minimum_by_at_most_log_k(values, sharpness):
    values = np.array(values)
    k = len(values)
    rows, lower = np.zeros((1, 3)), np.zeros(1)
    gradients = np.ones((k, 3))
    composed = compose_lse(values, np.zeros(k), gradients, np.ones(k), 1.0, sharpness, rows, lower)
    assert composed <= values.min() + 1e-12
    assert composed >= values.min() - math.log(k) / sharpness - 1e-12
    assert rows[0] == pytest.approx(np.ones(3))  # the weights sum to 1


def test_paper_log_sum_exp_is_negative_when_a_reach_cbf_activates():
    """The DESIGN trap: a reach barrier is 0 at activation, so with sharpness 1 the composed
    barrier is below 0 at once even though every barrier is >= 0."""
    values = np.array([0.0, 0.7, 0.7, 0.7])
    rows, lower = np.zeros((1, 3)), np.zeros(1)
    composed = compose_lse(values, np.zeros(4), np.eye(4, 3), np.ones(4), 1.0, 1.0, rows, lower)
    assert composed < -0.5
    sharp = compose_lse(values, np.zeros(4), np.eye(4, 3), np.ones(4), 1.0, 20.0, rows, lower)
    assert -0.01 < sharp <= 0.0

"""The per-robot CBF QP (real PIQP): constraints, slack, priorities, reuse."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from eventstl.onboard.models import Create2Model, HolonomicModel
from eventstl.onboard.qp import HOLD_SLACK_PENALTY, REACH_SLACK_PENALTY, SOLVED, CbfQp

TOLERANCE = 1e-6
unit = st.floats(-1, 1)


@settings(max_examples=60, deadline=None)
@given(
    st.lists(st.tuples(unit, unit, unit, st.floats(-0.3, 0.3)), min_size=0, max_size=5),
    unit,
    unit,
    unit,
)
def test_holonomic_solution_meets_rows_and_box(rows, nx, ny, ntheta):
    model = HolonomicModel((0.7, 0.6, 0.5))
    qp = CbfQp(model)
    g = np.array([row[:3] for row in rows]).reshape(len(rows), 3)
    lower = np.array([row[3] for row in rows])
    solution = qp.solve(np.array([nx, ny, ntheta]), g, lower, np.full(len(rows), 1e4))
    assert solution.status == SOLVED
    u = solution.u
    assert np.all(np.abs(u) <= model.input_upper + TOLERANCE)
    assert np.all(solution.slack >= -TOLERANCE)
    assert np.all(g @ u + solution.slack >= lower - TOLERANCE)


@settings(max_examples=40, deadline=None)
@given(st.lists(st.tuples(unit, unit, st.floats(-0.3, 0.3)), min_size=0, max_size=4), unit,
       unit)
def test_rows_as_plain_floats_give_what_arrays_give(rows, v, omega):
    """The controller hands its rows over as tuples of floats; tests and tools as arrays."""
    model = Create2Model()
    u_nominal = np.array([0.5 * v, 4.0 * omega])
    gradients = [row[:2] for row in rows]
    lower = [row[2] for row in rows]
    penalties = [1e4] * len(rows)
    as_floats = CbfQp(model).solve(u_nominal, gradients, lower, penalties)
    as_arrays = CbfQp(model).solve(u_nominal, np.array(gradients).reshape(len(rows), 2),
                                   np.array(lower), np.array(penalties))
    assert as_floats.status == as_arrays.status == SOLVED
    assert as_floats.u.tolist() == as_arrays.u.tolist()
    assert as_floats.slack.tolist() == as_arrays.slack.tolist()


def test_feasible_rows_use_no_slack_and_project_the_nominal():
    qp = CbfQp(HolonomicModel((1.0, 1.0, 1.0)))
    # u_x >= 0.2 with nominal u_x = -0.5: the answer moves only u_x, to the boundary.
    solution = qp.solve(
        np.array([-0.5, 0.3, 0.0]), np.array([[1.0, 0.0, 0.0]]), np.array([0.2]), np.ones(1) * 1e4
    )
    assert solution.status == SOLVED
    assert solution.u == pytest.approx([0.2, 0.3, 0.0], abs=1e-6)
    assert solution.slack[0] == pytest.approx(0.0, abs=1e-7)


def test_create2_solution_meets_the_wheel_limits():
    model = Create2Model()
    qp = CbfQp(model)
    # Ask for a fast forward speed and a fast turn together: the wheels cannot do both.
    solution = qp.solve(np.array([0.5, 4.0]), np.array([[1.0, 0.0]]), np.array([0.3]), np.ones(1))
    assert solution.status == SOLVED
    right, left = model.input_rows @ solution.u
    assert abs(right) <= 0.5 + TOLERANCE and abs(left) <= 0.5 + TOLERANCE
    assert solution.u[0] >= 0.3 - TOLERANCE


def test_infeasible_rows_give_the_least_violating_command():
    """Two rows pull u_x apart; the box caps both: the slack measures the violation."""
    qp = CbfQp(HolonomicModel((0.5, 0.5, 0.5)))
    rows = np.array([[1.0, 0.0, 0.0], [-1.0, 0.0, 0.0]])
    lower = np.array([0.8, 0.8])
    solution = qp.solve(np.zeros(3), rows, lower, np.full(2, REACH_SLACK_PENALTY))
    assert solution.status == SOLVED
    assert solution.slack.sum() == pytest.approx(1.6, abs=1e-4)
    assert np.all(np.abs(solution.u) <= 0.5 + TOLERANCE)


def test_hold_rows_give_way_last():
    """A reach row wants u_x >= 0.4, a hold (separation) row u_x <= 0: the hold row wins."""
    qp = CbfQp(HolonomicModel((0.5, 0.5, 0.5)))
    rows = np.array([[1.0, 0.0, 0.0], [-1.0, 0.0, 0.0]])
    lower = np.array([0.4, 0.0])
    penalties = np.array([REACH_SLACK_PENALTY, HOLD_SLACK_PENALTY])
    solution = qp.solve(np.array([0.5, 0.0, 0.0]), rows, lower, penalties)
    assert solution.u[0] == pytest.approx(0.0, abs=1e-5)
    assert solution.slack[1] == pytest.approx(0.0, abs=1e-6)
    assert solution.slack[0] == pytest.approx(0.4, abs=1e-5)


def test_a_solver_is_reused_for_the_same_row_count():
    qp = CbfQp(HolonomicModel((1.0, 1.0, 1.0)))
    first = qp.solve(np.zeros(3), np.array([[1.0, 0, 0]]), np.array([0.1]), np.ones(1) * 1e4)
    assert first.u[0] == pytest.approx(0.1, abs=1e-6)
    # Same structure, new numbers: the updated problem gives the new answer.
    second = qp.solve(np.zeros(3), np.array([[0, 1.0, 0]]), np.array([-0.2]), np.ones(1) * 1e4)
    assert second.u == pytest.approx([0.0, 0.0, 0.0], abs=1e-6)
    third = qp.solve(np.zeros(3), np.array([[0, 1.0, 0]]), np.array([0.3]), np.ones(1) * 1e4)
    assert third.u[1] == pytest.approx(0.3, abs=1e-6)
    assert len(qp._problems) == 1


def test_nan_input_is_reported_not_solved():
    qp = CbfQp(HolonomicModel((1.0, 1.0, 1.0)))
    solution = qp.solve(
        np.array([np.nan, 0, 0]), np.array([[1.0, 0, 0]]), np.array([0.1]), np.ones(1)
    )
    assert solution.status != SOLVED


def test_row_bounds_hold_for_one_solve_and_the_wheel_limits_come_back():
    """A Create 2's wheel rate limit narrows the wheel rows for one solve only: the cached
    solver of the same row count gets the full limits back the next time."""
    model = Create2Model()
    qp = CbfQp(model)
    row, lower = np.array([[1.0, 0.0]]), np.array([0.45])  # v >= 0.45 m/s
    narrow = (np.array([-0.1, -0.1]), np.array([0.1, 0.1]))  # wheels within 0.1 m/s
    solution = qp.solve(np.zeros(2), row, lower, np.ones(1) * 1e4, narrow)
    assert solution.status == SOLVED
    assert np.all(np.abs(model.input_rows @ solution.u) <= 0.1 + TOLERANCE)
    assert solution.slack[0] > 0.3, "v >= 0.45 cannot be met with wheels at 0.1 m/s"
    again = qp.solve(np.zeros(2), row, lower, np.ones(1) * 1e4)
    assert again.u[0] >= 0.45 - TOLERANCE and again.slack[0] == pytest.approx(0.0, abs=1e-6)
    # The nominal command is the answer only when it is within the narrowed rows too.
    assert not np.allclose(qp.solve(np.array([0.5, 0.0]), np.zeros((0, 2)), np.zeros(0),
                                    np.zeros(0), narrow).u, [0.5, 0.0])


def test_a_row_no_input_moves_is_met_by_its_slack_alone():
    """g = 0 with a bound above 0 (found by hypothesis: PIQP ran out of iterations on it)."""
    qp = CbfQp(HolonomicModel((0.7, 0.6, 0.5)))
    solution = qp.solve(np.array([0.2, -0.1, 0.0]), np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0]]),
                        np.array([3.1299209108446742e-09, 0.3]), np.full(2, 1e4))
    assert solution.status == SOLVED
    assert solution.u == pytest.approx([0.3, -0.1, 0.0], abs=1e-6)
    assert solution.slack[0] == pytest.approx(3.1299209108446742e-09, abs=1e-12)
    assert solution.slack[1] == pytest.approx(0.0, abs=1e-7)

"""Robot models: integration, bounds, the Create 2 control point and wheel commands."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from eventstl.geometry import wrap_angle
from eventstl.onboard.models import Create2Model, HolonomicModel, make_model
from eventstl.spec.ast import RobotSpec

angles = st.floats(-math.pi, math.pi)
speeds = st.floats(-0.5, 0.5)
turn_rates = st.floats(-4.0, 4.0)


def test_make_model_picks_the_model_of_the_robot():
    holonomic = make_model(RobotSpec("r1", "holonomic", (0, 0, 0), (0.7, 0.6, 0.5)))
    assert isinstance(holonomic, HolonomicModel)
    assert holonomic.input_upper.tolist() == [0.7, 0.6, 0.5]
    assert holonomic.max_speed_m_s == pytest.approx(math.hypot(0.7, 0.6))
    create = make_model(RobotSpec("r2", "create2", (0, 0, 0), None))
    assert isinstance(create, Create2Model)
    assert create.max_speed_m_s == 0.5
    with pytest.raises(ValueError, match="unknown model"):
        make_model(RobotSpec("r3", "tank", (0, 0, 0), None))


def test_holonomic_integration_is_a_single_integrator_with_wrapped_heading():
    model = HolonomicModel((1.0, 1.0, 1.0))
    state = model.integrate(np.array([1.0, 2.0, 3.0]), np.array([0.5, -0.2, 0.4]), 0.5)
    assert state[:2] == pytest.approx([1.25, 1.9])
    assert state[2] == pytest.approx(wrap_angle(3.2))
    assert -math.pi < state[2] <= math.pi


@settings(deadline=None)  # 2000 Euler steps per example: over 200 ms on a loaded machine
@given(angles, speeds, turn_rates)
def test_create2_integration_follows_the_arc(theta, v, omega):
    """Many small steps (Euler) converge to one exact arc step."""
    model = Create2Model()
    start = np.array([0.3, -0.2, theta])
    u = np.array([v, omega])
    exact = model.integrate(start, u, 1.0)
    state = start.copy()
    for _ in range(2000):
        state = state + model.input_matrix(state) @ u * (1.0 / 2000)
    assert exact[:2] == pytest.approx(state[:2], abs=1e-3)
    assert wrap_angle(exact[2] - state[2]) == pytest.approx(0.0, abs=1e-9)


def test_create2_turning_on_the_spot_and_driving_straight():
    model = Create2Model()
    spun = model.integrate(np.array([1.0, 1.0, 0.0]), np.array([0.0, 2.0]), 0.5)
    assert spun == pytest.approx([1.0, 1.0, 1.0])
    straight = model.integrate(np.array([0.0, 0.0, math.pi / 2]), np.array([0.4, 0.0]), 2.0)
    assert straight == pytest.approx([0.0, 0.8, math.pi / 2], abs=1e-12)


def test_wheel_speeds_are_right_then_left_in_mm_s():
    model = Create2Model()
    # Turning left (counter-clockwise): the right wheel is faster.
    right, left = model.wheel_mm_s(np.array([0.3, 0.4]))
    assert (right, left) == (347, 253)
    assert all(isinstance(speed, int) for speed in (right, left))
    assert model.wheel_mm_s(np.array([-0.3, 0.0])) == (-300, -300)
    # Scaled into the Drive Direct range if asked for more, keeping the turn radius.
    assert model.wheel_mm_s(np.array([0.5, 1.0])) == (500, 310)


def test_wheel_rows_are_the_wheel_speeds():
    model = Create2Model()
    u = np.array([0.1, -0.8])
    right, left = model.input_rows @ u
    assert (round(right * 1000), round(left * 1000)) == model.wheel_mm_s(u)
    assert model.input_rows_upper.tolist() == [0.5, 0.5]
    assert model.input_rows_lower.tolist() == [-0.5, -0.5]


@given(angles)
def test_control_point_velocity_matches_its_input_matrix(theta):
    model = Create2Model()
    state = np.array([0.5, 0.5, theta])
    u = np.array([0.3, 1.2])
    dt = 1e-6
    moved = model.control_point(model.integrate(state, u, dt))
    velocity = (moved - model.control_point(state)) / dt
    velocity[2] = wrap_angle(moved[2] - theta) / dt
    assert velocity == pytest.approx(model.control_point_input_matrix(state) @ u, abs=1e-4)
    point = model.control_point(state)
    assert math.hypot(point[0] - 0.5, point[1] - 0.5) == pytest.approx(model.look_ahead_m)


@given(angles, st.floats(-3, 3), st.floats(-3, 3), st.floats(-3, 3))
def test_create2_nominal_commands_respect_the_wheel_limits(theta, vx, vy, vtheta):
    model = Create2Model()
    u = model.command_from_velocity(np.array([0.0, 0.0, theta]), np.array([vx, vy, vtheta]))
    right, left = model.input_rows @ u
    assert abs(right) <= 0.5 + 1e-12 and abs(left) <= 0.5 + 1e-12
    assert u[0] >= 0.0  # forward only


def test_create2_nominal_turns_towards_a_goal_behind_it():
    model = Create2Model()
    u = model.command_from_velocity(np.array([0.0, 0.0, 0.0]), np.array([-0.5, 0.01, 0.0]))
    assert u[0] == pytest.approx(0.0)
    assert u[1] > 1.0


@given(st.floats(-3, 3), st.floats(-3, 3), st.floats(-3, 3))
def test_holonomic_nominal_keeps_the_direction_within_the_box(vx, vy, vtheta):
    model = HolonomicModel((0.7, 0.4, 0.5))
    u = model.command_from_velocity(np.zeros(3), np.array([vx, vy, vtheta]))
    assert np.all(np.abs(u) <= model.input_upper + 1e-12)
    # The planar command is the requested one scaled down, never turned.
    assert u[0] * vy == pytest.approx(u[1] * vx, abs=1e-9)


def test_max_rate_is_the_best_the_bounds_allow():
    holonomic = HolonomicModel((0.7, 0.4, 0.5))
    assert holonomic.max_rate(np.array([1.0, -1.0, 0.0]), np.zeros(3)) == pytest.approx(1.1)
    create = Create2Model()
    # Facing +x: a gradient along x is driven at 0.5 m/s; along theta at the spin rate.
    state = np.zeros(3)
    assert create.max_rate(np.array([1.0, 0.0, 0.0]), state) == pytest.approx(0.5)
    assert create.max_rate(np.array([0.0, 0.0, 1.0]), state) == pytest.approx(0.5 / 0.1175)

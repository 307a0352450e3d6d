"""Latency compensation: a delayed fix moved forward by the commands sent since."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from test_world_profiles import EXAMPLES

from eventstl.base_station.core import compile_mission
from eventstl.onboard.models import Create2Model
from eventstl.onboard.prediction import MAX_PREDICTION_S, CommandHistory
from eventstl.sim.disturbances import WheelPlant
from eventstl.sim.fast import run_fast
from eventstl.sim.profiles import IDEAL, MocapProfile, WheelProfile
from eventstl.spec.mission import load_mission


def test_a_fix_is_moved_forward_by_each_command_since_it_was_taken() -> None:
    history = CommandHistory()
    history.record(0.0, np.array([0.2, 0.0]))
    history.record(1.0, np.array([0.4, 0.0]))
    predicted = history.predict(Create2Model(), np.zeros(3), 0.9, 1.2)
    assert predicted[0] == pytest.approx(0.2 * 0.1 + 0.4 * 0.2)
    stale = history.predict(Create2Model(), np.zeros(3), -5.0, 1.2)
    assert stale[0] == pytest.approx(0.2 * (MAX_PREDICTION_S - 0.2) + 0.4 * 0.2)


def test_with_a_motor_lag_the_wheels_are_predicted_to_spin_up_and_down() -> None:
    lag_s = 0.1
    starting = CommandHistory(lag_s)
    starting.record(0.0, np.zeros(2))
    starting.record(1.0, np.array([0.4, 0.0]))
    # From standstill the wheels cover u * (t - tau * (1 - exp(-t / tau))), not u * t.
    moved = starting.predict(Create2Model(), np.zeros(3), 1.0, 1.2)[0]
    assert moved == pytest.approx(0.4 * (0.2 - lag_s * -math.expm1(-0.2 / lag_s)), rel=1e-3)
    stopping = CommandHistory(lag_s)
    stopping.record(0.0, np.array([0.4, 0.0]))
    stopping.record(1.0, np.zeros(2))
    # A command sent before the fix still moves the robot after it: the wheels run down.
    coasted = stopping.predict(Create2Model(), np.zeros(3), 1.0, 1.3)[0]
    assert coasted == pytest.approx(0.4 * lag_s * -math.expm1(-0.3 / lag_s), rel=1e-3)
    assert CommandHistory().predict(Create2Model(), np.zeros(3), 1.0, 1.3)[0] == 0.0


def test_the_lagged_prediction_follows_a_lagging_create_closer_than_the_commands() -> None:
    """The simulator's wheel plant with a 0.1 s lag, 10 Hz commands that speed up, turn and
    stop; from a fix 50 ms old the lagged prediction lands several times closer to the truth."""
    world = dataclasses.replace(IDEAL, name="lag", wheels=WheelProfile(motor_lag_s=0.1))
    model = Create2Model()
    plant = WheelPlant(model, world, np.random.default_rng(0))
    lagged, plain = CommandHistory(0.1), CommandHistory()
    truth = [(0.0, np.zeros(3))]
    rng = np.random.default_rng(1)
    for k in range(60):
        t_s = 0.1 * k
        u = np.array([rng.uniform(-0.4, 0.4), rng.uniform(-1.5, 1.5)]) if k % 10 else np.zeros(2)
        lagged.record(t_s, u)
        plain.record(t_s, u)
        for step in range(10):
            pose = plant.step(t_s + 0.01 * step, truth[-1][1], u, 0.01)
            truth.append((round(t_s + 0.01 * (step + 1), 2), pose))
    poses = dict(truth)
    errors = {"lagged": [], "plain": []}
    for k in range(20, 600, 7):
        now_s = round(0.01 * k, 2)
        fix_s = round(now_s - 0.05, 2)
        for name, history in (("lagged", lagged), ("plain", plain)):
            predicted = history.predict(model, poses[fix_s], fix_s, now_s)
            errors[name].append(float(np.hypot(*(predicted - poses[now_s])[:2])))
    assert max(errors["lagged"]) < 0.2 * max(errors["plain"])
    assert np.mean(errors["lagged"]) < 0.2 * np.mean(errors["plain"])


def test_prediction_keeps_the_estimate_close_despite_mocap_latency(tmp_path) -> None:
    compiled = compile_mission(load_mission(EXAMPLES / "paper_physical.yaml"))
    late = dataclasses.replace(IDEAL, name="late", mocap=MocapProfile(rate_hz=100.0,
                                                                      latency_s=0.2))
    report = run_fast(compiled, tmp_path, world=late, plot=False).report
    # Uncompensated, a robot at up to 0.5 m/s is up to 0.1 m from a 0.2 s old fix.
    assert report["estimation_error"]["position_p95_m"] < 0.02
    assert report["satisfied"]

"""`ROBOT.battery`: observed in conditions, never steered; drained in both simulators; read by
the planner and judged by the monitor from the robots' states. The end-to-end runs judge by
where the robot truly went, never by a log line."""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest

from eventstl.base_station.core import BaseStationCore, compile_mission
from eventstl.base_station.recorder import read_run
from eventstl.base_station.station import BaseStation
from eventstl.drivers.create2 import Create2Driver
from eventstl.drivers.deadman import Deadman
from eventstl.drivers.fake_create import FakeCreate2
from eventstl.drivers.sim_create2 import SimulatedCreate2
from eventstl.onboard.agent import RobotAgent, robot_mission
from eventstl.onboard.models import make_model
from eventstl.sim.battery import FleetBattery
from eventstl.sim.fast import run_fast
from eventstl.sim.world import World
from eventstl.spec.abstraction import abstract
from eventstl.spec.errors import MissionError
from eventstl.spec.mission import load_mission, parse_mission_text
from eventstl.spec.monitor import Trace, evaluate
from eventstl.spec.predicates import compile_predicate, observed_state
from eventstl.wire.keys import FleetKeys
from eventstl.wire.session import fetch_mission

HOME = "home: G(r1.battery < 0.2 -> F[0,120] dist(r1, [0, 0]) < 0.2)"


def _mission(spec: str, sim: str = "", start: str = "[0, 0, 0]"):
    text = (f"name: battery\nrobots:\n  r1: {{model: create2, start: {start}}}\n"
            f"spec: |\n  {spec}\n{sim}")
    return parse_mission_text(text, "battery.yaml")


# --- the language -------------------------------------------------------------------------


def test_a_battery_condition_is_an_uncontrollable_input_never_a_cbf_target():
    abstraction = abstract(_mission(HOME))
    condition = abstraction.proposition("home_1")
    assert condition.kind == "cond"
    assert "home_1" in abstraction.uncontrollable
    assert "home_1" not in abstraction.controllable
    assert abstraction.predicates[condition.predicates[0]].reads_battery


@pytest.mark.parametrize("spec, col, robot", [
    ("F[0,10] r1.battery > 0.5", 11, "r1"),
    ("G[0,10] dist(r1, [0, 0]) < 1 + r1.battery", 34, "r1"),
    ("G(r1.x > 1 -> F[0,5] r1.battery > 0.9)", 24, "r1"),
])
def test_a_battery_outside_a_condition_is_refused_at_its_position(spec, col, robot):
    with pytest.raises(MissionError) as failure:
        _mission(spec)
    assert (failure.value.line, failure.value.col) == (5, col)
    assert f"{robot}.battery cannot be steered" in failure.value.message


def test_a_battery_reads_the_observed_vector_and_an_unknown_charge_never_holds():
    mission = _mission(HOME)
    low = compile_predicate(mission.spec.items[0].formula.cond.preds[0], mission.robot_names)
    pose = np.array([1.0, 2.0, 0.0])
    assert low.value(observed_state(pose, [0.15])) == pytest.approx(0.05)
    assert low.value(observed_state(pose, [0.25])) == pytest.approx(-0.05)
    assert math.isnan(low.value(observed_state(pose, [math.nan])))
    with pytest.raises(ValueError, match="expected 4"):
        low.value(pose)  # a battery condition without the charges is an error, not a guess


@pytest.mark.parametrize("sim, message", [
    ("sim: {battery: {r2: 0.5}}", "unknown robot 'r2' in sim battery"),
    ("sim: {battery: {r1: 1.5}}", "sim battery of r1 is a charge fraction in [0, 1], got 1.5"),
    ("sim: {battery: {r1: full}}", "sim battery of r1 must be a number"),
    ("sim: {battery: [0.5]}", "sim battery must be a mapping"),
])
def test_bad_start_charges_are_refused(sim, message):
    with pytest.raises(MissionError, match=message.replace("[", r"\[").replace("]", r"\]")):
        _mission(HOME, sim + "\n")


def test_start_charges_default_to_nine_tenths():
    mission = _mission(HOME, "sim: {battery: {r1: 0.21}}\n")
    assert mission.sim.start_battery("r1") == 0.21
    assert _mission(HOME).sim.start_battery("r1") == 0.9


# --- the planner reads it, the monitor judges it -------------------------------------------


def test_the_planner_sends_the_robot_home_only_once_its_reported_charge_is_low():
    core = BaseStationCore(compile_mission(_mission(HOME, start="[2, 0, 0]")), 0)

    def home_activations(t: float) -> list[str]:
        return [a.prop for a in core.tick(t).decision.active if a.item == "home"]

    core.robot_state("r1", 2.0, 0.0, 0.0, battery=None)
    tick = core.tick(0.0)
    assert [a for a in tick.decision.active if a.item == "home"] == []  # unknown: not low
    unknown = [record for record in tick.feedback if record.kind == "battery_unknown"]
    assert [(record.robots, record.items) for record in unknown] == [(["r1"], ["home"])]
    core.robot_state("r1", 2.0, 0.0, 0.0, battery=None)
    assert not [r for r in core.tick(0.05).feedback if r.kind == "battery_unknown"]  # once
    core.robot_state("r1", 2.0, 0.0, 0.0, battery=0.5)
    assert home_activations(0.1) == []
    core.robot_state("r1", 2.0, 0.0, 0.0, battery=0.19)
    assert home_activations(0.2) == ["home_2"]


def _trace(battery: np.ndarray | None, home_at_s: float | None) -> Trace:
    times = np.arange(0.0, 60.0, 0.5)
    x = np.full(times.shape, 2.0)
    if home_at_s is not None:
        x[times >= home_at_s] = 0.0
    states = np.column_stack([x, np.zeros_like(x), np.zeros_like(x)])
    return Trace(times, states, {}, battery={} if battery is None else {"r1": battery})


def test_the_monitor_judges_the_battery_condition_from_the_reported_charges():
    mission = _mission("home: G(r1.battery < 0.2 -> F[0,10] dist(r1, [0, 0]) < 0.2)")
    times = np.arange(0.0, 60.0, 0.5)
    charge = np.where(times < 20.0, 0.25, 0.15)
    assert evaluate(mission, _trace(charge, home_at_s=25.0)).items["home"].verdict == "satisfied"
    late = evaluate(mission, _trace(charge, home_at_s=40.0)).items["home"]
    assert late.verdict == "violated" and late.first_violation_t is not None
    never_low = evaluate(mission, _trace(np.full(times.shape, 0.5), home_at_s=None))
    assert never_low.items["home"].satisfied
    assert never_low.items["home"].robustness == pytest.approx(0.3)  # the charge above 0.2
    # A robot that reported no charge: nothing decides whether it had to go home.
    unknown = evaluate(mission, _trace(None, home_at_s=None)).items["home"]
    assert unknown.verdict == "undecided" and not unknown.satisfied


# --- both simulators drain it -----------------------------------------------------------------


def test_the_fast_simulator_drains_as_the_simulated_create2_does():
    mission = _mission(HOME, "sim: {battery: {r1: 0.5}}\n")
    fleet = FleetBattery(mission)
    create = SimulatedCreate2(battery_fraction=0.5)
    create.receive(bytes([128, 131, 145, 0x01, 0x2C, 0x00, 0xC8]), 0.0)  # Safe, 300/200 mm/s
    model = make_model(mission.robot("r1"))
    command = np.array([0.25, (0.3 - 0.2) / 2 / model.half_wheelbase_m])  # 300 / 200 mm/s
    for step in range(600):
        fleet.drain([model], [command], 0.1)
        create.advance(0.1 * (step + 1))
    drained = 0.5 - fleet.fractions()[0]
    assert drained == pytest.approx(0.5 - create.battery_fraction(), rel=1e-3)
    # 60 s at 180 mA + 1.2 mA/(mm/s) * 500 mm/s = 780 mA from 2696 mAh.
    assert drained == pytest.approx(0.78 * 60 / 3600 / 2.696, rel=1e-3)


def test_a_holonomic_robot_drains_as_a_create2_moving_and_turning_as_fast():
    mission = parse_mission_text(
        "name: h\nrobots:\n  r1: {model: holonomic, start: [0, 0, 0], max_speed: [1, 1, 1]}\n"
        "  r2: {model: create2, start: [2, 0, 0]}\nspec: |\n  F[0,9] r1.x > 1\n")
    fleet = FleetBattery(mission)
    models = [make_model(robot) for robot in mission.robots]
    fleet.drain(models, [np.array([0.18, 0.24, 0.0]), np.array([0.3, 0.0])], 3600.0)
    holonomic, create2 = 0.9 - fleet.fractions()
    assert holonomic == pytest.approx(create2)  # 0.3 m/s either way: 900 mA for an hour
    assert create2 == pytest.approx(0.9 / 2.696)


def test_the_full_stack_world_starts_each_create_at_its_mission_charge():
    mission = _mission(HOME, "sim: {battery: {r1: 0.21}}\n")
    with World(mission) as world:
        assert world.robots["r1"].battery_fraction() == pytest.approx(0.21, abs=1e-6)


def test_fast_sim_a_robot_at_021_goes_home_in_time_once_below_02(tmp_path):
    mission = load_mission(Path(__file__).resolve().parent.parent / "examples" /
                           "battery_home.yaml")
    assert mission.sim.start_battery("r1") == 0.21
    outputs = run_fast(compile_mission(mission), tmp_path)
    assert outputs.figure_path is not None and outputs.figure_path.stat().st_size > 0
    trace = read_run(outputs.mcap_path).trace()
    charge, times = trace.battery["r1"], trace.times_s
    from_home = np.hypot(trace.states[:, 0], trace.states[:, 1])
    low = int(np.argmax(charge < 0.2))
    assert charge[0] == pytest.approx(0.21) and charge[low] < 0.2
    assert 300.0 < times[low] < 600.0  # idle at [2, 0] for minutes first
    # Out at [2, 0] until the charge fell: the controller never steered by the battery.
    out = times >= 30.0
    assert np.all(from_home[out & (times < times[low])] > 1.7)
    arrived = low + int(np.argmax(from_home[low:] < 0.2))
    assert from_home[arrived] < 0.2 and times[arrived] - times[low] < 120.0
    assert np.all(from_home[arrived:] < 0.2)
    report = outputs.report
    assert report["items"]["home"]["verdict"] == "satisfied"
    assert not report["items"]["home"]["vacuous"]


# --- the real driver's charge reaches the base station ---------------------------------------


@pytest.fixture
def battery_stack(zenoh_client) -> Iterator:
    """A base station, a simulated Create 2 on a pty at 15 % charge, and r1's agent."""
    cleanups = []

    def start(charge: float):
        keys = FleetKeys("battery-test")
        mission = _mission(HOME, start="[1, 0, 0]")
        base = BaseStation(zenoh_client(), compile_mission(mission), keys=keys)
        base_thread = threading.Thread(target=base.run, daemon=True)
        base_thread.start()
        cleanups.extend([base.stop, lambda: base_thread.join(timeout=10), base.close])
        session = zenoh_client()
        payload = fetch_mission(session, keys)
        robot = robot_mission(payload, "r1")
        fake = FakeCreate2(robot.robot("r1").start, battery_fraction=charge)
        cleanups.append(fake.close)
        driver = Create2Driver(fake.port_path, "safe", start_pose=robot.robot("r1").start,
                               frame_wait_s=0.0, not_answering_after_s=0.5,
                               connect_timeout_s=1.0)
        driver.connect()
        deadman = Deadman.start(fake.port_path, timeout_s=2.0)
        agent = RobotAgent(session, robot, payload.t0, "r1", driver, keys=keys,
                           deadman=deadman)
        agent_thread = threading.Thread(target=agent.run, daemon=True)
        agent_thread.start()
        cleanups.extend([agent.stop, lambda: agent_thread.join(timeout=10), agent.close])
        return base, fake

    try:
        yield start
    finally:
        for cleanup in reversed(cleanups):
            cleanup()


def test_full_stack_the_drivers_charge_reaches_the_base_and_a_low_one_sends_r1_home(
        battery_stack, wait_until):
    base, fake = battery_stack(0.15)
    assert wait_until(lambda: abs(base.core.battery[0] - 0.15) < 0.002, timeout_s=30.0)
    # Judged by the simulated Create's true pose: it drives from [1, 0] into the home disk.
    assert wait_until(lambda: math.hypot(*fake.pose()[:2]) < 0.2, timeout_s=60.0)


def test_full_stack_a_charged_robot_stays_where_it_is(battery_stack, wait_until):
    base, fake = battery_stack(0.9)
    assert wait_until(lambda: abs(base.core.battery[0] - 0.9) < 0.002, timeout_s=30.0)
    deadline = time.monotonic() + 3.0
    while time.monotonic() < deadline:  # the plan is running: nothing sends r1 anywhere
        assert fake.wheel_speeds_mm_s() == (0.0, 0.0)
        time.sleep(0.05)
    assert math.hypot(fake.pose()[0] - 1.0, fake.pose()[1]) < 0.01

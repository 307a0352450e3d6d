"""RobotController in closed loop with its own models (real parser, abstraction, PIQP).

A small stand-in for the planner activates propositions the way a plan does: top-level
items from t = 0, triggered ones at their event's onset, and drops a REACH proposition once it
holds inside its window.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from eventstl.activation import Activation
from eventstl.feedback import FeedbackKind, FeedbackRecord
from eventstl.onboard.cbf import TemplateSettings
from eventstl.onboard.controller import (
    STATUS_IDLE,
    STATUS_OK,
    STATUS_RELAXED,
    STATUS_STOPPED,
    ControllerSettings,
    RobotController,
    team_points,
)
from eventstl.onboard.deadlock import DeadlockMonitor, DeadlockSettings
from eventstl.onboard.models import Create2Model, make_model
from eventstl.onboard.nominal import NominalController, NominalSettings
from eventstl.onboard.team import ControlPoints, TeamPoints
from eventstl.sim.scenarios import crossing_mission
from eventstl.spec.abstraction import HOLD, REACH, Proposition, abstract
from eventstl.spec.ast import EventRef
from eventstl.spec.mission import load_mission, parse_mission_text
from eventstl.wire.messages import decode, encode, feedback_from_record

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"
GAIN = TemplateSettings().class_k_gain_per_s


def mission_text(robots: str, spec: str) -> str:
    spec_lines = "\n".join("  " + line for line in spec.strip().splitlines())
    return f"name: test\nevents: [alarm]\nrobots:\n{robots}\nspec: |\n{spec_lines}\n"


def state_of(mission) -> np.ndarray:
    return np.array([value for robot in mission.robots for value in robot.start], dtype=float)


def proposition_h(abstraction, prop: Proposition, x: np.ndarray) -> float:
    return min(abstraction.predicates[index].value(x) for index in prop.predicates)


def activations_of(abstraction, prop: Proposition, t_int: float, x: np.ndarray):
    h0 = proposition_h(abstraction, prop, x)
    return [
        Activation(prop.name, prop.item, robot, t_int, prop.a, prop.b, h0) for robot in prop.robots
    ]


def run_closed_loop(
    mission, composition="rows", events=None, duration=None, dt=0.1, settings=None
):
    """Simulate every robot with its controller; returns what happened."""
    abstraction = abstract(mission)
    names = mission.robot_names
    controllers = [
        RobotController(mission, abstraction, name, composition, settings) for name in names
    ]
    models = [make_model(robot) for robot in mission.robots]
    x = state_of(mission)
    events = events or {}
    active = {
        prop.name: activations_of(abstraction, prop, 0.0, x)
        for prop in abstraction.propositions
        if prop.trigger is None and prop.kind in (REACH, HOLD)
    }
    propositions = {prop.name: prop for prop in abstraction.propositions}
    reached: dict[str, float] = {}
    statuses: list[str] = []
    commands: list[np.ndarray] = []  # the first robot's, one per tick
    feedback: list[FeedbackRecord] = []
    safety_slack = 0.0
    detours = 0
    min_distance = math.inf
    trajectory = []
    steps = int(round((duration or mission.sim.duration_s) / dt))
    for k in range(steps + 1):
        t = k * dt
        for onset, event in events.items():
            if abs(t - onset) < 1e-9:
                for prop in abstraction.propositions:
                    if prop.trigger == EventRef(event):
                        active[prop.name] = activations_of(abstraction, prop, t, x)
        for name in list(active):
            prop = propositions[name]
            first = active[name][0]
            inside = first.t_int + first.a <= t <= first.t_int + first.b
            if prop.kind == REACH and inside and proposition_h(abstraction, prop, x) >= 0:
                reached[name] = t
                del active[name]
        plan = [activation for group in active.values() for activation in group]
        results = [controller.step(t, x, plan) for controller in controllers]
        commands.append(results[0].u.copy())
        for result in results:
            statuses.append(result.status)
            feedback.extend(result.feedback)
            safety_slack = max(safety_slack, result.safety_slack)
            detours += result.detour
        for i, (model, result) in enumerate(zip(models, results, strict=True)):
            x[3 * i : 3 * i + 3] = model.integrate(x[3 * i : 3 * i + 3], result.u, dt)
        trajectory.append(x.copy())
        if len(names) > 1:
            min_distance = min(min_distance, closest_pair_m(x))
    return {
        "reached": reached,
        "statuses": statuses,
        "commands": commands,
        "feedback": feedback,
        "min_distance": min_distance,
        "trajectory": np.array(trajectory),
        "safety_slack": safety_slack,
        "detour_robot_steps": detours,
    }


def closest_pair_m(x: np.ndarray) -> float:
    """The smallest distance between two robots' axles in stacked state x."""
    positions = x.reshape(-1, 3)[:, :2]
    gaps = np.hypot(*(positions[:, None, :] - positions[None, :, :]).transpose(2, 0, 1))
    return float(gaps[np.triu_indices(len(positions), 1)].min())


@pytest.mark.parametrize(
    "robot",
    [
        "  r1: {model: holonomic, start: [0, 0, 0], max_speed: [0.7, 0.7, 0.5]}",
        "  r1: {model: create2, start: [0, 0, 3.1]}",  # facing away from the goal
    ],
)
def test_robot_drives_into_a_disk_goal_before_its_deadline(robot):
    mission = parse_mission_text(mission_text(robot, "go: F[0,12] dist(r1, [3, 1.5]) < 0.5"))
    run = run_closed_loop(mission, duration=14.0)
    assert 0.0 <= run["reached"]["go"] <= 12.0
    assert set(run["statuses"]) <= {STATUS_OK, STATUS_IDLE}
    assert run["feedback"] == []


def test_reach_with_a_late_window_waits_for_it():
    """F[5,10]: passing the goal before t = 5 does not count, so the robot idles until then."""
    mission = parse_mission_text(
        mission_text(
            "  r1: {model: holonomic, start: [0, 0, 0], max_speed: [1, 1, 1]}",
            "late: F[5,10] dist(r1, [2, 0]) < 0.5",
        )
    )
    run = run_closed_loop(mission, duration=12.0)
    assert 5.0 <= run["reached"]["late"] <= 10.0
    assert run["trajectory"][49][:2] == pytest.approx([0.0, 0.0])  # still home at t = 5


@pytest.mark.parametrize("model", ["holonomic", "create2"])
def test_a_robot_that_met_its_goal_settles_into_it_while_its_plan_keeps_it_apart(model):
    """The reach is dropped at the disk's edge; with the separation still on, the robot goes
    on to the goal's centre instead of parking on the edge (where it walls off the goals
    behind it in a crowd); with nothing left in its plan it stops where the reach was met."""
    bounds = ", max_speed: [0.5, 0.5, 0.5]" if model == "holonomic" else ""
    robots = (f"  r1: {{model: {model}, start: [0, 0, 0]{bounds}}}\n"
              f"  r2: {{model: {model}, start: [0, 3, 0]{bounds}}}")
    goal = "go: F[0,10] dist(r1, [2, 0]) < 0.5"
    apart = "apart: G[0,20] dist(r1, r2) > 0.3"
    kept_apart = parse_mission_text(mission_text(robots, f"{goal}\n{apart}"))
    alone = parse_mission_text(mission_text(robots, goal))
    lead = make_model(kept_apart.robots[0]).look_ahead_m
    for mission, settles in ((kept_apart, True), (alone, False)):
        run = run_closed_loop(mission, duration=20.0)
        assert run["reached"]["go"] <= 10.0
        met = run["trajectory"][round(run["reached"]["go"] / 0.1)]
        final = run["trajectory"][-1]
        assert math.hypot(met[0] - 2.0, met[1]) > 0.4  # met on the edge of the 0.5 m disk
        x, y, theta = final[:3]
        point = (x + lead * math.cos(theta), y + lead * math.sin(theta))
        if settles:
            assert math.hypot(point[0] - 2.0, point[1]) < 0.06
            assert run["trajectory"][-2][:3] == pytest.approx(final[:3])  # and then stands
        else:
            assert final[:3] == pytest.approx(met[:3], abs=0.06)
        assert run["min_distance"] >= 0.3


@pytest.mark.parametrize("model", ["holonomic", "create2"])
def test_shared_separation_keeps_two_robots_apart_in_a_head_on_swap(model):
    bounds = ", max_speed: [0.5, 0.5, 0.5]" if model == "holonomic" else ""
    robots = (
        f"  r1: {{model: {model}, start: [0, 0, 0]{bounds}}}\n"
        f"  r2: {{model: {model}, start: [3, 0, 3.14159]{bounds}}}"
    )
    spec = """
go1: F[0,20] dist(r1, [3, 0]) < 0.3
go2: F[0,20] dist(r2, [0, 0]) < 0.3
apart: G[0,25] dist(r1, r2) > 0.5
"""
    mission = parse_mission_text(mission_text(robots, spec))
    run = run_closed_loop(mission, duration=22.0)
    assert run["min_distance"] >= 0.5
    assert set(run["reached"]) == {"go1", "go2"}  # and the keep-right rule broke the deadlock
    assert STATUS_STOPPED not in run["statuses"]


@pytest.mark.parametrize("model", ["holonomic", "create2"])
def test_a_shared_reach_brings_two_robots_together_without_touching(model):
    """`F dist(r1, r2) < 0.5` is one REACH for both robots: each does its half."""
    bounds = ", max_speed: [0.5, 0.5, 0.5]" if model == "holonomic" else ""
    robots = (
        f"  r1: {{model: {model}, start: [0, 0, 0]{bounds}}}\n"
        f"  r2: {{model: {model}, start: [4, 1, 1.0]{bounds}}}"
    )
    spec = "meet: F[0,10] dist(r1, r2) < 0.5\napart: G[0,20] dist(r1, r2) > 0.3"
    run = run_closed_loop(parse_mission_text(mission_text(robots, spec)), duration=12.0)
    assert run["reached"]["meet"] <= 10.0
    assert run["min_distance"] > 0.3
    # Both moved: neither waited for the other to do all the work.
    start, end = run["trajectory"][0], run["trajectory"][-1]
    assert math.hypot(*(end[0:2] - start[0:2])) > 1.0
    assert math.hypot(*(end[3:5] - start[3:5])) > 1.0


def test_paper_multi_satisfies_every_reach_and_keeps_apart():
    mission = load_mission(EXAMPLES / "paper_multi.yaml")
    run = run_closed_loop(mission, events={12.0: "approach", 14.0: "align"})
    windows = {
        "reach1": (0, 10),
        "reach2": (5, 15),
        "reach3": (0, 10),
        "reach4": (0, 10),
        "approach1": (12, 22),
        "approach3": (12, 22),
        "align2": (14, 24),
        "align4": (14, 24),
    }
    assert set(run["reached"]) == set(windows)
    for name, (start, end) in windows.items():
        assert start <= run["reached"][name] <= end, name
    assert run["min_distance"] > 0.3
    assert STATUS_RELAXED not in run["statuses"] and STATUS_STOPPED not in run["statuses"]


def test_conflicting_goals_give_the_least_violating_command_and_feedback():
    """Two goals 6 m apart, both due in 2 s: infeasible and unreachable, reported by item."""
    mission = parse_mission_text(
        mission_text(
            "  r1: {model: holonomic, start: [0, 0, 0], max_speed: [0.7, 0.7, 0.5]}",
            "east: F[0,2] dist(r1, [3, 0]) < 0.5\nwest: F[0,2] dist(r1, [-3, 0]) < 0.5",
        )
    )
    abstraction = abstract(mission)
    controller = RobotController(mission, abstraction, "r1")
    x = state_of(mission)
    plan = [
        a for prop in abstraction.propositions for a in activations_of(abstraction, prop, 0.0, x)
    ]
    result = controller.step(0.5, x, plan)
    assert result.status == STATUS_RELAXED
    assert result.slack > 0.1
    assert np.all(np.abs(result.u) <= np.array([0.7, 0.7, 0.5]) + 1e-6)
    kinds = {record.kind: record for record in result.feedback}
    assert kinds[FeedbackKind.QP_INFEASIBLE].items == ("east", "west")
    unreachable = [r for r in result.feedback if r.kind == FeedbackKind.DEADLINE_UNREACHABLE]
    assert sorted(r.items[0] for r in unreachable) == ["east", "west"]
    for record in result.feedback:
        assert record.events == ()
        assert record.robots == ("r1",) and record.t == 0.5
    # Reported once, not every tick, while nothing changes.
    assert controller.step(0.6, x, plan).feedback == []


def test_reachable_goal_gives_no_deadline_feedback_until_time_runs_out():
    mission = parse_mission_text(
        mission_text(
            "  r1: {model: holonomic, start: [0, 0, 0], max_speed: [0.5, 0.5, 0.5]}",
            "go: F[0,10] dist(r1, [3, 0]) < 0.5",
        )
    )
    abstraction = abstract(mission)
    controller = RobotController(mission, abstraction, "r1")
    x = state_of(mission)
    plan = activations_of(abstraction, abstraction.proposition("go"), 0.0, x)
    assert controller.step(0.0, x, plan).feedback == []
    # 2.5 m to go at (optimistically) hypot(0.5, 0.5) m/s needs 3.5 s: at t = 6.2, 3.8 s
    # remain; at t = 7, 3 s.
    assert FeedbackKind.DEADLINE_UNREACHABLE not in [
        r.kind for r in controller.step(6.2, x, plan).feedback]
    late = [r for r in controller.step(7.0, x, plan).feedback
            if r.kind == FeedbackKind.DEADLINE_UNREACHABLE]
    assert len(late) == 1 and late[0].items == ("go",)


def test_separation_is_shared_half_and_half():
    """r1 heads for r2 at full speed; it may close the gap only at half the class-K rate."""
    robots = (
        "  r1: {model: holonomic, start: [0, 0, 0], max_speed: [1, 1, 1]}\n"
        "  r2: {model: holonomic, start: [0.9, 0, 0], max_speed: [1, 1, 1]}"
    )
    spec = "go: F[0,10] dist(r1, [3, 0]) < 0.3\napart: G[0,20] dist(r1, r2) > 0.5"
    mission = parse_mission_text(mission_text(robots, spec))
    abstraction = abstract(mission)
    x = state_of(mission)
    plan = [
        a for prop in abstraction.propositions for a in activations_of(abstraction, prop, 0.0, x)
    ]
    r1 = RobotController(mission, abstraction, "r1").step(0.0, x, plan)
    barrier = 0.9 - 0.5 - TemplateSettings().hold_margin
    # d/dt |p1 - p2| = -u1_x when r2 stands still: r1 closes at exactly gain * b / 2.
    assert r1.u[0] == pytest.approx(GAIN * barrier / 2, abs=1e-4)
    assert r1.u[1] < -0.05  # and, heading +x, steers to its right (-y) to pass
    r2 = RobotController(mission, abstraction, "r2").step(0.0, x, plan)
    assert r2.status == STATUS_OK
    assert r2.active_items == ("apart",)
    assert r2.u == pytest.approx(np.zeros(3), abs=1e-6)  # no goal, room enough: stands still


def test_heading_goal_from_exactly_zero_is_reached():
    """abs(abs(theta) - pi) has a kink at theta = 0 where the subgradient is 0."""
    mission = parse_mission_text(
        mission_text(
            "  r1: {model: holonomic, start: [0, 0, 0], max_speed: [0.5, 0.5, 0.5]}",
            "turn: F[0,10] abs(abs(r1.theta) - pi) < 0.1",
        )
    )
    run = run_closed_loop(mission, duration=11.0)
    assert run["reached"]["turn"] <= 10.0


def test_create2_result_carries_drive_direct_wheel_speeds():
    mission = parse_mission_text(
        mission_text(
            "  r1: {model: create2, start: [0, 0, 0]}", "go: F[0,10] dist(r1, [0, 2]) < 0.5"
        )
    )
    abstraction = abstract(mission)
    x = state_of(mission)
    plan = activations_of(abstraction, abstraction.proposition("go"), 0.0, x)
    result = RobotController(mission, abstraction, "r1").step(0.0, x, plan)
    right, left = result.wheel_mm_s
    assert right > left  # the goal is to the left: turn counter-clockwise
    assert abs(right) <= 500 and abs(left) <= 500
    v, omega = result.u
    assert right == round((v + omega * 0.235 / 2) * 1000)
    assert left == round((v - omega * 0.235 / 2) * 1000)


def test_activations_of_other_robots_and_outside_their_windows_are_ignored():
    robots = (
        "  r1: {model: holonomic, start: [0, 0, 0], max_speed: [1, 1, 1]}\n"
        "  r2: {model: holonomic, start: [5, 5, 0], max_speed: [1, 1, 1]}"
    )
    spec = "go1: F[0,10] dist(r1, [3, 0]) < 0.5\ngo2: F[0,10] dist(r2, [3, 0]) < 0.5"
    mission = parse_mission_text(mission_text(robots, spec))
    abstraction = abstract(mission)
    controller = RobotController(mission, abstraction, "r1")
    x = state_of(mission)
    others = activations_of(abstraction, abstraction.proposition("go2"), 0.0, x)
    result = controller.step(1.0, x, others)
    assert result.status == STATUS_IDLE and not result.u.any() and result.active_items == ()
    mine = activations_of(abstraction, abstraction.proposition("go1"), 4.0, x)
    assert controller.step(3.0, x, mine).status == STATUS_IDLE  # before t_int + a
    assert controller.step(14.5, x, mine).status == STATUS_IDLE  # after t_int + b
    during = controller.step(5.0, x, mine + others)
    assert during.status == STATUS_OK and during.active_items == ("go1",)
    assert during.u[0] > 0.5
    # One plan kept across its window's edges, both of which are inside the window.
    plan = tuple(mine + others)
    opened = [controller.step(t, x, plan).active_items for t in (3.9, 4.0, 9.0, 14.0, 14.1, 4.5)]
    assert opened == [(), ("go1",), ("go1",), ("go1",), (), ("go1",)]


def test_non_finite_state_stops_the_robot_and_says_why():
    mission = parse_mission_text(
        mission_text(
            "  r1: {model: create2, start: [0, 0, 0]}", "go: F[0,10] dist(r1, [2, 0]) < 0.5"
        )
    )
    abstraction = abstract(mission)
    controller = RobotController(mission, abstraction, "r1")
    x = state_of(mission)
    plan = activations_of(abstraction, abstraction.proposition("go"), 0.0, x)
    bad = x.copy()
    bad[1] = math.nan
    result = controller.step(0.1, bad, plan)
    assert result.status == STATUS_STOPPED
    assert not result.u.any() and result.wheel_mm_s == (0, 0)
    assert result.feedback[0].kind == FeedbackKind.CONTROLLER_STOPPED
    assert controller.step(0.2, x, plan).status == STATUS_OK  # recovers on a good state


def test_a_solver_that_gives_up_stops_the_robot():
    """PIQP capped at one iteration cannot solve: the status is checked, the robot stops.

    The keep-out disk in the way makes the nominal command inadmissible, so PIQP is called."""
    mission = parse_mission_text(
        mission_text(
            "  r1: {model: holonomic, start: [0, 0, 0], max_speed: [1, 1, 1]}",
            "go: F[0,10] dist(r1, [2, 0]) < 0.5\navoid: G[0,10] dist(r1, [1, 0]) > 0.8",
        )
    )
    abstraction = abstract(mission)
    settings = ControllerSettings(max_qp_iterations=1)
    controller = RobotController(mission, abstraction, "r1", settings=settings)
    x = state_of(mission)
    plan = [
        activation
        for name in ("go", "avoid")
        for activation in activations_of(abstraction, abstraction.proposition(name), 0.0, x)
    ]
    result = controller.step(0.0, x, plan)
    assert result.status == STATUS_STOPPED and not result.u.any()
    assert "PIQP_MAX_ITER_REACHED" in result.feedback[0].message
    assert result.active_items == ("go", "avoid")


def test_unknown_proposition_and_bad_arguments_are_errors():
    mission = parse_mission_text(
        mission_text(
            "  r1: {model: holonomic, start: [0, 0, 0], max_speed: [1, 1, 1]}",
            "go: F[0,10] dist(r1, [2, 0]) < 0.5",
        )
    )
    abstraction = abstract(mission)
    controller = RobotController(mission, abstraction, "r1")
    stray = Activation("nope", "nope", "r1", 0.0, 0.0, 10.0, -1.0)
    with pytest.raises(ValueError, match="nope"):
        controller.step(1.0, state_of(mission), [stray])
    with pytest.raises(ValueError, match="shape"):
        controller.step(1.0, np.zeros(6), [])
    with pytest.raises(ValueError, match="composition"):
        RobotController(mission, abstraction, "r1", composition="max")


@pytest.mark.parametrize("composition", ["rows", "lse"])
def test_paper_physical_demo_with_the_alarm_at_17_s(composition):
    mission = load_mission(EXAMPLES / "paper_physical.yaml")
    run = run_closed_loop(mission, composition, events={17.0: "alarm"})
    assert run["reached"]["psi1"] <= 15.0
    assert 1.0 <= run["reached"]["psi2"] <= 16.0
    assert 17.0 <= run["reached"]["psi3"] <= 27.0
    assert run["min_distance"] > 0.5


# --- dense teams: separation rows only where they can bind, and deadlocks ------------------


def every_activation(abstraction, x: np.ndarray) -> list[Activation]:
    return [
        activation
        for prop in abstraction.propositions
        if prop.kind in (REACH, HOLD)
        for activation in activations_of(abstraction, prop, 0.0, x)
    ]


@pytest.mark.parametrize("model", ["holonomic", "create2"])
def test_separation_rows_left_out_change_no_command(model):
    """Random crowds of 12 robots in a 4 m square: pruned and unpruned QPs agree."""
    mission = crossing_mission(12, model)
    abstraction = abstract(mission)
    plan = every_activation(abstraction, state_of(mission))
    rng = np.random.default_rng(12)
    pruned, full = (
        [
            RobotController(
                mission, abstraction, name,
                settings=ControllerSettings(prune_neighbours=prune, deadlock=None),
            )
            for name in mission.robot_names
        ]
        for prune in (True, False)
    )
    rows_pruned = rows_full = 0
    for trial in range(20):
        x = np.column_stack(
            [rng.uniform(-2, 2, 12), rng.uniform(-2, 2, 12), rng.uniform(-np.pi, np.pi, 12)]
        ).ravel()
        for with_pruning, with_every_row in zip(pruned, full, strict=True):
            a = with_pruning.step(0.1 * trial, x, plan)
            b = with_every_row.step(0.1 * trial, x, plan)
            scale = with_pruning.model.input_scale  # in wheel-speed units (m/s) for a Create 2
            assert a.u / scale == pytest.approx(b.u / scale, rel=1e-4, abs=1e-4)  # PIQP, 0.1 mm/s
            assert a.status == b.status
            rows_pruned += a.rows
            rows_full += b.rows
    assert rows_pruned < rows_full / 2  # and most rows were indeed left out


@pytest.mark.parametrize("model", ["holonomic", "create2"])
def test_the_neighbour_screen_drops_no_robot_the_exact_test_keeps(model, monkeypatch):
    """Each controller tests only the robots `neighbours_within` its screen; random crowds
    (many pairs near the screen's edge) command bit for bit what testing every robot does."""
    mission = crossing_mission(12, model)
    abstraction = abstract(mission)
    plan = every_activation(abstraction, state_of(mission))
    rng = np.random.default_rng(21)
    states = [np.column_stack([rng.uniform(-2, 2, 12), rng.uniform(-2, 2, 12),
                               rng.uniform(-np.pi, np.pi, 12)]).ravel() for _ in range(20)]

    def commands() -> list[tuple]:
        settings = ControllerSettings(deadlock=None)
        controllers = [RobotController(mission, abstraction, name, settings=settings)
                       for name in mission.robot_names]
        return [(tuple(result.u.tolist()), result.rows, result.status)
                for trial, x in enumerate(states) for controller in controllers
                for result in [controller.step(0.1 * trial, x, plan)]]

    screened = commands()
    every_robot = ControlPoints.neighbours_within
    monkeypatch.setattr(ControlPoints, "neighbours_within",
                        lambda points, radius_m: every_robot(points, math.inf))
    assert screened == commands()
    assert sum(rows for _, rows, _ in screened) > 0


def test_a_neighbour_just_inside_the_keep_right_distance_still_steers():
    """The screen's edge: a robot whose barrier is just below `pass_distance_m` bends the
    nominal command, one just beyond it does not (as if it were not there)."""
    spec = """
go1: F[0,20] dist(r1, [3, 0]) < 0.3
apart: G[0,25] dist(r1, r2) > 0.3
"""
    pass_m = NominalSettings().pass_distance_m
    clearance_m = 0.3 + TemplateSettings().hold_margin

    def command(barrier_m: float) -> np.ndarray:
        gap = clearance_m + barrier_m
        robots = (
            "  r1: {model: holonomic, start: [0, 0, 0], max_speed: [0.5, 0.5, 0.5]}\n"
            f"  r2: {{model: holonomic, start: [{gap * math.cos(0.4)}, {gap * math.sin(0.4)}, 0],"
            " max_speed: [0.5, 0.5, 0.5]}"
        )
        mission = parse_mission_text(mission_text(robots, spec))
        abstraction = abstract(mission)
        x = state_of(mission)
        controller = RobotController(mission, abstraction, "r1")
        return controller.step(0.0, x, every_activation(abstraction, x)).u

    far = command(5.0)
    assert np.array_equal(command(pass_m + 1e-3), far)
    inside = command(pass_m - 1e-3)
    assert not np.array_equal(inside, far)
    assert inside[1] < far[1]  # turned to its right, away from r2 on its left


@pytest.mark.parametrize("model", ["holonomic", "create2"])
def test_controllers_sharing_the_team_points_command_what_each_alone_would(model):
    """sim --fast hands one TeamPoints to every controller; each robot may also see its own
    state (a world with latency), which must not be mixed up with the state of another."""
    mission = crossing_mission(8, model)
    abstraction = abstract(mission)
    plan = every_activation(abstraction, state_of(mission))
    # Nothing carried from tick to tick: no deadlock monitor, no hysteresis on backing up.
    settings = ControllerSettings(deadlock=None,
                                  nominal=NominalSettings(reverse_hysteresis_rad=0.0))
    team = team_points(mission, abstraction)
    shared = [RobotController(mission, abstraction, name, settings=settings, team=team)
              for name in mission.robot_names]
    rng = np.random.default_rng(8)
    for trial in range(10):
        x = np.column_stack(
            [rng.uniform(-2, 2, 8), rng.uniform(-2, 2, 8), rng.uniform(-np.pi, np.pi, 8)]
        ).ravel()
        for k, controller in enumerate(shared):
            view = x.copy()
            if trial % 2:
                view[3 * k : 3 * k + 2] += 0.05  # this robot's own estimate differs
            alone = RobotController(mission, abstraction, controller.robot_name, settings=settings)
            assert np.array_equal(controller.step(0.1 * trial, view, plan).u,
                                  alone.step(0.1 * trial, view, plan).u)
    with pytest.raises(ValueError, match="leads"):
        RobotController(mission, abstraction, "r1", team=TeamPoints(np.full(8, 0.05)))


def test_team_points_give_the_near_pairs_distances_once_per_state():
    """The separations of all controllers read one set of near pairs of the control points
    (a Create 2's lies ahead of its axle), worked out once per state and radius."""
    team = TeamPoints(np.array([0.1, 0.0, 0.1]))
    x = np.array([0.0, 0.0, 0.0, 1.0, 0.0, 2.0, 0.0, 2.0, -np.pi / 2])
    points = team.at(x)
    assert team.at(x.copy()) is points  # the same state: the same points, pairs and all
    far = math.hypot(1.0, 1.9)  # r2 to r3
    near = points.neighbours_within(2.0)
    assert [sorted(row) for row in near] == [[1, 2], [0], [0]]
    assert near[0][1] == pytest.approx(0.9) and near[1][0] == pytest.approx(0.9)
    assert near[0][2] == pytest.approx(math.hypot(0.1, 1.9)) == near[2][0]
    assert [sorted(row) for row in points.neighbours_within(far + 1e-9)] == [[1, 2], [0, 2],
                                                                             [0, 1]]
    assert points.neighbours_within(2.0) is near
    xs, ys = points.coordinates_m
    assert xs == pytest.approx([0.1, 1.0, 0.0]) and ys == pytest.approx([0.0, 0.0, 1.9])
    assert team.at(x + 1.0) is not points


def test_sixteen_create2s_cross_a_4_m_circle_with_no_relaxed_safety_row():
    mission = crossing_mission(16, "create2")
    run = run_closed_loop(mission)
    assert set(run["reached"]) == {f"go{k}" for k in range(1, 17)}
    assert max(run["reached"].values()) <= 40.0
    assert run["min_distance"] >= 0.3
    assert run["safety_slack"] <= ControllerSettings().slack_tolerance


def test_a_symmetric_deadlock_is_detected_and_resolved_by_turning_right():
    """Without the keep-right rule, 16 robots crossing a circle all stop around its centre
    (every safe command is zero) and stay there; the detour gets every one home."""
    mission = crossing_mission(16, "holonomic")
    no_keep_right = NominalSettings(pass_distance_m=1e-9)
    stuck = run_closed_loop(
        mission, duration=20.0, settings=ControllerSettings(nominal=no_keep_right, deadlock=None)
    )
    assert stuck["reached"] == {}
    centre_distances = np.hypot(*stuck["trajectory"][-1].reshape(-1, 3)[:, :2].T)
    assert centre_distances.max() < 1.5  # jammed around the centre, 2 m from every goal
    freed = run_closed_loop(mission, settings=ControllerSettings(nominal=no_keep_right))
    assert set(freed["reached"]) == {f"go{k}" for k in range(1, 17)}
    assert max(freed["reached"].values()) <= 40.0
    assert freed["detour_robot_steps"] > 0
    assert freed["min_distance"] >= 0.3
    assert freed["safety_slack"] <= ControllerSettings().slack_tolerance


ON_R1S_GOAL = (
    "  r1: {model: holonomic, start: [0, 0, 0], max_speed: [0.5, 0.5, 1]}\n"
    "  r2: {model: holonomic, start: [2, 0, 0], max_speed: [0.5, 0.5, 1]}"
)
"""r2 stands on r1's goal [2, 0] (go1 below), r1 2 m away."""


def test_a_robot_with_no_goal_gives_way_to_one_whose_goal_it_stands_on():
    mission = parse_mission_text(mission_text(
        ON_R1S_GOAL, "go1: F[0,12] dist(r1, [2, 0]) < 0.2\napart: G[0,15] dist(r1, r2) > 0.5"))
    run = run_closed_loop(mission, duration=15.0)
    assert run["reached"]["go1"] < 12.0
    assert not [record for record in run["feedback"] if record.kind == FeedbackKind.DEADLOCK]
    assert run["min_distance"] >= 0.5
    assert run["safety_slack"] <= ControllerSettings().slack_tolerance
    assert np.hypot(*(run["trajectory"][-1][3:5] - [2.0, 0.0])) > 0.5  # r2 made room
    held = run_closed_loop(mission, duration=15.0, settings=ControllerSettings(
        nominal=NominalSettings(give_way_m=0.0)))
    assert "go1" not in held["reached"]  # without giving way r2 walls the goal off


def test_a_deadlock_that_cannot_be_resolved_is_reported_before_the_deadline():
    """r2 must stay on r1's goal: r1 cannot get there without breaking the separation."""
    mission = parse_mission_text(mission_text(
        ON_R1S_GOAL,
        "go1: F[0,12] dist(r1, [2, 0]) < 0.2\napart: G[0,15] dist(r1, r2) > 0.5\n"
        "stay: G[0,15] dist(r2, [2, 0]) < 0.1",
    ))
    run = run_closed_loop(mission, duration=15.0)
    records = [record for record in run["feedback"] if record.kind == FeedbackKind.DEADLOCK]
    assert len(records) == 1
    assert records[0].robots == ("r1", "r2") and records[0].items == ("go1",)
    assert records[0].t < 12.0
    decode("feedback", encode("feedback", feedback_from_record(records[0])))
    assert run["min_distance"] >= 0.5
    assert run["safety_slack"] <= ControllerSettings().slack_tolerance
    assert run["trajectory"][-1][3:5] == pytest.approx([2.0, 0.0], abs=0.1)


def test_deadlock_monitor_detours_a_still_robot_and_reports_once():
    settings = DeadlockSettings()
    monitor = DeadlockMonitor(settings)
    goals = (("go", "go"),)
    moving = [monitor.update(0.1 * k, goals, -1.0 + 0.01 * k, math.inf, 0.5) for k in range(50)]
    assert not any(verdict.detour for verdict in moving)  # progress: 0.1 m/s
    still = [monitor.update(5.0 + 0.1 * k, goals, -0.5, 10.0 - 0.1 * k, 0.0) for k in range(80)]
    # Last moving at t = 4.9 s (and no progress since 4.5 s): still for stall_time_s at 5.9 s.
    first_detour = next(k for k, verdict in enumerate(still) if verdict.detour)
    assert 5.0 + 0.1 * first_detour == pytest.approx(4.9 + settings.stall_time_s)
    reports = [k for k, verdict in enumerate(still) if verdict.report]
    assert len(reports) == 1 and 10.0 - 0.1 * reports[0] < settings.report_spare_s
    assert 10.0 - 0.1 * (reports[0] - 1) >= settings.report_spare_s


GOAL_BEHIND = "go: F[0,4] dist(r1, [-2, 0]) < 0.3"
"""A Create 2 facing +x with a goal 2 m behind it, due in 4 s: out of reach even in full
reverse, so its goal row gives way from the start."""


def _wheel_speeds(mission, settings, duration_s=4.0):
    run = run_closed_loop(mission, duration=duration_s, settings=settings)
    at_rest = np.zeros(2)
    return run, np.array([Create2Model().input_rows @ u for u in [at_rest, *run["commands"]]])


@pytest.mark.parametrize("accel", [None, 1.0])
def test_with_an_acceleration_limit_no_wheel_speed_changes_faster_than_it(accel):
    mission = parse_mission_text(mission_text("  r1: {model: create2, start: [0, 0, 0]}",
                                              GOAL_BEHIND))
    run, wheels = _wheel_speeds(mission, ControllerSettings(wheel_accel_m_s2=accel))
    # Until the goal is met: an idle robot (no CBF left) is told to stop at once, and its
    # wheels brake as fast as they can.
    chosen = 1 + next((k for k, status in enumerate(run["statuses"]) if status == STATUS_IDLE),
                      len(run["statuses"]))
    largest_change_m_s = float(np.abs(np.diff(wheels[:chosen], axis=0)).max())
    if accel is None:
        assert largest_change_m_s > 0.49, "unlimited, the wheels are asked to jump"
    else:
        assert largest_change_m_s <= accel * 0.1 + 1e-6


def test_a_robot_behind_schedule_that_may_not_back_up_turns_towards_its_goal():
    """No command meets the goal row; the least-violating one was full reverse. The nominal
    go-to-goal law of a robot told not to back up (`reverse=False`), within the safety rows,
    turns on the spot and then drives forward."""
    mission = parse_mission_text(mission_text("  r1: {model: create2, start: [0, 0, 0]}",
                                              GOAL_BEHIND))
    settings = ControllerSettings(wheel_accel_m_s2=1.0, nominal=NominalSettings(reverse=False))
    run, _ = _wheel_speeds(mission, settings, duration_s=8.0)
    assert STATUS_RELAXED in run["statuses"]
    commands = np.array(run["commands"])
    assert commands[:, 0].min() >= -1e-6, "never backwards"
    assert abs(run["trajectory"][20][2]) > 2.5, "turned around within 2 s"
    assert run["trajectory"][-1][0] < -1.2, "and drove towards the goal"


def test_a_create2_backs_up_to_a_goal_behind_it_instead_of_turning_around():
    """The same goal 2 m behind: by default the robot drives backwards at it, keeping its
    heading, and gets there sooner than turning around would let it."""
    mission = parse_mission_text(mission_text("  r1: {model: create2, start: [0, 0, 0]}",
                                              GOAL_BEHIND))
    run, _ = _wheel_speeds(mission, ControllerSettings(wheel_accel_m_s2=1.0), duration_s=8.0)
    commands = np.array(run["commands"])
    assert commands[:, 0].min() < -0.45, "backwards at nearly full speed"
    headings = np.array([state[2] for state in run["trajectory"]])
    assert np.abs(headings).max() < 0.2, "never turned around"
    reached = next(k for k, state in enumerate(run["trajectory"])
                   if math.hypot(state[0] + 2.0, state[1]) < 0.3)
    assert reached * 0.1 < 5.5, "within 5.5 s: 1.7 m at 0.5 m/s and the 1 m/s^2 start"


@pytest.mark.parametrize("neighbour_barrier_m", [None, 0.8, 0.2])
def test_a_create2_backs_up_in_the_open_but_turns_on_the_spot_in_a_crowd(neighbour_barrier_m):
    """Backing up leads with the robot's blind side into its neighbours, and in the 32-Create
    crossing 28 of 32 robots arrived instead of 31: with a separation barrier below
    `reverse_clearance_m` (0.5 m) the robot turns towards a goal behind it instead."""
    nominal = NominalController(Create2Model(), NominalSettings())
    nominal.begin()
    nominal.add_disk((-2.0, 0.0), 0.25)
    if neighbour_barrier_m is not None:
        nominal.add_neighbour(neighbour_barrier_m, (0.0, -1.0, 0.0))  # a robot on its left
    v, omega = nominal.command(np.zeros(3), (0.1, 0.0)).tolist()
    if neighbour_barrier_m is None or neighbour_barrier_m >= 0.5:
        assert v < -0.3 and abs(omega) < 0.1, "straight back"
    else:
        assert v == 0.0 and abs(omega) > 1.0, "turns on the spot"

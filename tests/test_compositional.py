"""One automaton per item, run side by side, against the paper's one product automaton.

Both planners run the same code (the one-product planner is the component planner with a
single component), so the comparison is of the joint choice over components with the choice
over the product: the same chosen goals at every tick and the same verdicts, on the paper's
examples and on random small specs. Generated teams of 8 and 16 robots, far beyond what the
product automaton allows, are satisfied and checked by the monitor.
"""

from __future__ import annotations

import random
from pathlib import Path

import pytest

from eventstl.base_station.core import compile_mission
from eventstl.base_station.recorder import read_run
from eventstl.sim.fast import run_fast
from eventstl.sim.scenarios import crossing_mission, team_mission, tour_mission
from eventstl.spec.ast import ScheduledEvent
from eventstl.spec.mission import load_mission, parse_mission_text

EXAMPLES = Path(__file__).resolve().parent.parent / "examples"


def goals_and_verdicts(mission, tmp_path: Path, monolithic: bool, schedule=None):
    """When the chosen goals change and to which (proposition, robot, activation time);
    per item, the verdict and robustness."""
    compiled = compile_mission(mission, cache_dir=str(tmp_path / "cache"), monolithic=monolithic)
    outputs = run_fast(compiled, tmp_path / ("one" if monolithic else "components"), schedule)
    plans = []  # when the chosen goals change, and to what (state changes alone differ)
    for plan in read_run(outputs.mcap_path).plans:
        goals = sorted((a.prop, a.robot, round(a.t_int, 3)) for a in plan.active)
        if not plans or plans[-1][1] != goals:
            plans.append((round(plan.t, 3), goals))
    verdicts = {name: (item["satisfied"], round(item["robustness"], 9))
                for name, item in outputs.report["items"].items()}
    return plans, verdicts, len(compiled.automaton.components)


def assert_planners_agree(mission, tmp_path: Path, schedule=None) -> None:
    components = goals_and_verdicts(mission, tmp_path, False, schedule)
    one = goals_and_verdicts(mission, tmp_path, True, schedule)
    assert one[2] == 1 and components[2] == len(mission.spec.items)
    assert components[0] == one[0], "the same goals chosen at every plan"
    assert components[1] == one[1], "the same verdicts and robustness"


@pytest.mark.parametrize(
    ("name", "alarm_at_s"),
    [("single", None), ("multi", None), ("physical", None), ("physical", 3.0)],
    ids=["single", "multi", "physical-alarm-17", "physical-alarm-3"],
)
def test_paper_examples_plan_alike(name: str, alarm_at_s: float | None, tmp_path: Path) -> None:
    mission = load_mission(EXAMPLES / f"paper_{name}.yaml")
    schedule = None if alarm_at_s is None else (
        ScheduledEvent(t=alarm_at_s, values=(("alarm", True),)),)
    assert_planners_agree(mission, tmp_path, schedule)


def test_two_patrols_of_one_robot_are_met_by_both_planners(tmp_path: Path) -> None:
    """The one automaton of G F a & G F b alternates a and b as the components do (which comes
    first is a tie they break differently). With examples/patrol.yaml's five items the one
    automaton lets the patrols lapse (docs/planner.md)."""
    mission = parse_mission_text(
        "name: two-patrols\nrobots:\n  r1: {model: create2, start: [0, 0, 0]}\nspec: |\n"
        "  a: G[0,30] F[0,12] dist(r1, [1.5, 0]) < 0.3\n"
        "  b: G[0,30] F[0,12] dist(r1, [0, 1]) < 0.3\n"
        "sim: {duration: 42, rate_hz: 10}\n")
    for monolithic in (False, True):
        _, verdicts, _ = goals_and_verdicts(mission, tmp_path, monolithic)
        assert all(satisfied for satisfied, _ in verdicts.values()), (monolithic, verdicts)


ROBOTS = (
    "  r1: {model: holonomic, start: [0, 0, 0], max_speed: [0.6, 0.6, 0.5]}\n"
    "  r2: {model: holonomic, start: [0, 1.5, 0], max_speed: [0.6, 0.6, 0.5]}\n"
)


def random_item(rng: random.Random, robot: str) -> str:
    """One item of a shape the language supports, with random goals and windows."""
    x, y = rng.uniform(-2.5, 2.5), rng.uniform(-2.5, 2.5)
    a = rng.choice([0, 1, 2])
    b = a + rng.choice([8, 10, 12])
    goal = f"dist({robot}, [{x:.2f}, {y:.2f}]) < 0.4"
    shapes = [
        f"F[{a},{b}] {goal}",
        f"G(alarm -> F[0,{rng.choice([6, 8])}] {goal})",
        f"dist({robot}, [0, 0]) < 4 U[{a},{b}] {goal}",
        f"F[{a},{b}] {goal} | F[{a},{b}] dist({robot}, [{-x:.2f}, {-y:.2f}]) < 0.4",
        f"G(alarm -> G[0,3] dist({robot}, [{x:.2f}, {y:.2f}]) < 1.5)",
    ]
    return rng.choice(shapes)


@pytest.mark.parametrize("seed", range(6))
def test_random_small_specs_plan_alike(seed: int, tmp_path: Path) -> None:
    rng = random.Random(seed)
    items = [f"  i{k}: {random_item(rng, rng.choice(['r1', 'r2']))}\n"
             for k in range(rng.choice([2, 3]))]
    items.append("  apart: G[0,20] dist(r1, r2) > 0.3\n")
    alarm = rng.choice([2.0, 5.0, 9.0])
    text = (f"name: random-{seed}\nevents: [alarm]\nrobots:\n{ROBOTS}spec: |\n{''.join(items)}"
            f"sim:\n  duration: 20\n  rate_hz: 10\n  events:\n    - {{t: {alarm}, alarm: true}}\n")
    assert_planners_agree(parse_mission_text(text, f"random-{seed}.yaml"), tmp_path)


@pytest.mark.parametrize("robots", [8, 16])
def test_generated_teams_are_satisfied(robots: int, tmp_path: Path) -> None:
    mission = team_mission(robots)
    compiled = compile_mission(mission, cache_dir=str(tmp_path / "cache"))
    assert len(compiled.automaton.components) == len(mission.spec.items)
    report = run_fast(compiled, tmp_path / "run").report
    assert report["satisfied"], {k: v for k, v in report["items"].items() if not v["satisfied"]}
    exits = [name for name in report["items"] if name.startswith("exit")]
    assert exits and all(not report["items"][name]["vacuous"] for name in exits)
    assert report["relaxed_robot_steps"] == 0
    alarms = [record for record in report["feedback"]
              if record.kind in ("deadline_missed", "spec_violated", "qp_infeasible")]
    assert alarms == [], "the run-time feedback agrees with the verdict"


def test_a_tour_of_fifteen_timed_stops_is_met(tmp_path: Path) -> None:
    compiled = compile_mission(tour_mission(15), cache_dir=str(tmp_path / "cache"))
    report = run_fast(compiled, tmp_path / "run").report
    assert report["satisfied"], {k: v for k, v in report["items"].items() if not v["satisfied"]}
    assert len(report["items"]) == 15


def test_sixteen_create2s_crossing_through_the_planner_keep_every_separation(
    tmp_path: Path,
) -> None:
    compiled = compile_mission(crossing_mission(16), cache_dir=str(tmp_path / "cache"))
    report = run_fast(compiled, tmp_path / "run").report
    assert report["satisfied"], {k: v for k, v in report["items"].items() if not v["satisfied"]}
    assert report["items"]["apart"]["robustness"] > 0.0
    assert report["relaxed_safety_robot_steps"] == 0, "reach rows may give way, safety never"

"""One automaton per item, run side by side, against the paper's one product automaton.

Both planners run the same code (the one-product planner is the component planner with a
single component), so the comparison is of the joint choice over components with the choice
over the product: the same chosen goals at every tick and the same verdicts, on the paper's
examples and on random small specs. Generated teams of 8 and 16 robots, far beyond what the
product automaton allows, are satisfied and checked by the monitor.
"""

from __future__ import annotations

import random
from dataclasses import dataclass
from pathlib import Path

import pytest

from eventstl.base_station.core import compile_mission
from eventstl.base_station.recorder import read_run
from eventstl.sim.fast import run_fast
from eventstl.sim.scenarios import team_mission, tour_mission
from eventstl.spec.abstraction import abstract
from eventstl.spec.ast import ScheduledEvent
from eventstl.spec.mission import load_mission, parse_mission_text

EXAMPLES = Path(__file__).resolve().parent.parent / "examples"

pytestmark = pytest.mark.xdist_group("compositional")
"""One xdist worker for the module (`--dist loadgroup`), so `cache_dir` is one cache: spread
over four workers, each rebuilt the automata the others had."""


@pytest.fixture(scope="module")
def cache_dir(tmp_path_factory) -> str:
    """One automaton cache for the module's tests (Spot translates each distinct part once:
    the physical demo's parts serve both of its alarm times, the components' runs and the one
    automaton's). The cache itself is tested in tests/test_automaton.py."""
    return str(tmp_path_factory.mktemp("automata"))


@dataclass(frozen=True)
class Planned:
    """What a fast run chose and how it was judged."""

    plans: list[tuple[float, list[tuple[str, str, float]]]]
    """When the chosen goals change (s) and to which (proposition, robot, activation time)."""
    verdicts: dict[str, tuple[bool, float]]
    """Per item, the verdict and robustness."""
    components: int
    first_violation_s: float | None
    """When the automaton first had no edge for the valuation (`spec_violated`), if ever."""


def goals_and_verdicts(mission, tmp_path: Path, cache_dir: str, monolithic: bool,
                       schedule=None) -> Planned:
    """One fast run (no figure: the plans and the report are compared) with one automaton per
    part, or with `monolithic` the one product automaton."""
    compiled = compile_mission(mission, cache_dir=cache_dir, monolithic=monolithic)
    outputs = run_fast(compiled, tmp_path / ("one" if monolithic else "components"), schedule,
                       plot=False)
    plans = []  # when the chosen goals change, and to what (state changes alone differ)
    for plan in read_run(outputs.mcap_path).plans:
        goals = sorted((a.prop, a.robot, round(a.t_int, 3)) for a in plan.active)
        if not plans or plans[-1][1] != goals:
            plans.append((round(plan.t, 3), goals))
    verdicts = {name: (item["satisfied"], round(item["robustness"], 9))
                for name, item in outputs.report["items"].items()}
    violated_s = min((record["t"] for record in outputs.report["feedback"]
                      if record["kind"] == "spec_violated"), default=None)
    return Planned(plans, verdicts, len(compiled.automaton.components), violated_s)


def assert_planners_agree(mission, tmp_path: Path, cache_dir: str, schedule=None,
                          until_violation: bool = False) -> None:
    """The same goals at every plan and the same verdicts; with `until_violation`, a run in
    which an item is violated is compared up to the violation only: from then on the one
    automaton has no edge and stops for every item, while the other components go on."""
    components = goals_and_verdicts(mission, tmp_path, cache_dir, False, schedule)
    one = goals_and_verdicts(mission, tmp_path, cache_dir, True, schedule)
    assert one.components == 1 and components.components == len(abstract(mission).parts)
    if until_violation and one.first_violation_s is not None:
        before = [plan for plan in one.plans if plan[0] < one.first_violation_s]
        assert before and components.plans[:len(before)] == before, "the same goals until then"
        return
    assert components.plans == one.plans, "the same goals chosen at every plan"
    assert components.verdicts == one.verdicts, "the same verdicts and robustness"


@pytest.mark.parametrize(
    ("name", "alarm_at_s"),
    [("single", None), ("multi", None), ("physical", None), ("physical", 3.0)],
    ids=["single", "multi", "physical-alarm-17", "physical-alarm-3"],
)
def test_paper_examples_plan_alike(name: str, alarm_at_s: float | None, tmp_path: Path,
                                   cache_dir: str) -> None:
    mission = load_mission(EXAMPLES / f"paper_{name}.yaml")
    schedule = None if alarm_at_s is None else (
        ScheduledEvent(t=alarm_at_s, values=(("alarm", True),)),)
    assert_planners_agree(mission, tmp_path, cache_dir, schedule)


def test_two_patrols_of_one_robot_are_met_by_both_planners(tmp_path: Path,
                                                          cache_dir: str) -> None:
    """The one automaton of G F a & G F b alternates a and b as the components do (which comes
    first is a tie they break differently). With examples/patrol.yaml's five items the one
    automaton lets the patrols lapse (docs/planner.md)."""
    mission = parse_mission_text(
        "name: two-patrols\nrobots:\n  r1: {model: create2, start: [0, 0, 0]}\nspec: |\n"
        "  a: G[0,30] F[0,12] dist(r1, [1.5, 0]) < 0.3\n"
        "  b: G[0,30] F[0,12] dist(r1, [0, 1]) < 0.3\n"
        "sim: {duration: 42, rate_hz: 10}\n")
    for monolithic in (False, True):
        verdicts = goals_and_verdicts(mission, tmp_path, cache_dir, monolithic).verdicts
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
def test_random_small_specs_plan_alike(seed: int, tmp_path: Path, cache_dir: str) -> None:
    rng = random.Random(seed)
    items = [f"  i{k}: {random_item(rng, rng.choice(['r1', 'r2']))}\n"
             for k in range(rng.choice([2, 3]))]
    items.append("  apart: G[0,20] dist(r1, r2) > 0.3\n")
    alarm = rng.choice([2.0, 5.0, 9.0])
    text = (f"name: random-{seed}\nevents: [alarm]\nrobots:\n{ROBOTS}spec: |\n{''.join(items)}"
            f"sim:\n  duration: 20\n  rate_hz: 10\n  events:\n    - {{t: {alarm}, alarm: true}}\n")
    assert_planners_agree(parse_mission_text(text, f"random-{seed}.yaml"), tmp_path, cache_dir)


@pytest.mark.parametrize("seed", range(4))
def test_random_items_joined_by_and_plan_alike(seed: int, tmp_path: Path,
                                               cache_dir: str) -> None:
    """Items whose top-level conjuncts are their own components (patrols aside: there the one
    automaton plans late, below) choose as the one automaton does."""
    rng = random.Random(100 + seed)
    items = []
    for k in range(2):
        robot = rng.choice(["r1", "r2"])
        items.append(f"  i{k}: ({random_item(rng, robot)}) & ({random_item(rng, robot)})\n")
    items.append("  apart: G[0,20] dist(r1, r2) > 0.3\n")
    text = (f"name: and-{seed}\nevents: [alarm]\nrobots:\n{ROBOTS}spec: |\n{''.join(items)}"
            "sim:\n  duration: 20\n  rate_hz: 10\n  events:\n    - {t: 4.0, alarm: true}\n")
    mission = parse_mission_text(text, f"and-{seed}.yaml")
    assert len(abstract(mission).parts) > len(mission.spec.items)
    assert_planners_agree(mission, tmp_path, cache_dir, until_violation=True)


PATROL_AND_GOAL = (
    # One robot, one item: the one automaton of `G F p & F q` asks for p only once q is met
    # (at 20 s, after the patrol's first deadline).
    "name: patrol-and\nrobots:\n  r1: {model: create2, start: [0, 0, 0]}\nspec: |\n"
    "  p: G[0,40] F[0,12] dist(r1, [1.5, 0]) < 0.3 & F[20,30] dist(r1, [0, 1]) < 0.3\n"
    "sim: {duration: 55, rate_hz: 10}\n",
    # G(alarm -> (G F p & F q)) is planned as G F p and G(alarm -> F q): one automaton serves
    # q (due 8-18 s) before the patrol's first window after the alarm (2-8 s) ends.
    "name: trig\nevents: [alarm]\nrobots:\n  r1: {model: create2, start: [0, 0, 0]}\n"
    "spec: |\n  p: G(alarm -> G[0,16] F[0,6] dist(r1, [1, 0]) < 0.3 & "
    "F[8,16] dist(r1, [-0.5, 0.8]) < 0.3)\n"
    "sim:\n  duration: 40\n  rate_hz: 10\n  events:\n    - {t: 2.0, alarm: true}\n"
    "    - {t: 2.5, alarm: false}\n",
)


@pytest.mark.parametrize("text", PATROL_AND_GOAL, ids=["top-level", "after-an-alarm"])
def test_a_patrol_joined_by_and_to_a_goal_is_pursued_at_once(text: str, tmp_path: Path,
                                                            cache_dir: str) -> None:
    """The item's conjuncts as components meet the patrol; the one automaton lets it lapse."""
    mission = parse_mission_text(text)
    planned = goals_and_verdicts(mission, tmp_path, cache_dir, monolithic=False)
    components = planned.verdicts
    one = goals_and_verdicts(mission, tmp_path, cache_dir, monolithic=True).verdicts
    assert planned.components == 2
    assert components["p"][0] and components["p"][1] > 0.0, components
    assert not one["p"][0], "the one automaton lets the patrol lapse"


@pytest.mark.parametrize("robots", [8, 16])
def test_generated_teams_are_satisfied(robots: int, tmp_path: Path, cache_dir: str) -> None:
    mission = team_mission(robots)
    compiled = compile_mission(mission, cache_dir=cache_dir)
    assert len(compiled.automaton.components) == len(mission.spec.items)
    report = run_fast(compiled, tmp_path / "run", plot=False).report
    assert report["satisfied"], {k: v for k, v in report["items"].items() if not v["satisfied"]}
    exits = [name for name in report["items"] if name.startswith("exit")]
    assert exits and all(not report["items"][name]["vacuous"] for name in exits)
    assert report["relaxed_robot_steps"] == 0
    alarms = [record for record in report["feedback"]
              if record["kind"] in ("deadline_missed", "spec_violated", "qp_infeasible")]
    assert alarms == [], "the run-time feedback agrees with the verdict"


def test_a_tour_of_fifteen_timed_stops_is_met(tmp_path: Path, cache_dir: str) -> None:
    compiled = compile_mission(tour_mission(15), cache_dir=cache_dir)
    report = run_fast(compiled, tmp_path / "run", plot=False).report
    assert report["satisfied"], {k: v for k, v in report["items"].items() if not v["satisfied"]}
    assert len(report["items"]) == 15

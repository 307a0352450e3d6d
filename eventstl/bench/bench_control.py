"""Control benchmarks: the time of one control step, and which CBF composition works.

1. Timing: the four robots of examples/paper_multi.yaml in closed loop (30 s at 10 Hz, approach
   at 12 s, align at 14 s); median and p95 of one control step for all four robots, and of
   one robot's QP solve (`CbfQp.solve`, which skips PIQP when the nominal command already
   meets every row).
2. Composition: one QP row per CBF against log-sum-exp (sharpness 1 as in the paper, and 10)
   on the paper's examples and on harder crossings, also without the nominal controller's
   keep-right rule; counts the robot-steps whose CBF rows had to be relaxed, the reach items
   met inside their windows, and the closest approach.
3. Template margins: with a nominal command too slow to make it alone, when the REACH CBF gets
   h >= 0 and how far above 0 it is at the deadline.
4. Dense crossings (eventstl.sim.scenarios): 16 and 32 robots on a circle, each bound for its
   antipode, every pair 0.3 m apart: outcome, relaxed safety rows, detours, and the control
   step of all robots per tick (median, p95) with separation rows pruned and, for 32 robots,
   with every row; and the symmetric deadlock without the keep-right rule, with and without
   the deadlock detour.

The plan comes from a stand-in planner, not the base station, so the numbers isolate the
controller: every top-level proposition is active from t = 0, triggered ones from their
event's onset, and a REACH proposition is dropped once it holds inside its window.
"""

from __future__ import annotations

import math
import statistics
import time
from pathlib import Path

import numpy as np

from eventstl.activation import Activation
from eventstl.onboard.cbf import TemplateSettings
from eventstl.onboard.controller import (
    STATUS_RELAXED,
    STATUS_STOPPED,
    ControllerSettings,
    RobotController,
    activations_by_robot,
    team_points,
)
from eventstl.onboard.models import make_model
from eventstl.onboard.nominal import NominalSettings
from eventstl.sim.scenarios import crossing_mission
from eventstl.spec.abstraction import HOLD, REACH, abstract
from eventstl.spec.ast import EventRef
from eventstl.spec.mission import load_mission, parse_mission_text

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"
DT_S = 0.1

NO_KEEP_RIGHT = NominalSettings(pass_distance_m=1e-9)
COMPOSITIONS = {
    "rows": ("rows", ControllerSettings()),
    "lse_sharpness_1": ("lse", ControllerSettings(lse_sharpness=1.0)),
    "lse_sharpness_10": ("lse", ControllerSettings(lse_sharpness=10.0)),
    "rows_no_keep_right": ("rows", ControllerSettings(nominal=NO_KEEP_RIGHT)),
    "lse_10_no_keep_right": ("lse", ControllerSettings(lse_sharpness=10.0, nominal=NO_KEEP_RIGHT)),
}


def _swap_mission(model: str) -> str:
    bounds = ", max_speed: [0.5, 0.5, 0.5]" if model == "holonomic" else ""
    return f"""name: swap
robots:
  r1: {{model: {model}, start: [0, 0, 0]{bounds}}}
  r2: {{model: {model}, start: [3, 0, 3.14159]{bounds}}}
spec: |
  go1: F[0,15] dist(r1, [3, 0]) < 0.3
  go2: F[0,15] dist(r2, [0, 0]) < 0.3
  apart: G[0,20] dist(r1, r2) > 0.5
sim: {{duration: 20}}
"""


def _cross_mission(model: str) -> str:
    """Four robots on the corners of a 2 m square, each bound for the opposite corner."""
    bounds = ", max_speed: [0.5, 0.5, 0.5]" if model == "holonomic" else ""
    pairs = [(i, j) for i in range(1, 5) for j in range(i + 1, 5)]
    apart = " & ".join(f"dist(r{i}, r{j}) > 0.3" for i, j in pairs)
    return f"""name: cross
robots:
  r1: {{model: {model}, start: [0, 0, 0.785]{bounds}}}
  r2: {{model: {model}, start: [2, 0.02, 2.356]{bounds}}}
  r3: {{model: {model}, start: [2, 2, -2.356]{bounds}}}
  r4: {{model: {model}, start: [0, 2, -0.785]{bounds}}}
spec: |
  go1: F[0,12] dist(r1, [2, 2]) < 0.3
  go2: F[0,12] dist(r2, [0, 2]) < 0.3
  go3: F[0,12] dist(r3, [0, 0]) < 0.3
  go4: F[0,12] dist(r4, [2, 0]) < 0.3
  apart: G[0,20] ({apart})
sim: {{duration: 20}}
"""


def _multi_as_create2() -> str:
    """paper_multi with Create 2s instead of holonomic robots (0.5 m/s, unicycles)."""
    lines = (EXAMPLES / "paper_multi.yaml").read_text().splitlines()
    out = []
    for line in lines:
        if line.startswith("  r") and "model: holonomic" in line:
            name, _, rest = line.partition(":")
            start = rest[rest.index("start:") : rest.index("]") + 1]
            line = f"{name}: {{model: create2, {start}}}"
        out.append(line)
    return "\n".join(out) + "\n"


def scenarios() -> dict[str, tuple[object, dict[float, str]]]:
    """name -> (mission, {event onset s: event name})."""
    multi_events = {12.0: "approach", 14.0: "align"}
    return {
        "paper_multi": (load_mission(EXAMPLES / "paper_multi.yaml"), multi_events),
        "paper_multi_create2": (parse_mission_text(_multi_as_create2()), multi_events),
        "paper_physical": (load_mission(EXAMPLES / "paper_physical.yaml"), {17.0: "alarm"}),
        "swap_holonomic": (parse_mission_text(_swap_mission("holonomic")), {}),
        "swap_create2": (parse_mission_text(_swap_mission("create2")), {}),
        "cross_holonomic": (parse_mission_text(_cross_mission("holonomic")), {}),
        "cross_create2": (parse_mission_text(_cross_mission("create2")), {}),
    }


def _activations(abstraction, prop, t_int: float, x: np.ndarray) -> list[Activation]:
    h0 = min(abstraction.predicates[index].value(x) for index in prop.predicates)
    return [Activation(prop.name, prop.item, r, t_int, prop.a, prop.b, h0) for r in prop.robots]


def closed_loop(mission, events: dict[float, str], composition: str, settings, on_tick=None):
    """Run the mission with the stand-in planner; on_tick(controllers, t, x, plan) -> results
    replaces the plain step loop (for timing); plan maps each robot to its activations."""
    abstraction = abstract(mission)
    names = mission.robot_names
    team = team_points(mission, abstraction)  # as in sim --fast: computed once per tick
    controllers = [RobotController(mission, abstraction, n, composition, settings, team)
                   for n in names]
    models = [make_model(robot) for robot in mission.robots]
    x = np.array([v for robot in mission.robots for v in robot.start], dtype=float)
    active = {
        prop.name: _activations(abstraction, prop, 0.0, x)
        for prop in abstraction.propositions
        if prop.trigger is None and prop.kind in (REACH, HOLD)
    }
    reach_windows = {}
    for prop in abstraction.propositions:
        if prop.kind == REACH and prop.trigger is None:
            reach_windows[prop.name] = (prop.a, prop.b)
    for onset, event in events.items():
        for prop in abstraction.propositions:
            if prop.kind == REACH and prop.trigger == EventRef(event):
                reach_windows[prop.name] = (onset + prop.a, onset + prop.b)
    propositions = {prop.name: prop for prop in abstraction.propositions}
    reached: dict[str, float] = {}
    relaxed = 0
    safety_relaxed = 0
    detours = 0
    robot_steps = 0
    tolerance = settings.slack_tolerance
    closest = math.inf
    for k in range(int(round(mission.sim.duration_s / DT_S)) + 1):
        t = k * DT_S
        for onset, event in events.items():
            if abs(t - onset) < 1e-9:
                for prop in abstraction.propositions:
                    if prop.trigger == EventRef(event):
                        active[prop.name] = _activations(abstraction, prop, t, x)
        for name in list(active):
            prop = propositions[name]
            first = active[name][0]
            if prop.kind == REACH and first.t_int + first.a <= t <= first.t_int + first.b:
                if min(abstraction.predicates[i].value(x) for i in prop.predicates) >= 0:
                    reached[name] = t
                    del active[name]
        plan = activations_by_robot([item for group in active.values() for item in group])
        if on_tick is None:
            results = [c.step(t, x, plan.get(c.robot_name, ())) for c in controllers]
        else:
            results = on_tick(controllers, t, x, plan)
        for result in results:
            robot_steps += 1
            relaxed += result.status in (STATUS_RELAXED, STATUS_STOPPED)
            safety_relaxed += result.safety_slack > tolerance
            detours += result.detour
        for i, (model, result) in enumerate(zip(models, results, strict=True)):
            x[3 * i : 3 * i + 3] = model.integrate(x[3 * i : 3 * i + 3], result.u, DT_S)
        positions = x.reshape(-1, 3)[:, :2]
        gaps = np.hypot(*(positions[:, None, :] - positions[None, :, :]).transpose(2, 0, 1))
        closest = min(closest, float(gaps[np.triu_indices(len(names), 1)].min()))
    met = sum(
        1 for name, (start, end) in reach_windows.items() if start <= reached.get(name, -1) <= end
    )
    return {
        "relaxed_robot_steps": relaxed,
        "safety_relaxed_robot_steps": safety_relaxed,
        "detour_robot_steps": detours,
        "robot_steps": robot_steps,
        "reach_met": met,
        "reach_total": len(reach_windows),
        "last_reach_s": round(max(reached.values()), 1) if reached else None,
        "closest_approach_m": round(closest, 3),
    }


def _percentiles_us(samples: list[float]) -> dict[str, float]:
    return {
        "median_us": round(statistics.median(samples) * 1e6, 1),
        "p95_us": round(float(np.percentile(samples, 95)) * 1e6, 1),
    }


def time_paper_multi() -> dict:
    """One control step of all four paper_multi robots, and one robot's QP solve."""
    mission = load_mission(EXAMPLES / "paper_multi.yaml")
    step_times: list[float] = []
    solve_times: list[float] = []
    wrapped: set[int] = set()

    def timed(solve):
        def run_solve(*args):
            started = time.perf_counter()
            solution = solve(*args)
            solve_times.append(time.perf_counter() - started)
            return solution

        return run_solve

    def on_tick(controllers, t, x, plan):
        for controller in controllers:
            if id(controller) not in wrapped:
                controller.qp.solve = timed(controller.qp.solve)
                wrapped.add(id(controller))
        started = time.perf_counter()
        results = [c.step(t, x, plan.get(c.robot_name, ())) for c in controllers]
        step_times.append(time.perf_counter() - started)
        return results

    for _ in range(3):
        closed_loop(
            mission, {12.0: "approach", 14.0: "align"}, "rows", ControllerSettings(), on_tick
        )
    return {
        "four_robot_step": _percentiles_us(step_times),
        "qp_solve_per_robot": _percentiles_us(solve_times),
        "ticks": len(step_times),
    }


def _timed_closed_loop(mission, settings: ControllerSettings) -> dict:
    """closed_loop with the wall and CPU time of every tick's control step of all robots (on
    a loaded machine the wall time also counts waiting for a core)."""
    step_times: list[float] = []
    step_cpu_times: list[float] = []

    def on_tick(controllers, t, x, plan):
        started, cpu_started = time.perf_counter(), time.thread_time()
        results = [c.step(t, x, plan.get(c.robot_name, ())) for c in controllers]
        step_times.append(time.perf_counter() - started)
        step_cpu_times.append(time.thread_time() - cpu_started)
        return results

    outcome = closed_loop(mission, {}, "rows", settings, on_tick)
    return {**outcome, "all_robot_step": _percentiles_us(step_times),
            "all_robot_step_cpu": _percentiles_us(step_cpu_times)}


DENSE_SCENARIOS = {
    # name: (robots, model, circle diameter m, settings)
    "crossing_16_create2": (16, "create2", 4.0, ControllerSettings()),
    "crossing_32_holonomic": (32, "holonomic", 4.0, ControllerSettings()),
    "crossing_32_holonomic_every_row": (
        32, "holonomic", 4.0, ControllerSettings(prune_neighbours=False)
    ),
    # 32 Create 2s do not fit a 4 m circle: their control points start closer than the
    # 0.3 m + 2 x 0.1 m lead + margin a separation needs.
    "crossing_32_create2_6m": (32, "create2", 6.0, ControllerSettings()),
    "deadlock_16_holonomic_no_keep_right": (
        16, "holonomic", 4.0, ControllerSettings(nominal=NO_KEEP_RIGHT)
    ),
    "deadlock_16_holonomic_no_keep_right_no_detour": (
        16, "holonomic", 4.0, ControllerSettings(nominal=NO_KEEP_RIGHT, deadlock=None)
    ),
}


def dense_study() -> dict:
    return {
        name: _timed_closed_loop(crossing_mission(robots, model, diameter_m=diameter), settings)
        for name, (robots, model, diameter, settings) in DENSE_SCENARIOS.items()
    }


def composition_study() -> dict:
    results = {}
    for name, (mission, events) in scenarios().items():
        results[name] = {
            label: closed_loop(mission, events, composition, settings)
            for label, (composition, settings) in COMPOSITIONS.items()
        }
    return results


def margin_study() -> dict:
    """A REACH CBF alone (nominal crawling at ~1/1000 of full speed) on F[0,10] 3.2 m away."""
    results = {}
    for model in ("holonomic", "create2"):
        bounds = ", max_speed: [0.7, 0.7, 0.5]" if model == "holonomic" else ""
        mission = parse_mission_text(
            f"name: m\nrobots:\n  r1: {{model: {model}, start: [0, 0, 0]{bounds}}}\n"
            "spec: |\n  go: F[0,10] dist(r1, [3, 1]) < 0.5\n"
        )
        abstraction = abstract(mission)
        prop = abstraction.proposition("go")
        predicate = abstraction.predicates[prop.predicates[0]]
        for margin, early in ((0.0, 0.0), (0.05, 0.0), (0.0, 0.5), (0.05, 0.5)):
            settings = ControllerSettings(
                templates=TemplateSettings(reach_margin=margin, finish_early_s=early),
                nominal=NominalSettings(slow_radius_m=1e3),
            )
            controller = RobotController(mission, abstraction, "r1", "rows", settings)
            model_ = make_model(mission.robots[0])
            x = np.array(mission.robots[0].start, dtype=float)
            plan = _activations(abstraction, prop, 0.0, x)
            first = None
            h = predicate.value(x)
            for k in range(int(round(10.0 / DT_S)) + 1):
                t = k * DT_S
                h = predicate.value(x)
                if first is None and h >= 0:
                    first = round(t, 2)
                x = model_.integrate(x, controller.step(t, x, plan).u, DT_S)
            results[f"{model}_margin_{margin}_early_{early}"] = {
                "first_satisfied_s": first,
                "h_at_deadline": round(h, 4),
            }
    return results


def run(json: bool = False) -> dict:
    results = {
        "timing": time_paper_multi(),
        "composition": composition_study(),
        "template_margins": margin_study(),
        "dense": dense_study(),
    }
    if not json:
        timing = results["timing"]
        step, solve = timing["four_robot_step"], timing["qp_solve_per_robot"]
        print(
            f"paper_multi control step, 4 robots: median {step['median_us']} us, "
            f"p95 {step['p95_us']} us; one QP solve: median {solve['median_us']} us, "
            f"p95 {solve['p95_us']} us ({timing['ticks']} ticks)"
        )
        print("composition: relaxed robot-steps, reach items met, closest approach (m)")
        for scenario, by_label in results["composition"].items():
            cells = [
                f"{label} {r['relaxed_robot_steps']}/{r['robot_steps']} "
                f"{r['reach_met']}/{r['reach_total']} {r['closest_approach_m']}"
                for label, r in by_label.items()
            ]
            print(f"  {scenario:20s} " + " | ".join(cells))
        print("REACH template alone: first h >= 0 (s), h at the deadline")
        for label, r in results["template_margins"].items():
            print(f"  {label:36s} {r['first_satisfied_s']} {r['h_at_deadline']}")
        print(
            "dense crossings: reach met, last reach (s), relaxed robot-steps (safety rows), "
            "detour robot-steps, closest approach (m), all-robot control step median/p95 (us), "
            "wall and CPU"
        )
        for scenario, r in results["dense"].items():
            step, cpu = r["all_robot_step"], r["all_robot_step_cpu"]
            print(
                f"  {scenario:46s} {r['reach_met']}/{r['reach_total']} {r['last_reach_s']} "
                f"{r['relaxed_robot_steps']} ({r['safety_relaxed_robot_steps']}) "
                f"{r['detour_robot_steps']} {r['closest_approach_m']} "
                f"{step['median_us']}/{step['p95_us']} {cpu['median_us']}/{cpu['p95_us']}"
            )
    return results


if __name__ == "__main__":
    run()

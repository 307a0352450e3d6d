"""The monitor on real missions: compiled predicates over robot states, against hand-computed
robustness and against rtamt with the predicates written out in rtamt's own expressions."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
import rtamt

from eventstl.spec.ast import (
    Always,
    BinOp,
    Call,
    Conj,
    Dist,
    EventRef,
    Eventually,
    Implies,
    Neg,
    Num,
    Predicate,
    RobotPos,
    StateVar,
)
from eventstl.spec.errors import MissionError
from eventstl.spec.mission import load_mission, parse_mission_text
from eventstl.spec.monitor import (
    ROBUSTNESS_CAP,
    SATISFIED,
    UNDECIDED,
    VIOLATED,
    Trace,
    evaluate,
)

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"
PERIOD_S = 0.1


def grid(duration_s: float) -> np.ndarray:
    return PERIOD_S * np.arange(int(round(duration_s / PERIOD_S)) + 1)


def one_robot(spec: str, events: str = "[]"):
    return parse_mission_text(
        f"name: one\nevents: {events}\nrobots:\n  r1: {{model: create2, start: [0, 0, 0]}}\n"
        f"spec: |\n  {spec}\n"
    )


def line_trace(times: np.ndarray, start, velocity, theta: float = 0.0, events=None) -> Trace:
    xy = np.asarray(start) + times[:, None] * np.asarray(velocity)
    states = np.hstack([xy, np.full((times.size, 1), theta)])
    return Trace(times, states, events or {})


# --- hand-computed on real predicates -----------------------------------------------------


def test_reach_robustness_is_radius_minus_closest_distance_in_the_window():
    mission = one_robot("F[2,6] dist(r1, [3, 0]) < 0.5")
    times = grid(10.0)
    trace = line_trace(times, (0.0, 0.4), (0.25, 0.0))  # x = 0.25 t, 0.4 m off the line
    report = evaluate(mission, trace)
    closest_x = 0.25 * 6.0  # the window ends before the robot passes x = 3
    expected = 0.5 - math.hypot(3.0 - closest_x, 0.4)
    assert report.items["psi1"].robustness == pytest.approx(expected)
    assert report.items["psi1"].verdict == VIOLATED


def test_a_negated_predicate_flips_the_sign_of_h():
    mission = one_robot("F[0,4] !(dist(r1, [0, 0]) < 1)")
    trace = line_trace(grid(8.0), (0.0, 0.0), (0.2, 0.0))  # 0.8 m from the origin at t = 4
    item = evaluate(mission, trace).items["psi1"]
    assert item.robustness == pytest.approx(0.8 - 1.0)
    assert item.verdict == VIOLATED
    keep_out = one_robot("G[0,4] !(dist(r1, [0, 0]) < 1)")
    assert evaluate(keep_out, trace).items["psi1"].robustness == pytest.approx(-1.0)


def test_heading_predicates_read_theta():
    mission = one_robot("G(align -> F[0,3] abs(abs(r1.theta) - pi) < 0.1)", events="[align]")
    times = grid(10.0)
    trace = line_trace(times, (0.0, 0.0), (0.0, 0.0), theta=-3.1, events={"align": times < 5})
    item = evaluate(mission, trace).items["psi1"]
    assert item.robustness == pytest.approx(0.1 - abs(3.1 - math.pi))
    assert item.verdict == SATISFIED and item.complete


def test_a_separation_item_on_two_robots():
    mission = load_mission(EXAMPLES / "paper_physical.yaml")
    times = grid(30.0)
    r1 = np.column_stack([0.05 * times, np.zeros_like(times), np.zeros_like(times)])
    r2 = np.column_stack([2.0 - 0.05 * times, np.zeros_like(times), np.zeros_like(times)])
    trace = Trace(times, np.hstack([r1, r2]), {"alarm": np.zeros(times.size, bool)})
    item = evaluate(mission, trace).items["psi4"]  # G[0,25] dist(r1, r2) > 0.5
    assert item.robustness == pytest.approx(0.0 - 0.5)  # they meet at t = 20 s
    assert item.verdict == VIOLATED
    # The gap closes through 0.5 m at t = 15 s: the first sample after it.
    assert item.first_violation_t == pytest.approx(15.1)


def test_an_alarm_never_raised_is_vacuous_and_the_report_is_plain_json():
    mission = load_mission(EXAMPLES / "paper_single.yaml")
    times = grid(20.0)
    trace = line_trace(times, (0.0, 0.0), (0.0, 0.0), events={"alarm": np.zeros(times.size, bool)})
    report = evaluate(mission, trace)
    item = report.items["psi1"]
    assert item.vacuous and item.satisfied and item.robustness == ROBUSTNESS_CAP
    as_dict = report.to_dict()
    assert as_dict["satisfied"] is True
    assert all(math.isfinite(v["robustness"]) for v in as_dict["items"].values())


def test_a_jittery_trace_is_resampled_and_says_so():
    mission = one_robot("F[0,8] dist(r1, [2, 0]) < 0.3")
    rng = np.random.default_rng(1)
    times = grid(10.0) + rng.uniform(-0.02, 0.02, size=101)
    times[0] = 0.0
    trace = line_trace(times, (0.0, 0.0), (0.25, 0.0))
    report = evaluate(mission, trace)
    assert report.resampled and report.period_s == pytest.approx(0.1, rel=0.05)
    # The goal is reached at t = 8 s exactly; on the resampled grid, within one step of it
    # (0.25 m/s * 0.1 s).
    assert report.items["psi1"].robustness == pytest.approx(0.3, abs=0.025 + 1e-9)
    assert report.items["psi1"].verdict == SATISFIED


def test_a_trace_with_the_wrong_number_of_robots_is_bad_input():
    mission = load_mission(EXAMPLES / "paper_physical.yaml")
    trace = line_trace(grid(5.0), (0.0, 0.0), (0.1, 0.0), events={"alarm": np.zeros(51, bool)})
    with pytest.raises(MissionError, match="1 robots, the mission 2"):
        evaluate(mission, trace)


def test_a_cut_run_of_the_physical_mission_claims_nothing_it_has_not_seen():
    mission = load_mission(EXAMPLES / "paper_physical.yaml")
    times = grid(8.0)  # r1 and r2 stand still; every reach window is still open
    states = np.tile([0.0, 0.0, 0.0, 1.0, -1.0, 1.57], (times.size, 1))
    trace = Trace(times, states, {"alarm": np.zeros(times.size, bool)})
    report = evaluate(mission, trace)
    assert not report.satisfied and report.verdict == UNDECIDED
    assert {name: item.verdict for name, item in report.items.items()} == {
        "psi1": UNDECIDED,
        "psi2": UNDECIDED,
        "psi3": SATISFIED,  # vacuous: the alarm never came
        "psi4": UNDECIDED,
    }
    assert report.items["psi4"].deadline_beyond_end_s == 25.0


# --- against rtamt -------------------------------------------------------------------------


def rtamt_expression(expr, robot_names) -> str:
    """An expression of the spec in rtamt's syntax, robot r's state as x_r, y_r, theta_r."""
    if isinstance(expr, Num):
        return repr(expr.value)
    if isinstance(expr, StateVar):
        return f"{expr.field}_{expr.robot}"
    if isinstance(expr, Dist):
        ends = [
            (f"x_{end.robot}", f"y_{end.robot}")
            if isinstance(end, RobotPos)
            else (repr(end.x), repr(end.y))
            for end in (expr.a, expr.b)
        ]
        dx, dy = (f"({ends[0][k]} - {ends[1][k]})" for k in (0, 1))
        return f"sqrt(pow({dx}, 2) + pow({dy}, 2))"
    if isinstance(expr, Call) and expr.fn in ("abs", "sqrt"):
        return f"{expr.fn}({rtamt_expression(expr.args[0], robot_names)})"
    if isinstance(expr, BinOp) and expr.op in "+-*/":
        left = rtamt_expression(expr.left, robot_names)
        right = rtamt_expression(expr.right, robot_names)
        return f"({left} {expr.op} {right})"
    if isinstance(expr, Neg):
        return f"(0 - {rtamt_expression(expr.operand, robot_names)})"
    raise TypeError(f"no rtamt form for {expr!r}")


def rtamt_predicate(pred: Predicate, robot_names) -> str:
    lhs = rtamt_expression(pred.lhs, robot_names)
    rhs = rtamt_expression(pred.rhs, robot_names)
    text = f"({lhs} {pred.op} {rhs})"
    return f"not{text}" if pred.negated else text


def rtamt_formula(node, robot_names) -> str:
    if isinstance(node, Conj):
        return " and ".join(rtamt_predicate(pred, robot_names) for pred in node.preds)
    if isinstance(node, Eventually):
        return f"eventually[{node.a:g}:{node.b:g}]({rtamt_formula(node.phi, robot_names)})"
    if isinstance(node, Always):
        return f"always[{node.a:g}:{node.b:g}]({rtamt_formula(node.phi, robot_names)})"
    if isinstance(node, Implies) and isinstance(node.cond, EventRef):
        body = rtamt_formula(node.body, robot_names)
        return f"always(({node.cond.name} >= 0) -> ({body}))"
    raise TypeError(f"no rtamt form for {node!r}")


def rtamt_robustness(mission, item, trace: Trace) -> float:
    spec = rtamt.StlDiscreteTimeSpecification()
    dataset = {"time": trace.times_s.tolist()}
    for index, robot in enumerate(mission.robot_names):
        for offset, field in enumerate(("x", "y", "theta")):
            spec.declare_var(f"{field}_{robot}", "float")
            dataset[f"{field}_{robot}"] = trace.states[:, 3 * index + offset].tolist()
    for name, held in trace.events.items():
        spec.declare_var(name, "float")
        dataset[name] = np.where(held, ROBUSTNESS_CAP, -ROBUSTNESS_CAP).tolist()
    spec.set_sampling_period(100, "ms", 0.1)
    spec.spec = rtamt_formula(item.formula, mission.robot_names)
    spec.parse()
    value = float(spec.evaluate(dataset)[0][1])
    return float(np.clip(value, -ROBUSTNESS_CAP, ROBUSTNESS_CAP))


def wandering_trace(mission, rng: np.random.Generator, duration_s: float) -> Trace:
    """Each robot visits random waypoints near the spec's goals; headings turn through +-pi;
    each event is on for one random stretch (or never)."""
    times = grid(duration_s)
    columns = []
    for _ in mission.robots:
        stops = np.sort(rng.uniform(0, duration_s, size=5))
        points = rng.uniform([-2.5, -1.5], [6.5, 3.0], size=(5, 2))
        xs = np.interp(times, stops, points[:, 0])
        ys = np.interp(times, stops, points[:, 1])
        headings = np.angle(np.exp(1j * (rng.uniform(-3, 3) + rng.uniform(-0.5, 0.5) * times)))
        columns.append(np.column_stack([xs, ys, headings]))
    events = {}
    for name in mission.events:
        held = np.zeros(times.size, dtype=bool)
        if rng.random() < 0.8:
            start = int(rng.integers(0, times.size))
            held[start : start + int(rng.integers(1, 150))] = True
        events[name] = held
    return Trace(times, np.hstack(columns), events)


@pytest.mark.parametrize(("example", "runs"), [("paper_physical", 20), ("paper_multi", 6)])
def test_every_example_item_agrees_with_rtamt_on_wandering_robots(example, runs):
    mission = load_mission(EXAMPLES / f"{example}.yaml")
    rng = np.random.default_rng(11)
    verdicts = {SATISFIED: 0, VIOLATED: 0, UNDECIDED: 0}
    for _ in range(runs):
        trace = wandering_trace(mission, rng, duration_s=40.0)
        report = evaluate(mission, trace)
        for item in mission.spec.items:
            verdict = report.items[item.name]
            expected = rtamt_robustness(mission, item, trace)
            assert verdict.robustness == pytest.approx(expected, abs=1e-9), item.name
            if verdict.verdict != UNDECIDED:
                assert (expected >= 0) == (verdict.verdict == SATISFIED), item.name
            verdicts[verdict.verdict] += 1
    assert verdicts[SATISFIED] > 0 and verdicts[VIOLATED] > 0, verdicts


@pytest.mark.parametrize(
    ("example", "schedule"),
    [("paper_physical", None), ("paper_physical", ()), ("paper_multi", None)],
    ids=["physical-alarm-17", "physical-no-alarm", "multi"],
)
def test_recorded_simulator_runs_agree_with_rtamt(tmp_path, example, schedule):
    from eventstl.base_station.core import compile_mission
    from eventstl.base_station.recorder import read_run
    from eventstl.sim.fast import run_fast

    mission = load_mission(EXAMPLES / f"{example}.yaml")
    outputs = run_fast(compile_mission(mission, cache_dir=str(tmp_path)), tmp_path, schedule)
    run = read_run(outputs.mcap_path)
    trace = run.trace()
    report = evaluate(run.mission, trace)
    for item in run.mission.spec.items:
        expected = rtamt_robustness(run.mission, item, trace)
        assert report.items[item.name].robustness == pytest.approx(expected, abs=1e-9), item.name
        assert outputs.report["items"][item.name]["robustness"] == pytest.approx(expected, abs=1e-9)

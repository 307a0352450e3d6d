"""plot_run draws a readable PNG for one robot, four robots, with and without events."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from eventstl.activation import Activation
from eventstl.feedback import FeedbackKind
from eventstl.sim.plot import VERDICT_COLOURS, plot_run, run_figure
from eventstl.spec.mission import load_mission, parse_mission_text
from eventstl.spec.monitor import VIOLATED, Trace, evaluate
from eventstl.wire.messages import feedback_payload, plan_payload

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"
PERIOD_S = 0.1


def straight_lines(starts, goals, duration_s: float, arrive_s: float) -> tuple:
    """Every robot drives from its start to its goal by `arrive_s`, then waits."""
    times = PERIOD_S * np.arange(int(round(duration_s / PERIOD_S)) + 1)
    progress = np.clip(times / arrive_s, 0.0, 1.0)[:, None]
    columns = []
    for start, goal in zip(starts, goals, strict=True):
        xy = np.asarray(start[:2]) + progress * (np.asarray(goal) - np.asarray(start[:2]))
        heading = np.full((times.size, 1), start[2])
        columns.append(np.hstack([xy, heading]))
    return times, np.hstack(columns)


def read_png(path: Path) -> np.ndarray:
    with Image.open(path) as image:
        assert image.format == "PNG"
        return np.asarray(image.convert("RGB"))


def pixels_of(image: np.ndarray, colour: str) -> int:
    rgb = [int(colour[i : i + 2], 16) for i in (1, 3, 5)]
    return int(np.all(image == rgb, axis=2).sum())


def test_one_robot_answering_the_alarm(tmp_path):
    mission = load_mission(EXAMPLES / "paper_single.yaml")
    times, states = straight_lines([(0.0, 0.0, 0.0)], [(5.0, 4.5)], 30.0, arrive_s=12.0)
    events = {"alarm": times >= 5.0}
    out = tmp_path / "single.png"
    plot_run(mission, Trace(times, states, events), out)
    image = read_png(out)
    assert image.shape[0] >= 800 and image.shape[1] >= 1200
    assert image.std() > 20  # not a blank canvas
    # Satisfied: nothing is drawn in the violation red.
    assert pixels_of(image, VERDICT_COLOURS[VIOLATED]) == 0


def test_a_violation_shows_in_red(tmp_path):
    mission = load_mission(EXAMPLES / "paper_single.yaml")
    times, states = straight_lines([(0.0, 0.0, 0.0)], [(1.0, 1.0)], 30.0, arrive_s=12.0)
    out = tmp_path / "missed.png"
    plot_run(mission, Trace(times, states, {"alarm": times >= 5.0}), out)
    assert pixels_of(read_png(out), VERDICT_COLOURS[VIOLATED]) > 500


def test_a_report_given_is_drawn_instead_of_evaluating_again(tmp_path):
    mission = load_mission(EXAMPLES / "paper_single.yaml")
    traces = {}
    for name, goal in (("reached", (5.0, 4.5)), ("missed", (1.0, 1.0))):
        times, states = straight_lines([(0.0, 0.0, 0.0)], [goal], 30.0, arrive_s=12.0)
        traces[name] = Trace(times, states, {"alarm": times >= 5.0})
    missed_report = evaluate(mission, traces["missed"])
    assert missed_report.verdict == VIOLATED
    out = tmp_path / "given.png"
    plot_run(mission, traces["reached"], out, report=missed_report)
    # The verdicts drawn are the report's (violated), not the satisfied trace's own.
    assert pixels_of(read_png(out), VERDICT_COLOURS[VIOLATED]) > 500


def test_four_robots_with_plans_feedback_and_chosen_snapshots(tmp_path):
    mission = load_mission(EXAMPLES / "paper_multi.yaml")
    starts = [robot.start for robot in mission.robots]
    times, states = straight_lines(starts, [(3, 1), (3, 2.2), (3, 0), (3.2, 2)], 30.0, 8.0)
    events = {"approach": times >= 12.0, "align": times >= 14.0}
    plans = [  # as logged: the plan payloads (b = inf: no deadline)
        plan_payload(0.0, 1, (0,), (0,), [
            Activation("reach1", "reach1", "r1", 0.0, 0.0, 10.0, -1.0),
            Activation("apart", "apart", "r1", 0.0, 0.0, 30.0, 1.0)]),
        plan_payload(12.0, 2, (1,), (1,), [
            Activation("approach1", "approach1", "r1", 12.0, 0.0, math.inf, -1.0)]),
    ]
    feedback = [feedback_payload(12.5, FeedbackKind.QP_INFEASIBLE, ["approach1"], "far")]
    out = tmp_path / "multi.png"
    plot_run(
        mission,
        Trace(times, states, events),
        out,
        plans=plans,
        feedback=feedback,
        snapshot_times=[0.0, 8.0, 29.0],
    )
    image = read_png(out)
    assert image.shape[0] >= 800 and image.shape[1] >= 1200
    # The approach and align goals are never reached: those items are violated.
    assert pixels_of(image, VERDICT_COLOURS[VIOLATED]) > 500


@pytest.mark.parametrize("robots", [1, 4])
def test_a_mission_without_events(tmp_path, robots):
    lines = "".join(
        f"  r{index}: {{model: create2, start: [0, {index}, 0]}}\n" for index in range(robots)
    )
    reach = "".join(f"  F[0,10] dist(r{index}, [2, {index}]) < 0.3\n" for index in range(robots))
    mission = parse_mission_text(f"name: calm\nrobots:\n{lines}spec: |\n{reach}")
    starts = [robot.start for robot in mission.robots]
    goals = [(2.0, float(index)) for index in range(robots)]
    times, states = straight_lines(starts, goals, 12.0, arrive_s=6.0)
    out = tmp_path / f"calm{robots}.png"
    plot_run(mission, Trace(times, states, {}), out)
    image = read_png(out)
    assert image.shape[0] >= 800 and image.std() > 20
    assert pixels_of(image, VERDICT_COLOURS[VIOLATED]) == 0


SHAPES_MISSION = """\
name: shapes
robots:
  r1: {model: holonomic, start: [0, 0, 0], max_speed: [0.6, 0.6, 0.5]}
  r3: {model: holonomic, start: [0, 0.6, 0], max_speed: [0.6, 0.6, 0.5]}
spec: |
  either: F[0,10] dist(r1, [1.5, 0]) < 0.3 | F[0,10] dist(r1, [-1.5, 0]) < 0.3
  up: F[0,10] r3.y > 2
sim: {duration: 12, rate_hz: 10}
"""


def svg_text(path: Path) -> str:
    return path.read_text().replace("&gt;", ">")


def test_half_planes_are_drawn_and_the_halves_of_an_or_are_told_apart(tmp_path):
    import matplotlib

    mission = parse_mission_text(SHAPES_MISSION, "shapes.yaml")
    times, states = straight_lines([(0.0, 0.0, 0.0), (0.0, 0.6, 0.0)], [(1.5, 0.0), (0.0, 2.5)],
                                   12.0, arrive_s=8.0)
    out = tmp_path / "shapes.svg"
    with matplotlib.rc_context({"svg.fonttype": "none"}):  # labels as text, to read them
        plot_run(mission, Trace(times, states, {}), out)
    text = svg_text(out)
    # Each half of `either` is labelled with its own disk, on the map and in the legend.
    for label in ("either [1.5, 0]", "either [-1.5, 0]", "r1 to either [1.5, 0]",
                  "r1 to either [-1.5, 0]"):
        assert label in text, label
    assert "r1 to either<" not in text
    # The half-plane goal: its boundary labelled on the map, r3's distance to it plotted.
    assert "up (r3: y > 2)" in text and "r3 to up" in text
    png = tmp_path / "shapes.png"
    plot_run(mission, Trace(times, states, {}), png)
    assert pixels_of(read_png(png), VERDICT_COLOURS[VIOLATED]) == 0  # both items met


BATTERY_TITLE = "battery charge of each robot"


def _panel_titles(figure) -> list[str]:
    return [axes.get_title() for axes in figure.get_axes()]


def _battery_lines(figure) -> dict[str, list[float]]:
    """The battery panel's lines: label -> y data (%)."""
    panel = next(axes for axes in figure.get_axes() if axes.get_title() == BATTERY_TITLE)
    return {line.get_label(): list(line.get_ydata()) for line in panel.get_lines()}


def test_a_battery_the_spec_reads_gets_a_panel_with_its_threshold():
    mission = load_mission(EXAMPLES / "battery_home.yaml")
    times, states = straight_lines([(0.0, 0.0, 0.0)], [(2.0, 0.0)], 60.0, arrive_s=10.0)
    charge = np.linspace(0.21, 0.19, times.size)
    charge[:20] = np.nan  # no charge reported in the first 2 s
    trace = Trace(times, states, {}, battery={"r1": charge})
    lines = _battery_lines(run_figure(mission, trace))
    assert lines["r1.battery < 0.2"] == [20.0, 20.0]  # the threshold of the `home` condition
    assert np.allclose(lines["r1"], 100.0 * charge, equal_nan=True)


def test_charges_only_in_the_log_get_no_panel_a_simulated_battery_does():
    mission = load_mission(EXAMPLES / "paper_single.yaml")
    times, states = straight_lines([(0.0, 0.0, 0.0)], [(5.0, 4.5)], 30.0, arrive_s=12.0)
    events = {"alarm": times >= 5.0}
    logged = Trace(times, states, events, battery={"r1": np.full(times.size, 0.8)})
    assert BATTERY_TITLE not in _panel_titles(run_figure(mission, logged))
    simulated = dataclasses.replace(
        mission, sim=dataclasses.replace(mission.sim, battery=(("r1", 0.8),)))
    assert list(_battery_lines(run_figure(simulated, logged))) == ["r1"]  # no threshold

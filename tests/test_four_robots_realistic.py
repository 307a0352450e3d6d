"""The paper's four-robot example on Create 2s in the `realistic` world (issue 11).

r4 parks on the goal disk r2 must reach later; with the Create 2's lead-inflated separations
and the pose-error margins r2 could not get in until parked robots gave way (0 of 20 seeds)."""

from __future__ import annotations

from eventstl.base_station.core import compile_mission
from eventstl.bench.bench_control import _multi_as_create2
from eventstl.feedback import FeedbackKind
from eventstl.sim.fast import run_fast
from eventstl.sim.profiles import resolve_profile
from eventstl.spec.mission import parse_mission_text


def test_r2_reaches_the_goal_r4_parked_on_and_every_item_holds_on_the_truth(tmp_path) -> None:
    compiled = compile_mission(parse_mission_text(_multi_as_create2()))
    report = run_fast(compiled, tmp_path, world=resolve_profile("realistic", 7),
                      plot=False).report
    assert report["judged_on"] == "truth"
    items = report["items"]
    assert items["reach2"]["satisfied"] and items["reach2"]["robustness"] > 0.05
    assert items["apart"]["robustness"] > 0.0
    assert report["satisfied"], {name: item["robustness"] for name, item in items.items()}
    assert report["relaxed_safety_robot_steps"] == 0
    kinds = {record["kind"] for record in report["feedback"]}
    assert not kinds & {FeedbackKind.DEADLOCK.value, FeedbackKind.DEADLINE_MISSED.value}

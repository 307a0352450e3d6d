"""Team missions: `separated(...)` is planned, driven and judged exactly as the pairs it stands
for, and flat chains of any length get through the parser, the abstraction, Spot and the
monitor without meeting a recursion or nesting limit."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from eventstl.base_station.recorder import read_run
from eventstl.cli import main
from eventstl.spec.abstraction import HOLD, abstract
from eventstl.spec.mission import parse_mission_text
from eventstl.spec.monitor import Trace, evaluate


def team_mission(count: int, separation: str, goals: bool = False) -> str:
    """`count` holonomic robots on a line 1 m apart; `separation` is the item's formula."""
    robots = "".join(
        f"  r{k}: {{model: holonomic, start: [{k - 1}, 0, 0], max_speed: [0.5, 0.5, 1]}}\n"
        for k in range(1, count + 1)
    )
    reach = "".join(
        f"  goal{k}: F[0,20] dist(r{k}, [{k - 1}, 1]) < 0.3\n" for k in range(1, count + 1)
    )
    return (
        f"name: team{count}\nrobots:\n{robots}spec: |\n{reach if goals else ''}"
        f"  apart: {separation}\nsim: {{duration: 20, rate_hz: 10}}\n"
    )


def written_out(count: int, distance: str) -> str:
    pairs = [
        f"dist(r{first}, r{second}) > {distance}"
        for first in range(1, count + 1)
        for second in range(first + 1, count + 1)
    ]
    return "G[0,20] (" + " & ".join(pairs) + ")"


def wandering(count: int, seed: int) -> Trace:
    """Robots drifting around their starts, close enough for some pairs to touch."""
    rng = np.random.default_rng(seed)
    times = np.arange(201) / 10.0
    starts = np.array([[k, 0.0, 0.0] for k in range(count)]).ravel()
    steps = rng.normal(0.0, 0.05, size=(times.size, 3 * count))
    return Trace(times_s=times, states=starts + np.cumsum(steps, axis=0), events={})


# --- a thousand terms -----------------------------------------------------------------------


def test_a_thousand_pairs_written_out_abstract_like_the_shorthand():
    count = 46  # 1035 pairs
    written = parse_mission_text(team_mission(count, written_out(count, "0.3")))
    short = parse_mission_text(team_mission(count, "G[0,20] separated(0.3)"))
    written_abstraction, short_abstraction = abstract(written), abstract(short)
    assert len(written_abstraction.propositions) == 1035
    assert short_abstraction.spec_hash == written_abstraction.spec_hash
    assert short_abstraction.ltl == written_abstraction.ltl
    first, last = short_abstraction.propositions[0], short_abstraction.propositions[-1]
    assert (first.name, first.kind, first.robots) == ("apart_1", HOLD, ("r1", "r2"))
    assert short_abstraction.predicate_text(first) == "dist(r1, r2) > 0.3"
    assert (last.name, last.robots) == ("apart_1035", ("r45", "r46"))
    trace = wandering(count, seed=3)
    assert evaluate(short, trace).to_dict() == evaluate(written, trace).to_dict()


def test_a_thousand_temporal_items_joined_by_and_abstract_and_are_judged():
    # r1 starts inside each of the first 999 disks; the last one is 50 m away
    reaches = [f"F[0,{k % 20 + 1}] dist(r1, [{k}, 0]) < {k + 0.5}" for k in range(999)]
    reaches.append("F[0,1] dist(r1, [50, 0]) < 1")
    mission = parse_mission_text(team_mission(2, " & ".join(reaches)))
    abstraction = abstract(mission)
    assert [prop.name for prop in abstraction.propositions[:2]] == ["apart_1", "apart_2"]
    assert abstraction.predicate_text(abstraction.propositions[-1]) == "dist(r1, [50, 0]) < 1"
    assert abstraction.ltl.count("F ") == 1000
    both = evaluate(mission, wandering(2, seed=1)).items["apart"]
    assert both.verdict == "violated" and both.robustness == pytest.approx(-49.0, abs=0.5)
    either = parse_mission_text(team_mission(2, " | ".join(reaches)))
    assert evaluate(either, wandering(2, seed=1)).items["apart"].satisfied


def test_check_accepts_the_32_robot_separation_written_out(tmp_path, capsys, monkeypatch):
    monkeypatch.setenv("EVENTSTL_CACHE_DIR", str(tmp_path / "cache"))
    mission = tmp_path / "team32.yaml"
    mission.write_text(team_mission(32, written_out(32, "0.3")))
    assert main(["check", str(mission), "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert len(summary["propositions"]) == 496
    assert summary["automaton"]["states"] == 1


def test_a_bad_separated_is_a_file_line_col_error_with_exit_code_2(tmp_path, capsys):
    mission = tmp_path / "bad.yaml"
    mission.write_text(team_mission(3, "G[0,20] separated(r1, r4, 0.3)"))
    assert main(["check", str(mission)]) == 2
    assert f"{mission}:7:32: error: unknown robot or group 'r4'" in capsys.readouterr().err


# --- the same run, written either way ---------------------------------------------------

CROSSING = """\
name: crossing
robots:
  r1: {model: holonomic, start: [0, 0, 0], max_speed: [0.5, 0.5, 1]}
  r2: {model: holonomic, start: [2, 0, 0], max_speed: [0.5, 0.5, 1]}
  r3: {model: holonomic, start: [2, 2, 0], max_speed: [0.5, 0.5, 1]}
  r4: {model: holonomic, start: [0, 2, 0], max_speed: [0.5, 0.5, 1]}
groups:
  diagonal: [r1, r3]
spec: |
  goal1: F[0,14] dist(r1, [2, 2]) < 0.3
  goal2: F[0,14] dist(r2, [0, 2]) < 0.3
  goal3: F[0,14] dist(r3, [0, 0]) < 0.3
  goal4: F[0,14] dist(r4, [2, 0]) < 0.3
  apart: APART
sim: {duration: 16, rate_hz: 10}
"""
CROSSING_PAIRS = (
    "G[0,16] (dist(r1, r2) > 0.4 & dist(r1, r3) > 0.4 & dist(r1, r4) > 0.4 & "
    "dist(r2, r3) > 0.4 & dist(r2, r4) > 0.4 & dist(r3, r4) > 0.4)"
)


def sim(tmp_path: Path, name: str, apart: str) -> tuple[dict, Path]:
    mission = tmp_path / f"{name}.yaml"
    mission.write_text(CROSSING.replace("APART", apart))
    out = tmp_path / name
    main(["sim", str(mission), "--fast", "--out", str(out)])
    return json.loads((out / "report.json").read_text()), out / "run.mcap"


def test_the_shorthand_is_planned_driven_and_judged_like_the_pairs(tmp_path, capsys):
    short_report, short_log = sim(tmp_path, "short", "G[0,16] separated(0.4)")
    written_report, written_log = sim(tmp_path, "written", CROSSING_PAIRS)
    assert short_report["satisfied"], short_report["items"]
    # the robots cross in the middle: the separation item is met, but not by a mile
    assert 0.0 < short_report["items"]["apart"]["robustness"] < 0.5
    assert short_report["items"] == written_report["items"]
    short_run, written_run = read_run(short_log), read_run(written_log)
    assert np.array_equal(short_run.trace().states, written_run.trace().states)
    assert [plan.active for plan in short_run.plans] == [
        plan.active for plan in written_run.plans
    ]
    # verify judges each log the same under either spelling of the mission
    for log in (short_log, written_log):
        for spelling in ("short", "written"):
            capsys.readouterr()
            code = main(["verify", str(log), "--mission", str(tmp_path / f"{spelling}.yaml"),
                         "--json"])
            assert code == 0
            verified = json.loads(capsys.readouterr().out)["items"]
            assert verified["apart"] == short_report["items"]["apart"]


@pytest.mark.parametrize(
    ("short", "written"),
    [
        ("G[0,16] separated(0.9)", CROSSING_PAIRS.replace("0.4", "0.9")),
        ("G[2,16] separated(diagonal, r2, 0.8)",
         "G[2,16] (dist(r1, r3) > 0.8 & dist(r1, r2) > 0.8 & dist(r3, r2) > 0.8)"),
    ],
)
def test_a_violated_separation_is_judged_like_the_pairs_on_a_recorded_run(
    tmp_path, short, written
):
    _, log = sim(tmp_path, "run", "G[0,16] separated(0.4)")
    trace = read_run(log).trace()
    missions = [
        parse_mission_text(CROSSING.replace("APART", apart)) for apart in (short, written)
    ]
    short_verdict, written_verdict = (evaluate(m, trace).items["apart"] for m in missions)
    assert short_verdict.verdict == "violated"
    assert short_verdict == written_verdict

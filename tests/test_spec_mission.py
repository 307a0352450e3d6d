"""Mission files: the paper's examples load, defaults apply, and every bad file is a
MissionError at the exact line and column."""

from __future__ import annotations

import math
from pathlib import Path

import pytest

from eventstl.spec.ast import (
    Always,
    Eventually,
    Implies,
    Pos,
    RobotSpec,
    ScheduledEvent,
    SimSettings,
)
from eventstl.spec.errors import MissionError
from eventstl.spec.mission import load_mission, parse_mission_text

EXAMPLES = Path(__file__).resolve().parent.parent / "examples"

HEADER = """\
name: test
events: [alarm, door]
robots:
  r1: {model: create2, start: [0, 0, 0]}
  r2: {model: holonomic, start: [1, 2, 0.5], max_speed: [0.5, 0.4, 1]}
"""
SPEC = "spec: |\n  F[0,1] r1.x < 1\n"


def error(text: str) -> tuple[int | None, int | None, str]:
    with pytest.raises(MissionError) as caught:
        parse_mission_text(text, "m.yaml")
    assert caught.value.path == "m.yaml"
    return caught.value.line, caught.value.col, caught.value.message


# --- the paper's examples -------------------------------------------------------------------


def test_paper_physical_is_the_design_mission():
    mission = load_mission(EXAMPLES / "paper_physical.yaml")
    assert mission.name == "paper-physical"
    assert mission.events == ("alarm",)
    assert mission.robots == (
        RobotSpec("r1", "create2", (0.0, 0.0, 0.0), None),
        RobotSpec("r2", "create2", (1.0, -1.0, 1.57), None),
    )
    assert [item.name for item in mission.spec.items] == ["psi1", "psi2", "psi3", "psi4"]
    psi1, psi2, psi3, psi4 = (item.formula for item in mission.spec.items)
    assert isinstance(psi1, Eventually) and (psi1.a, psi1.b) == (0.0, 15.0)
    assert isinstance(psi2, Eventually) and (psi2.a, psi2.b) == (1.0, 16.0)
    assert isinstance(psi3, Implies) and (psi3.body.a, psi3.body.b) == (0.0, 10.0)
    assert isinstance(psi4, Always) and (psi4.a, psi4.b) == (0.0, 25.0)
    assert mission.sim == SimSettings(40.0, 10.0, (ScheduledEvent(17.0, (("alarm", True),)),))
    # the spec block starts on line 10 of the file, indented by two spaces
    assert mission.spec.items[0].pos == Pos(10, 3)
    assert psi1.phi.preds[0].pos == Pos(10, 17)
    assert mission.source_path.endswith("paper_physical.yaml")


def test_paper_multi_has_the_papers_robots_and_events():
    mission = load_mission(str(EXAMPLES / "paper_multi.yaml"))
    assert mission.robot_names == ("r1", "r2", "r3", "r4")
    starts = [value for robot in mission.robots for value in robot.start]
    assert starts == [0, 0, 0, 0, 1, 0, 0, 2, 0, 0, 2.75, 0]
    bounds = [value for robot in mission.robots for value in robot.max_speed]
    assert bounds == [0.7, 0.7, 0.5, 0.9, 0.9, 0.5, 0.65, 0.65, 0.5, 0.8, 0.8, 0.5]
    assert mission.events == ("approach", "align")
    names = [item.name for item in mission.spec.items]
    assert names == [
        "reach1",
        "reach2",
        "reach3",
        "reach4",
        "apart",
        "approach1",
        "approach3",
        "align2",
        "align4",
    ]
    assert len(mission.spec.item("apart").formula.phi.preds) == 6
    assert mission.sim.events == (
        ScheduledEvent(12.0, (("approach", True),)),
        ScheduledEvent(14.0, (("align", True),)),
    )


def test_paper_single_reacts_to_the_alarm():
    mission = load_mission(EXAMPLES / "paper_single.yaml")
    (robot,) = mission.robots
    assert robot.model == "holonomic" and robot.max_speed == (1.0, 1.0, 0.5)
    (item,) = mission.spec.items
    assert item.name == "psi1"
    assert isinstance(item.formula, Implies)
    assert mission.sim.events == (ScheduledEvent(5.0, (("alarm", True),)),)


@pytest.mark.parametrize("name", ["paper_single", "paper_multi", "paper_physical"])
def test_reparsing_the_source_text_gives_the_same_mission(name: str):
    mission = load_mission(EXAMPLES / f"{name}.yaml")
    again = parse_mission_text(mission.source_text, mission.source_path)
    assert again == mission


# --- defaults and accepted forms ---------------------------------------------------------


def test_sim_and_events_are_optional_with_documented_defaults():
    mission = parse_mission_text(
        "name: bare\nrobots:\n  r1: {model: create2, start: [0, 0, 0]}\nspec: |\n"
        "  F[0,1] r1.x < 1\n"
    )
    assert mission.events == ()
    assert mission.sim == SimSettings(30.0, 10.0, ())
    assert mission.source_path == "<string>"
    partial = parse_mission_text(HEADER + SPEC + "sim: {rate_hz: 20}\n")
    assert partial.sim == SimSettings(30.0, 20.0, ())


def test_spec_block_positions_follow_the_yaml_block():
    text = HEADER + "spec: |4\n\n      # comment\n      G(alarm -> F[0,1] r9.x < 1)\n"
    # explicit indentation 4: the spec text keeps the two extra spaces
    assert error(text) == (9, 25, "unknown robot 'r9' (robots: r1, r2)")
    assert error(HEADER + "spec: |-\n   F[0,1] r9.x < 1\n")[:2] == (7, 11)


def test_one_line_specs_map_their_columns():
    assert error(HEADER + "spec: F[0,1] r9.x < 1\n")[:2] == (6, 14)
    assert error(HEADER + "spec: 'F[0,1] r9.x < 1'\n")[:2] == (6, 15)
    assert error(HEADER + 'spec:   "F[0,1] r9.x < 1"\n')[:2] == (6, 17)


def test_windows_line_endings():
    text = (HEADER + "spec: |\n  F[0,1] r1.x < 1\n  F[0,1] r9.x < 1\n").replace("\n", "\r\n")
    assert error(text)[:2] == (8, 10)
    good = parse_mission_text((HEADER + SPEC).replace("\n", "\r\n"))
    assert good.spec.items[0].pos == Pos(7, 3)


def test_several_sim_events_and_values():
    mission = parse_mission_text(
        HEADER
        + SPEC
        + "sim:\n  duration: 12.5\n  events:\n"
        + "    - {t: 0, alarm: true, door: false}\n    - {t: 5, alarm: false}\n"
        + "    - {t: 5, door: yes}\n"
    )
    assert mission.sim.duration_s == 12.5
    assert mission.sim.events == (
        ScheduledEvent(0.0, (("alarm", True), ("door", False))),
        ScheduledEvent(5.0, (("alarm", False),)),
        ScheduledEvent(5.0, (("door", True),)),
    )


def test_robot_order_is_file_order():
    mission = parse_mission_text(
        "name: order\nrobots:\n  zed: {model: create2, start: [0, 0, 0]}\n"
        "  alpha: {model: create2, start: [1, 0, 0]}\nspec: |\n  G dist(zed, alpha) > 0.5\n"
    )
    assert mission.robot_names == ("zed", "alpha")
    assert mission.robot_index("alpha") == 1
    assert mission.robot("zed").start == (0.0, 0.0, 0.0)
    assert mission.spec.items[0].formula.b == math.inf


def test_groups_name_robots_for_separated():
    mission = parse_mission_text(
        HEADER
        + "  r3: {model: create2, start: [3, 0, 0]}\n"
        + "groups:\n  front: [r3, r1]\n  all: [r1, r2, r3]\n"
        + "spec: |\n  G[0,9] separated(front, 0.4)\n  G[0,9] separated(all, 0.2)\n"
    )
    front, every = (item.formula.phi.preds for item in mission.spec.items)
    assert [pred.text for pred in front] == ["dist(r3, r1) > 0.4"]
    assert [pred.text for pred in every] == [
        "dist(r1, r2) > 0.2",
        "dist(r1, r3) > 0.2",
        "dist(r2, r3) > 0.2",
    ]
    assert every[0].pos == Pos(12, 10)
    # robots re-parse the source text: the groups travel with it
    assert parse_mission_text(mission.source_text).spec == mission.spec


GROUP_ERRORS = [
    ("groups: [r1, r2]\n", 6, 9, "groups must be a mapping, got a list"),
    ("groups:\n  r1: [r2]\n", 7, 3, "group name 'r1' is also a robot id"),
    ("groups:\n  alarm: [r2]\n", 7, 3, "group name 'alarm' is also an event name"),
    ("groups:\n  dist: [r2]\n", 7, 3, "group name 'dist' is a reserved word"),
    ("groups:\n  separated: [r2]\n", 7, 3, "group name 'separated' is a reserved word"),
    ("groups:\n  two words: [r2]\n", 7, 3, "group name 'two words' is not a name"),
    ("groups:\n  team: r1\n", 7, 9, "group team must be a list of robot ids, as in team: [r1"),
    ("groups:\n  team: []\n", 7, 9, "group team lists no robots"),
    ("groups:\n  team: [r1, r9]\n", 7, 14, "unknown robot 'r9' in group team (robots: r1, r2)"),
    ("groups:\n  team: [r1, r1]\n", 7, 14, "robot r1 is listed twice in group team"),
    ("groups:\n  team: [r1, [r2]]\n", 7, 14, "a robot of group team must be a name"),
    ("groups:\n  team: [r1, r2]\n  team: [r2]\n", 8, 3, "duplicate key 'team' in groups"),
]


@pytest.mark.parametrize(("groups", "line", "col", "message"), GROUP_ERRORS)
def test_bad_groups_are_errors_at_the_exact_position(groups: str, line: int, col: int, message):
    found_line, found_col, found_message = error(HEADER + groups + SPEC)
    assert message in found_message
    assert (found_line, found_col) == (line, col)


def test_separated_names_an_unknown_group_at_its_position():
    text = HEADER + "groups: {team: [r1, r2]}\nspec: |\n  G[0,9] separated(teem, 0.3)\n"
    assert error(text) == (
        8,
        20,
        "unknown robot or group 'teem' (robots: r1, r2; groups: team)",
    )


# --- errors -------------------------------------------------------------------------------

ERRORS = [
    # (file text, line, col, part of the message)
    ("", 1, 1, "the mission file is empty"),
    ("- a\n- b\n", 1, 1, "the mission file must be a mapping, got a list"),
    ("name: [a\n", 2, 1, "invalid YAML"),
    ("name: a\n  bad: 1\n", 2, 6, "invalid YAML: mapping values are not allowed here"),
    ("name: a\x00\n", 1, 8, "character U+0000 is not allowed"),
    ("name: a\n---\nname: b\n", 2, 1, "expected a single document"),
    (HEADER + SPEC + "colour: red\n", 8, 1, "unknown key 'colour' in the mission file"),
    (
        HEADER + SPEC + "name: again\n",
        8,
        1,
        "duplicate key 'name' in the mission file (first at line 1)",
    ),
    ("name: a\nrobots: {r1: {model: create2, start: [0, 0, 0]}}\n", 1, 1, "missing 'spec'"),
    ("robots: {r1: {model: create2, start: [0, 0, 0]}}\nspec: x\n", 1, 1, "missing 'name'"),
    ("name: 42\nrobots: {}\nspec: x\n", 1, 7, "name must be text, got '42'; quote it"),
    ("name: a\nrobots: {}\nspec: x\n", 2, 9, "robots must list at least one robot"),
    ("name: a\nrobots: [r1]\nspec: x\n", 2, 9, "robots must be a mapping, got a list"),
    ("name: a\nevents: alarm\n", 2, 9, "events must be a list of names"),
    ("name: a\nevents: [alarm, alarm]\n", 2, 17, "event 'alarm' is listed twice"),
    ("name: a\nevents: [t]\n", 2, 10, "event name 't' is taken"),
    ("name: a\nevents: [2go]\n", 2, 10, "event '2go' is not a name"),
    ("name: a\nevents: [G]\n", 2, 10, "event 'G' is a reserved word of the spec language"),
    ("name: a\nevents: [[x]]\n", 2, 10, "event must be a name, got a list"),
    (
        "name: a\nevents: [r1]\nrobots:\n  r1: {model: create2, start: [0, 0, 0]}\n",
        4,
        3,
        "robot id 'r1' is also an event name",
    ),
    (
        "name: a\nrobots:\n  r-1: {model: create2, start: [0, 0, 0]}\n",
        3,
        3,
        "robot id 'r-1' is not a name",
    ),
    ("name: a\nrobots:\n  sqrt: {model: create2, start: [0, 0, 0]}\n", 3, 3, "reserved word"),
    (
        "name: a\nrobots:\n  r1: {model: create3, start: [0, 0, 0]}\n",
        3,
        15,
        "unknown model 'create3' (models: create2, holonomic)",
    ),
    ("name: a\nrobots:\n  r1: {start: [0, 0, 0]}\n", 3, 7, "robot r1 is missing 'model'"),
    ("name: a\nrobots:\n  r1: {model: create2}\n", 3, 7, "robot r1 is missing 'start'"),
    (
        "name: a\nrobots:\n  r1: {model: create2, start: [0, 0]}\n",
        3,
        31,
        "robot r1 start must be [x, y, theta] (3 numbers), got 2",
    ),
    (
        "name: a\nrobots:\n  r1: {model: create2, start: 0}\n",
        3,
        31,
        "robot r1 start must be a list [x, y, theta]",
    ),
    (
        "name: a\nrobots:\n  r1: {model: create2, start: [0, a, 0]}\n",
        3,
        35,
        "robot r1 start y must be a number, got 'a'",
    ),
    (
        "name: a\nrobots:\n  r1: {model: create2, start: [0, 0, .inf]}\n",
        3,
        38,
        "robot r1 start theta must be a finite number",
    ),
    (
        "name: a\nrobots:\n  r1: {model: create2, start: [0, true, 0]}\n",
        3,
        35,
        "must be a number, got 'true'",
    ),
    (
        "name: a\nrobots:\n  r1: {model: create2, start: [0, 0, 0], wheels: 2}\n",
        3,
        42,
        "unknown key 'wheels' in robot r1 (allowed: model, start, max_speed)",
    ),
    (
        "name: a\nrobots:\n  r1: {model: holonomic, start: [0, 0, 0]}\n",
        3,
        7,
        "robot r1 is holonomic and needs max_speed",
    ),
    (
        "name: a\nrobots:\n  r1: {model: holonomic, start: [0, 0, 0], max_speed: [1, 0, 1]}\n",
        3,
        55,
        "max_speed must be > 0",
    ),
    (
        "name: a\nrobots:\n  r1: {model: create2, start: [0, 0, 0], max_speed: [1, 1, 1]}\n",
        3,
        42,
        "max_speed is only for holonomic robots",
    ),
    (
        "name: a\nrobots:\n  r1: {model: !!python/name:os.system x, start: [0, 0, 0]}\n",
        3,
        15,
        "unsupported YAML tag",
    ),
    (
        "name: a\nrobots:\n  r1: {model: create2, start: [0, !!int zz, 0]}\n",
        3,
        35,
        "invalid value 'zz'",
    ),
    (HEADER + "spec: 12\n", 6, 7, "spec must be text"),
    (HEADER + "spec: |\n  # nothing yet\n", 6, 7, "spec has no items"),
    (
        HEADER + "spec: |\n  F[0,1] r1.x < 1\n  F[0,1] r3.x < 1\n",
        8,
        10,
        "unknown robot 'r3' (robots: r1, r2)",
    ),
    (HEADER + "spec: |\n  r2: F[0,1] r1.x < 1\n", 7, 3, "item name 'r2' is also a robot"),
    (HEADER + SPEC + "sim: 5\n", 8, 6, "sim must be a mapping"),
    (
        HEADER + SPEC + "sim: {speed: 2}\n",
        8,
        7,
        "unknown key 'speed' in sim (allowed: duration, rate_hz, events, battery)",
    ),
    (HEADER + SPEC + "sim: {duration: 0}\n", 8, 17, "sim duration must be > 0 s"),
    (HEADER + SPEC + "sim: {duration: ten}\n", 8, 17, "sim duration must be a number, got 'ten'"),
    (HEADER + SPEC + "sim: {rate_hz: 5000}\n", 8, 16, "sim rate_hz must be > 0 and at most 1000"),
    (HEADER + SPEC + "sim: {events: {t: 1}}\n", 8, 15, "sim events must be a list"),
    (HEADER + SPEC + "sim:\n  events:\n    - {alarm: true}\n", 10, 7, "a sim event is missing 't'"),
    (
        HEADER + SPEC + "sim:\n  events:\n    - {t: 1}\n",
        10,
        7,
        "a sim event needs at least one event",
    ),
    (
        HEADER + SPEC + "sim:\n  events:\n    - {t: 1, fire: true}\n",
        10,
        14,
        "unknown event 'fire' (events: alarm, door)",
    ),
    (
        HEADER + SPEC + "sim:\n  events:\n    - {t: 1, alarm: 1}\n",
        10,
        21,
        "event alarm must be true or false, got '1'",
    ),
    (
        HEADER + SPEC + "sim:\n  events:\n    - {t: -1, alarm: true}\n",
        10,
        11,
        "sim event t must be in [0, 30] s, got -1",
    ),
    (
        HEADER + SPEC + "sim:\n  duration: 10\n  events:\n    - {t: 11, alarm: true}\n",
        11,
        11,
        "must be in [0, 10] s",
    ),
    (
        HEADER + SPEC + "sim:\n  events:\n    - {t: 5, alarm: true}\n    - {t: 2, alarm: false}\n",
        11,
        11,
        "sim events must be in time order: t=2 comes after t=5",
    ),
    (
        HEADER + SPEC + "sim:\n  events:\n    - {t: 1, alarm: true, alarm: false}\n",
        10,
        27,
        "duplicate key 'alarm' in a sim event",
    ),
    (HEADER + SPEC + "sim:\n  events:\n    - 5\n", 10, 7, "a sim event must be a mapping"),
    (
        "name: a\nrobots:\n  ? [r1]\n  : {model: create2, start: [0, 0, 0]}\n",
        3,
        5,
        "keys of robots must be names",
    ),
]


@pytest.mark.parametrize(("text", "line", "col", "message"), ERRORS)
def test_bad_files_are_errors_at_the_exact_position(text: str, line: int, col: int, message: str):
    found_line, found_col, found_message = error(text)
    assert message in found_message
    assert (found_line, found_col) == (line, col)


def test_unreadable_files(tmp_path: Path):
    with pytest.raises(MissionError) as caught:
        load_mission(tmp_path / "missing.yaml")
    assert caught.value.path == str(tmp_path / "missing.yaml")
    assert caught.value.line is None
    assert "cannot read mission file" in caught.value.message
    with pytest.raises(MissionError, match="cannot read mission file"):
        load_mission(tmp_path)  # a directory
    binary = tmp_path / "binary.yaml"
    binary.write_bytes(b"name: ok\nrobots:\n  r1: \xff\xfe\n")
    with pytest.raises(MissionError) as caught:
        load_mission(binary)
    assert (caught.value.line, caught.value.col) == (3, 7)
    assert "not UTF-8" in caught.value.message


def test_error_text_is_file_line_col():
    with pytest.raises(MissionError) as caught:
        parse_mission_text(HEADER + "spec: |\n  F[0,1] r3.x < 1\n", "demo.yaml")
    assert str(caught.value) == "demo.yaml:7:10: error: unknown robot 'r3' (robots: r1, r2)"

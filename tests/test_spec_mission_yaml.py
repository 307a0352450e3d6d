"""Mission files as scripts write them: `yaml.safe_dump` output loads with exact positions,
YAML 1.2 numbers are numbers, and run settings that give nothing to run are refused."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from eventstl.spec.errors import MissionError
from eventstl.spec.mission import parse_mission_text

BASE = {"name": "generated", "events": ["alarm"],
        "robots": {"r1": {"model": "create2", "start": [0, 0, 0]}}}
REACH = "reach: F[0,10] dist(r1, [1, 0]) < 0.3"
ANSWER = "G(alarm -> F[0,10] dist(r1, [-1, 0]) < 0.3)"


def _dumped(spec: str, **options) -> str:
    return yaml.safe_dump({**BASE, "spec": spec}, sort_keys=False, **options)


def _position_of(text: str, needle: str, occurrence: int = 0) -> tuple[int, int]:
    """1-based (line, col) of the needle's `occurrence`-th appearance in the file text."""
    index = -1
    for _ in range(occurrence + 1):
        index = text.index(needle, index + 1)
    before = text[:index]
    return before.count("\n") + 1, index - (before.rfind("\n") + 1) + 1


@pytest.mark.parametrize("style", ["'", '"'])
def test_a_dumped_spec_loads_with_each_item_at_its_place(style):
    tail = "\t" if style == '"' else ""  # a tab makes the dumper double-quote the string
    text = _dumped(f"{REACH}\n{ANSWER}{tail}\n")
    assert ("spec: '" if style == "'" else 'spec: "') in text
    mission = parse_mission_text(text, "generated.yaml")
    assert [item.name for item in mission.spec.items] == ["reach", "psi2"]
    reach, answer = mission.spec.items
    assert (reach.pos.line, reach.pos.col) == _position_of(text, "reach: F")
    assert (answer.pos.line, answer.pos.col) == _position_of(text, "G(alarm")
    goal = answer.formula.body.phi.preds[0]
    assert (goal.pos.line, goal.pos.col) == _position_of(text, "dist(r1, [-1")


def test_an_error_in_a_dumped_spec_is_at_its_exact_place():
    text = _dumped(f"{REACH}\n  bad: F[0,10] r1.z < 1\n")  # an indented line: double-quoted
    assert 'spec: "' in text
    with pytest.raises(MissionError) as failure:
        parse_mission_text(text, "generated.yaml")
    line, col = _position_of(text, "r1.z")
    assert (failure.value.line, failure.value.col) == (line, col + 3)  # at the field 'z'
    assert "unknown field 'z'" in failure.value.message


def test_a_long_line_folded_by_the_dumper_loads_with_exact_positions():
    long_reach = "reach: F[0,10] (" + " & ".join(["dist(r1, [1, 0]) < 0.3"] * 5) + ")"
    text = _dumped(f"{long_reach}\n{ANSWER}\n", width=40)
    assert text.count("\n") > 14  # folded over several source lines
    mission = parse_mission_text(text, "generated.yaml")
    reach, answer = mission.spec.items
    assert (reach.pos.line, reach.pos.col) == _position_of(text, "reach: F")
    assert (answer.pos.line, answer.pos.col) == _position_of(text, "G(alarm")
    broken = _dumped(long_reach.replace("< 0.3)", "< r1.q)"), width=40)
    with pytest.raises(MissionError) as failure:
        parse_mission_text(broken, "generated.yaml")
    line, col = _position_of(broken, "r1.q")
    assert line > _position_of(broken, "reach: F")[0]  # past the dumper's folds, exactly
    assert (failure.value.line, failure.value.col) == (line, col + 3)


def test_an_escaped_line_break_on_one_file_line_starts_a_new_item_at_its_place():
    text = _dumped(f"{REACH}\n\tbad: F[0,10] r1.zz < 1\t\n")  # tabs: double-quoted
    assert text.count("\n") == 11  # the whole spec on the file's last line
    with pytest.raises(MissionError) as failure:
        parse_mission_text(text, "generated.yaml")
    line, col = _position_of(text, "r1.zz")
    assert (failure.value.line, failure.value.col) == (line, col + 3)


def test_an_escape_on_a_one_line_spec_moves_no_later_position():
    text = yaml.safe_dump(BASE, sort_keys=False) + 'spec: "\\tF[0,10] r1.zz < 1"\n'
    with pytest.raises(MissionError) as failure:
        parse_mission_text(text, "generated.yaml")
    line, col = _position_of(text, "r1.zz")
    assert (failure.value.line, failure.value.col) == (line, col + 3)


def test_folded_specs_load_as_yaml_reads_them():
    header = yaml.safe_dump(BASE, sort_keys=False)
    # A plain string over two lines is one line to YAML: here one conjunction.
    mission = parse_mission_text(header + "spec: F[0,1] r1.x < 1\n  & F[0,1] r1.y < 1\n")
    assert len(mission.spec.items) == 1
    # Folded with a blank line between: two items, the second at its own line.
    text = header + f"spec: >\n  {REACH}\n\n  {ANSWER}\n"
    reach, answer = parse_mission_text(text).spec.items
    assert (answer.pos.line, answer.pos.col) == _position_of(text, "G(alarm")


def test_items_a_fold_joined_are_an_error_at_the_second_one_saying_why():
    text = yaml.safe_dump(BASE, sort_keys=False) + f"spec: >\n  {REACH}\n  {ANSWER}\n"
    with pytest.raises(MissionError) as failure:
        parse_mission_text(text, "generated.yaml")
    assert (failure.value.line, failure.value.col) == _position_of(text, "G(alarm")
    assert "YAML folded this spec, joining file lines into one item" in failure.value.message
    assert "literal block (spec: |)" in failure.value.message


def test_yaml_1_2_numbers_are_numbers():
    text = _dumped(REACH) + "sim:\n  duration: 1e2\n  rate_hz: 2E+1\n"
    sim = parse_mission_text(text).sim
    assert (sim.duration_s, sim.rate_hz) == (100.0, 20.0)
    with pytest.raises(MissionError, match="sim duration must be a number, got '1e2'"):
        parse_mission_text(_dumped(REACH) + "sim:\n  duration: '1e2'\n")  # quoted: text


def test_a_rate_giving_a_single_sample_is_refused_at_the_rate():
    text = _dumped(REACH) + "sim:\n  duration: 40\n  rate_hz: 0.01\n"
    with pytest.raises(MissionError) as failure:
        parse_mission_text(text, "m.yaml")
    assert (failure.value.line, failure.value.col) == _position_of(text, "0.01")
    assert "gives a single sample" in failure.value.message


def test_names_say_ascii_letters():
    with pytest.raises(MissionError, match="use ASCII letters, digits and _"):
        parse_mission_text(_dumped(REACH).replace("r1:", "rö:", 1))
    with pytest.raises(MissionError, match="'é'; names use ASCII letters, digits and _"):
        parse_mission_text(_dumped("réach: F[0,10] dist(r1, [1, 0]) < 0.3"))


def _sim(tmp_path: Path, *args: str) -> subprocess.CompletedProcess:
    mission = tmp_path / "m.yaml"
    mission.write_text(_dumped(REACH) + "sim: {duration: 40}\n")
    return subprocess.run([sys.executable, "-m", "eventstl", "sim", str(mission), "--fast",
                           "--out", str(tmp_path / "out"), *args],
                          capture_output=True, text=True, timeout=120)


def test_an_event_after_the_end_of_the_run_is_refused_like_a_sim_event(tmp_path):
    result = _sim(tmp_path, "--event", "alarm@100")
    assert result.returncode == 2, result.stderr
    assert "--event 'alarm@100': t must be in [0, 40] s" in result.stderr
    assert "Traceback" not in result.stderr
    assert not (tmp_path / "out").exists()

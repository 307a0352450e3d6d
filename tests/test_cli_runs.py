"""`eventstl verify` and `eventstl plot` on real MCAP run logs written by RunRecorder.

The runs are scripted (robots drive straight lines between waypoints) so the expected verdicts
are known: the physical-demo mission, the alarm raised at 17 s.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from eventstl import cli
from eventstl.activation import Activation
from eventstl.base_station.recorder import (
    EVENTS_TOPIC,
    FEEDBACK_TOPIC,
    MISSION_TOPIC,
    PLAN_TOPIC,
    RunRecorder,
    robot_state_topic,
)
from eventstl.feedback import FeedbackKind
from eventstl.spec.abstraction import abstract
from eventstl.spec.mission import load_mission
from eventstl.spec.monitor import ROBUSTNESS_CAP
from eventstl.wire.messages import (
    events_payload,
    feedback_payload,
    plan_payload,
    robot_state_payload,
)
from eventstl.wire.mission import mission_payload

EXAMPLE = Path(__file__).resolve().parents[1] / "examples" / "paper_physical.yaml"
T0_NS = 1_700_000_000_000_000_000
STATE_RATE_HZ = 10.0
ALARM_ONSET_S = 17.0


def _log_time(t_s: float) -> int:
    return T0_NS + round(t_s * 1e9)


def _along(waypoints: list[tuple[float, float, float]], t_s: float) -> tuple[float, float]:
    """Position at t_s on straight legs through (t, x, y) waypoints."""
    times, xs, ys = zip(*waypoints, strict=True)
    return float(np.interp(t_s, times, xs)), float(np.interp(t_s, times, ys))


R1_PATH = [(0.0, 0.0, 0.0), (9.0, -1.8, 0.9), (17.5, -1.8, 0.9), (24.0, 0.0, -0.8)]
R2_PATH = [(0.0, 1.0, -1.0), (10.0, 1.9, 0.9)]
R2_STAYS = [(0.0, 1.0, -1.0)]


def run_messages(duration_s: float = 40.0, r2_path=R2_PATH) -> list[tuple[str, dict, int]]:
    """A run of the physical mission as (topic, payload, log time ns) in log-time order: states
    at 10 Hz with a few ms of jitter (as a real network delivers them), the alarm from 17 s, a
    plan per second and one feedback record."""
    mission = load_mission(EXAMPLE)
    propositions = abstract(mission).propositions
    rng = np.random.default_rng(3)
    messages = [
        (MISSION_TOPIC, mission_payload(mission, propositions, T0_NS, STATE_RATE_HZ), T0_NS),
        (EVENTS_TOPIC, events_payload(0.0, {"alarm": False}), _log_time(0.0)),
    ]
    if duration_s > ALARM_ONSET_S:
        messages.append((EVENTS_TOPIC, events_payload(ALARM_ONSET_S, {"alarm": True}),
                         _log_time(ALARM_ONSET_S)))
        messages.append((FEEDBACK_TOPIC,
                         feedback_payload(ALARM_ONSET_S, FeedbackKind.EVENT_RISK, ["psi3"],
                                          "alarm: r1 heads to [0, -1]"),
                         _log_time(ALARM_ONSET_S)))
    for second in range(int(duration_s) + 1):
        active = [Activation("psi1", "psi1", "r1", 0.0, 0.0, 15.0, -2.2)]
        if second >= ALARM_ONSET_S:
            active.append(Activation("psi3", "psi3", "r1", ALARM_ONSET_S, 0.0, 10.0, -1.6))
        messages.append(
            (PLAN_TOPIC, plan_payload(float(second), second, (0,), (1,), active),
             _log_time(second)))
    for step in range(int(round(duration_s * STATE_RATE_HZ)) + 1):
        t_s = step / STATE_RATE_HZ
        for robot, waypoints in (("r1", R1_PATH), ("r2", r2_path)):
            jittered = max(0.0, t_s + float(rng.uniform(-0.004, 0.004)))
            x, y = _along(waypoints, jittered)
            messages.append((robot_state_topic(robot),
                             robot_state_payload(jittered, x, y, 0.0, "run", 0.9),
                             _log_time(jittered)))
    return sorted(messages, key=lambda message: message[2])


def record_run(path: Path, duration_s: float = 40.0, r2_path=R2_PATH) -> Path:
    with RunRecorder(path) as recorder:
        for topic, payload, log_time_ns in run_messages(duration_s, r2_path):
            recorder.write(topic, payload, log_time_ns)
    return path


def record_killed_run(path: Path, killed_at_s: float) -> Path:
    """The log a base station killed at `killed_at_s` leaves: flushed chunks, no summary."""
    recorder = RunRecorder(path.with_suffix(".live.mcap"), flush_interval_s=0.0)
    for topic, payload, log_time_ns in run_messages():
        if log_time_ns > _log_time(killed_at_s):
            break
        recorder.write(topic, payload, log_time_ns)
    path.write_bytes(recorder.path.read_bytes())
    recorder.close()
    return path


@pytest.fixture(scope="module")
def good_run(tmp_path_factory) -> Path:
    return record_run(tmp_path_factory.mktemp("good") / "run.mcap")


@pytest.fixture(scope="module")
def bad_run(tmp_path_factory) -> Path:
    return record_run(tmp_path_factory.mktemp("bad") / "run.mcap", r2_path=R2_STAYS)


@pytest.fixture
def eventstl(monkeypatch):
    """The real `eventstl` dispatcher, with only this module's commands registered."""
    monkeypatch.setattr(cli, "COMMAND_MODULES", ("eventstl.cli.runs",))
    return cli.main


def write_mission(tmp_path: Path, robots: str, spec: str) -> Path:
    path = tmp_path / "override.yaml"
    path.write_text(
        f"name: override\nevents: [alarm]\nrobots:\n{robots}spec: |\n"
        + "".join(f"  {line}\n" for line in spec.strip().splitlines())
    )
    return path


ROBOTS = "  r1: {model: create2, start: [0, 0, 0]}\n  r2: {model: create2, start: [1, -1, 1.57]}\n"
SWAPPED = "  r2: {model: create2, start: [1, -1, 1.57]}\n  r1: {model: create2, start: [0, 0, 0]}\n"


def verify_json(eventstl, capsys, *argv: str) -> tuple[int, dict]:
    code = eventstl(["verify", *argv, "--json"])
    return code, json.loads(capsys.readouterr().out)


def test_verify_a_satisfied_run(eventstl, good_run, capsys):
    code, report = verify_json(eventstl, capsys, str(good_run))
    assert code == 0
    assert report["satisfied"] is True and report["mission"] == "paper-physical"
    assert list(report["items"]) == ["psi1", "psi2", "psi3", "psi4"]
    for item in report["items"].values():
        assert item["satisfied"] is True and item["robustness"] > 0
    # r1 ends 0.2 m inside the 0.5 m disk around [0, -1] and stays: alarm on to the end keeps
    # re-arming psi3, whose last window runs past the log.
    assert report["items"]["psi3"]["robustness"] == pytest.approx(0.3, abs=0.01)
    assert report["items"]["psi3"]["windows_in_log"] is False
    assert report["period_s"] == pytest.approx(0.1)


def test_verify_prints_a_verdict_table(eventstl, good_run, capsys):
    assert eventstl(["verify", str(good_run)]) == 0
    out = capsys.readouterr().out
    assert "paper-physical: satisfied" in out
    for name in ("psi1", "psi2", "psi3", "psi4"):
        assert name in out
    assert "past the end" in out  # psi3's open window is explained


def test_verify_a_violated_run_exits_1_and_says_when(eventstl, bad_run, capsys):
    code, report = verify_json(eventstl, capsys, str(bad_run))
    assert code == 1
    assert report["satisfied"] is False and report["verdict"] == "violated"
    psi2 = report["items"]["psi2"]
    assert psi2["verdict"] == "violated" and psi2["first_violation_t"] == pytest.approx(16.0)
    # r2 stays at [1, -1]: 2.236 m from [2, 1], 1.736 m outside the disk.
    assert psi2["robustness"] == pytest.approx(-(np.hypot(1.0, 2.0) - 0.5), abs=1e-6)
    assert report["items"]["psi1"]["satisfied"] is True
    eventstl(["verify", str(bad_run)])
    assert "violated by t = 16 s" in capsys.readouterr().out


def test_verify_a_log_cut_short_is_undecided(eventstl, tmp_path, capsys):
    run = record_run(tmp_path / "short.mcap", duration_s=12.0)
    code, report = verify_json(eventstl, capsys, str(run))
    assert code == 1
    assert report["verdict"] == "undecided"
    psi2 = report["items"]["psi2"]  # reached at 10 s: already satisfied, window open to 16 s
    assert psi2["satisfied"] is True and psi2["deadline_beyond_end_s"] == pytest.approx(16.0)
    psi4 = report["items"]["psi4"]  # G[0,25] not broken in 12 s: not yet satisfied
    assert psi4["verdict"] == "undecided" and psi4["satisfied"] is False


def test_verify_a_log_whose_recorder_was_killed_warns_and_judges_what_it_has(
    eventstl, tmp_path, capsys
):
    run = record_killed_run(tmp_path / "killed.mcap", killed_at_s=12.0)
    assert eventstl(["verify", str(run), "--json"]) == 1
    captured = capsys.readouterr()
    report = json.loads(captured.out)
    assert report["truncated"] is True and report["verdict"] == "undecided"
    assert report["items"]["psi2"]["satisfied"] is True  # r2 reached [2, 1] at 10 s
    assert report["end_s"] == pytest.approx(11.9, abs=0.11)
    warning = captured.err.strip()
    assert warning.startswith(f"{run}: warning: the log was cut short at t = ")
    cut_at_s = float(warning.split("t = ")[1].split(" s;")[0])
    assert cut_at_s == pytest.approx(12.0, abs=0.01)
    assert warning.endswith("; verdicts cover what was recorded")
    eventstl(["verify", str(run)])
    assert "verdicts cover what was recorded" in capsys.readouterr().err


def test_a_complete_log_gets_no_warning(eventstl, good_run, capsys):
    code, report = verify_json(eventstl, capsys, str(good_run))
    assert code == 0 and report["truncated"] is False
    eventstl(["verify", str(good_run)])
    assert "warning" not in capsys.readouterr().err


def test_an_item_whose_trigger_never_fired_is_called_vacuous(eventstl, tmp_path, capsys):
    run = record_run(tmp_path / "calm.mcap", duration_s=12.0)  # the alarm would come at 17 s
    _, report = verify_json(eventstl, capsys, str(run))
    psi3 = report["items"]["psi3"]  # G(alarm -> F[0,10] ...)
    assert psi3["vacuous"] is True and psi3["robustness"] == ROBUSTNESS_CAP
    eventstl(["verify", str(run)])
    rows = [line for line in capsys.readouterr().out.splitlines() if "psi" in line]
    assert [("vacuous (never triggered)" in row) for row in rows] == [False, False, True, False]
    assert str(ROBUSTNESS_CAP) not in "".join(rows) and "1e+06" not in "".join(rows)


def test_verify_against_another_mission(eventstl, good_run, tmp_path, capsys):
    override = write_mission(tmp_path, ROBOTS, "early: F[0,5] dist(r1, [-2, 1]) < 0.5")
    code, report = verify_json(eventstl, capsys, str(good_run), "--mission", str(override))
    assert code == 1
    assert report["mission"] == "override" and list(report["items"]) == ["early"]
    assert report["items"]["early"]["verdict"] == "violated"


def test_verify_against_a_mission_listing_the_robots_in_another_order(
    eventstl, good_run, tmp_path, capsys
):
    spec = "psi1: F[0,15] dist(r1, [-2, 1]) < 0.5\npsi2: F[1,16] dist(r2, [2, 1]) < 0.5"
    override = write_mission(tmp_path, SWAPPED, spec)
    _, recorded = verify_json(eventstl, capsys, str(good_run))
    code, swapped = verify_json(eventstl, capsys, str(good_run), "--mission", str(override))
    assert code == 0
    for name in ("psi1", "psi2"):
        assert swapped["items"][name]["robustness"] == recorded["items"][name]["robustness"]


def test_verify_refuses_a_mission_with_other_robots(eventstl, good_run, tmp_path, capsys):
    robots = "  r1: {model: create2, start: [0, 0, 0]}\n  r3: {model: create2, start: [1, 1, 0]}\n"
    override = write_mission(tmp_path, robots, "F[0,5] dist(r3, [0, 0]) < 0.5")
    assert eventstl(["verify", str(good_run), "--mission", str(override)]) == 2
    err = capsys.readouterr().err
    assert str(override) in err and "error:" in err and "r1, r3" in err


def test_verify_refuses_a_mission_with_an_unrecorded_event(eventstl, good_run, tmp_path, capsys):
    override = tmp_path / "door.yaml"
    override.write_text(
        f"name: door\nevents: [door]\nrobots:\n{ROBOTS}"
        "spec: |\n  G(door -> F[0,5] dist(r1, [0, 0]) < 0.5)\n"
    )
    assert eventstl(["verify", str(good_run), "--mission", str(override)]) == 2
    assert "no event door" in capsys.readouterr().err


def test_verify_bad_files_exit_2_with_the_path(eventstl, tmp_path, capsys):
    missing = tmp_path / "nowhere.mcap"
    assert eventstl(["verify", str(missing)]) == 2
    assert f"{missing}: error:" in capsys.readouterr().err
    garbage = tmp_path / "garbage.mcap"
    garbage.write_bytes(b"\x89MCAP0\r\n" + bytes(range(256)) * 4)
    assert eventstl(["verify", str(garbage)]) == 2
    assert f"{garbage}: error:" in capsys.readouterr().err
    bad_mission = tmp_path / "bad.yaml"
    bad_mission.write_text("name: x\nrobots: {}\nspec: |\n  F[0,1] dist(r1, [0,0]) < 1\n")
    assert eventstl(["verify", str(garbage), "--mission", str(bad_mission)]) == 2


def test_verify_a_log_too_short_to_judge_names_the_log(eventstl, tmp_path, capsys):
    run = record_run(tmp_path / "instant.mcap", duration_s=0.0)  # one state per robot
    assert eventstl(["verify", str(run)]) == 2
    assert f"{run}: error: the monitor needs a trace of at least two samples" in (
        capsys.readouterr().err
    )


def test_plot_writes_a_png(eventstl, bad_run, tmp_path):
    figure = tmp_path / "fig.png"
    assert eventstl(["plot", str(bad_run), "-o", str(figure)]) == 0
    with Image.open(figure) as image:
        assert image.format == "PNG"
        width, height = image.size
        assert width >= 1200 and height >= 800


def test_plot_a_log_whose_recorder_was_killed_warns(eventstl, tmp_path, capsys):
    run = record_killed_run(tmp_path / "killed.mcap", killed_at_s=20.0)
    figure = tmp_path / "fig.png"
    assert eventstl(["plot", str(run), "-o", str(figure)]) == 0
    assert "the log was cut short at t = 20" in capsys.readouterr().err
    assert figure.read_bytes().startswith(b"\x89PNG")


def test_plot_bad_input_exits_2(eventstl, good_run, tmp_path, capsys):
    assert eventstl(["plot", str(tmp_path / "nowhere.mcap"), "-o", str(tmp_path / "f.png")]) == 2
    capsys.readouterr()
    unwritable = tmp_path / "no" / "such" / "dir" / "f.png"
    assert eventstl(["plot", str(good_run), "-o", str(unwritable)]) == 2
    assert f"{unwritable}: error: cannot write the figure" in capsys.readouterr().err


@pytest.mark.parametrize("name", ["fig.txt", "fig", "fig.png.bak"])
def test_plot_refuses_a_figure_format_it_cannot_write(eventstl, good_run, tmp_path, capsys,
                                                      name):
    out = tmp_path / name
    assert eventstl(["plot", str(good_run), "-o", str(out)]) == 2
    assert capsys.readouterr().err == (
        f"error: -o {out}: the figure format is taken from the extension; "
        "use .png, .pdf or .svg\n")
    assert not out.exists()


@pytest.mark.parametrize("suffix", [".pdf", ".SVG"])
def test_plot_writes_pdf_and_svg(eventstl, good_run, tmp_path, suffix):
    out = tmp_path / f"fig{suffix}"
    assert eventstl(["plot", str(good_run), "-o", str(out)]) == 0
    assert out.read_bytes().lstrip().startswith(b"%PDF" if suffix == ".pdf" else b"<?xml")


def test_plot_needs_an_output(eventstl, good_run, capsys):
    with pytest.raises(SystemExit) as stopped:
        eventstl(["plot", str(good_run)])
    assert stopped.value.code == 2


def test_the_installed_command_verifies_and_plots(bad_run, tmp_path):
    """Through `python -m eventstl`, with every command module loaded."""
    verify = subprocess.run(
        [sys.executable, "-m", "eventstl", "verify", str(bad_run), "--json"],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert verify.returncode == 1, verify.stderr
    assert json.loads(verify.stdout)["items"]["psi2"]["verdict"] == "violated"
    figure = tmp_path / "run.png"
    plot = subprocess.run(
        [sys.executable, "-m", "eventstl", "plot", str(bad_run), "-o", str(figure)],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert plot.returncode == 0, plot.stderr
    assert figure.read_bytes().startswith(b"\x89PNG")


def test_verdicts_resting_on_a_gap_in_a_robots_states_are_undecided(eventstl, tmp_path,
                                                                     capsys):
    path = tmp_path / "gappy.mcap"
    with RunRecorder(path) as recorder:
        for topic, payload, log_time_ns in run_messages():
            if topic == robot_state_topic("r2") and 5.0 < payload.t < 17.0:
                continue  # r2 went unheard: its arrival at [2, 1] (t = 10 s) is not logged
            recorder.write(topic, payload, log_time_ns)
    code, report = verify_json(eventstl, capsys, str(path))
    assert code == 1
    [[start, end]] = report["state_gaps"]["r2"]
    assert 4.8 < start <= 5.0 and 17.0 <= end < 17.2 and "r1" not in report["state_gaps"]
    psi2 = report["items"]["psi2"]  # F[1,16] dist(r2, [2, 1]) < 0.5: met inside the gap only
    assert psi2["verdict"] == "undecided" and psi2["rests_on_gap"]
    assert report["items"]["psi1"]["verdict"] == "satisfied"  # r1's item: no gap of r1
    assert not report["items"]["psi1"]["rests_on_gap"]
    # The same with another mission listing the robots the other way round.
    override = write_mission(tmp_path, SWAPPED, "late: F[1,16] dist(r2, [2, 1]) < 0.5")
    code, swapped = verify_json(eventstl, capsys, str(path), "--mission", str(override))
    assert swapped["items"]["late"]["verdict"] == "undecided"
    assert swapped["items"]["late"]["rests_on_gap"]
    assert eventstl(["verify", str(path)]) == 1
    err = capsys.readouterr().err
    assert "robot r2's states have gaps at t = " in err

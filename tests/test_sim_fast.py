"""`eventstl sim --fast` on the paper's examples: every item satisfied with positive robustness.

The reference code fails the four-robot example (only r1 reaches its goal) and the physical
demo (both robots freeze with infeasible QPs); these are the outcomes to beat.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader

from eventstl.activation import Activation
from eventstl.cli import main
from eventstl.sim.fast_world import FastWorld
from eventstl.sim.profiles import IDEAL
from eventstl.sim.scenarios import team_mission_text
from eventstl.spec.mission import parse_mission_text

EXAMPLES = Path(__file__).resolve().parent.parent / "examples"


def run_sim(tmp_path: Path, mission: str, *extra: str) -> tuple[int, dict]:
    out = tmp_path / "out"
    code = main(["sim", str(EXAMPLES / mission), "--fast", "--out", str(out), *extra])
    return code, json.loads((out / "report.json").read_text())


@pytest.fixture(scope="module")
def example_run(tmp_path_factory) -> Callable[..., tuple[int, dict, Path]]:
    """`example_run(mission, *flags)`: exit code, report and output folder of `eventstl sim
    --fast` on an example, run once per module for each mission and flags (several tests read
    the same run)."""
    runs: dict[tuple[str, ...], tuple[int, dict, Path]] = {}

    def run(mission: str, *extra: str) -> tuple[int, dict, Path]:
        if (mission, *extra) not in runs:
            directory = tmp_path_factory.mktemp("example")
            runs[(mission, *extra)] = (*run_sim(directory, mission, *extra), directory / "out")
        return runs[(mission, *extra)]

    return run


EXAMPLE_RUNS = pytest.mark.xdist_group("sim-fast-examples")
"""The tests of `example_run` share one xdist worker (`--dist loadgroup`), so each example run
is made once."""


def assert_every_item_robustly_satisfied(report: dict) -> None:
    assert report["satisfied"], report["items"]
    for name, item in report["items"].items():
        assert item["satisfied"] and item["robustness"] > 0.0, (name, item)


@EXAMPLE_RUNS
@pytest.mark.parametrize(
    ("mission", "extra"),
    [
        ("paper_single.yaml", ()),
        ("paper_multi.yaml", ()),
        ("paper_physical.yaml", ()),
        ("paper_physical.yaml", ("--no-events",)),
    ],
    ids=["single-alarm-at-5", "multi-approach-12-align-14", "physical-alarm-at-17",
         "physical-no-alarm"],
)
def test_paper_examples_are_satisfied(example_run, mission, extra) -> None:
    code, report, _ = example_run(mission, *extra)
    assert code == 0
    assert_every_item_robustly_satisfied(report)
    assert report["relaxed_robot_steps"] == 0, "no QP needed its slack"


@EXAMPLE_RUNS
def test_scheduled_events_reach_the_log_and_the_report(example_run) -> None:
    code, report, out = example_run("paper_physical.yaml")
    assert code == 0
    assert report["events"] == [{"t": 17.0, "alarm": True}]
    assert report["items"]["psi3"]["vacuous"] is False
    with (out / "run.mcap").open("rb") as stream:
        topics = {channel.topic for channel in make_reader(stream).get_summary().channels.values()}
    assert topics == {"/mission", "/plan", "/events", "/robots/r1/state", "/robots/r2/state",
                      "/scene", "/tf", "/status"} | ({"/feedback", "/log"} & topics)
    assert (out / "trajectory.png").stat().st_size > 10_000


def test_an_early_alarm_is_sequenced_not_frozen(tmp_path) -> None:
    code, report = run_sim(tmp_path, "paper_physical.yaml", "--event", "alarm@3")
    assert code == 0
    assert_every_item_robustly_satisfied(report)


@EXAMPLE_RUNS
def test_verify_reads_the_same_verdicts_back_from_the_log(example_run, capsys) -> None:
    _, report, out = example_run("paper_multi.yaml")
    capsys.readouterr()
    assert main(["verify", str(out / "run.mcap"), "--json"]) == 0
    verified = json.loads(capsys.readouterr().out)
    for name, item in report["items"].items():
        assert verified["items"][name]["robustness"] == pytest.approx(item["robustness"])


def test_an_impossible_deadline_exits_1_with_feedback(tmp_path) -> None:
    mission = tmp_path / "far.yaml"
    mission.write_text(
        "name: far\nrobots:\n  r1: {model: create2, start: [0, 0, 0]}\n"
        "spec: |\n  far: F[0,4] dist(r1, [10, 0]) < 0.5\nsim: {duration: 6, rate_hz: 10}\n"
    )
    out = tmp_path / "out"
    assert main(["sim", str(mission), "--fast", "--out", str(out)]) == 1
    report = json.loads((out / "report.json").read_text())
    assert not report["satisfied"]
    kinds = {record["kind"] for record in report["feedback"]}
    assert "deadline_unreachable" in kinds and "deadline_missed" in kinds


@pytest.mark.parametrize(
    ("argument", "message"),
    [
        (["--event", "alarm"], "expected NAME@T"),
        (["--event", "siren@3"], "unknown event 'siren'"),
        (["--no-events", "--event", "alarm@3"], "contradict"),
        (["--speed", "0"], "--speed must be positive"),
        (["--speed", "2"], "--speed, --listen, --secure and --foxglove are for the full stack"),
        (["--listen", "tcp/127.0.0.1:1"], "are for the full stack"),
        (["--secure", "pki"], "are for the full stack"),
        (["--foxglove", "8765"], "are for the full stack"),
    ],
)
def test_bad_arguments_exit_2_with_a_message(tmp_path, capsys, argument, message) -> None:
    code = main(["sim", str(EXAMPLES / "paper_physical.yaml"), "--fast",
                 "--out", str(tmp_path / "out"), *argument])
    assert code == 2
    assert message in capsys.readouterr().err


@pytest.mark.parametrize("radius", [0.1, 0.06])
def test_a_create2_meets_a_goal_disk_smaller_than_its_control_point_lead(tmp_path, radius) -> None:
    mission = tmp_path / "small.yaml"
    mission.write_text(
        "name: small\nevents: [go]\nrobots:\n  r1: {model: create2, start: [0, 0, 0]}\n"
        f"spec: |\n  east: G(go -> F[0,10] dist(r1, [0.3, 0]) < {radius})\n"
        "sim: {duration: 8, rate_hz: 20, events: [{t: 0.3, go: true}, {t: 0.6, go: false}]}\n"
    )
    out = tmp_path / "out"
    assert main(["sim", str(mission), "--fast", "--out", str(out)]) == 0
    report = json.loads((out / "report.json").read_text())
    assert report["items"]["east"]["robustness"] > 0.0
    assert report["relaxed_robot_steps"] == 0, "the QP never fought an unreachable margin"


UNTIL_OR_MISSION = """\
name: until-or
events: [door]
robots:
  r1: {model: holonomic, start: [0, 0, 0], max_speed: [1, 1, 1]}
  r2: {model: create2, start: [0, 2, 0]}
spec: |
  stay: dist(r1, [0, 0]) < 1 U[2,8] dist(r1, [0.5, 0]) < 0.2
  either: F[0,10] dist(r2, [3, 2]) < 0.3 | F[0,10] dist(r2, [-3, 2]) < 0.3
  guard: G(dist(r1, [0.5, 0]) < 0.3 -> F[0,10] dist(r2, [2, 2]) < 0.4)
  react: G(door -> G[0,3] dist(r1, r2) > 1)
sim: {duration: 20, rate_hz: 10, events: [{t: 12, door: true}, {t: 14, door: false}]}
"""


def test_until_disjunction_and_predicate_trigger_are_satisfied_without_false_alarms(
    tmp_path,
) -> None:
    mission = tmp_path / "until_or.yaml"
    mission.write_text(UNTIL_OR_MISSION)
    out = tmp_path / "out"
    assert main(["sim", str(mission), "--fast", "--out", str(out)]) == 0
    report = json.loads((out / "report.json").read_text())
    assert_every_item_robustly_satisfied(report)
    kinds = {record["kind"] for record in report["feedback"]}
    assert not kinds & {"deadline_missed", "event_risk", "spec_violated"}, report["feedback"]


def test_an_unreachable_held_reaction_is_reported_once_not_every_tick(tmp_path) -> None:
    mission = tmp_path / "flood.yaml"
    mission.write_text(
        "name: flood\nevents: [alarm]\nrobots:\n  r1: {model: create2, start: [0, 0, 0]}\n"
        "spec: |\n  far: G(alarm -> F[0,5] dist(r1, [10, 0]) < 0.5)\n"
        "  late: F[0,3] dist(r1, [-5, 0]) < 0.5\n"
        "sim: {duration: 30, rate_hz: 10, events: [{t: 1, alarm: true}]}\n"
    )
    out = tmp_path / "out"
    assert main(["sim", str(mission), "--fast", "--out", str(out)]) == 1
    feedback = json.loads((out / "report.json").read_text())["feedback"]
    for kind in ("deadline_unreachable", "deadline_missed"):
        per_item = [record["items"][0] for record in feedback if record["kind"] == kind]
        assert sorted(per_item) == ["far", "late"], (kind, per_item)



def test_an_output_folder_that_cannot_be_made_is_bad_input(tmp_path, capsys) -> None:
    blocker = tmp_path / "file"
    blocker.write_text("not a folder")
    code = main(["sim", str(EXAMPLES / "paper_physical.yaml"), "--fast",
                 "--out", str(blocker / "out")])
    assert code == 2
    assert "cannot create the folder" in capsys.readouterr().err


@pytest.mark.parametrize(("name", "folder"), [
    ("../../escape", "escape"), ("", "mission"), ("my run/2", "my-run-2"), (".hidden", "hidden"),
])
def test_the_mission_name_becomes_a_safe_output_folder(name, folder):
    from eventstl.cli.sim import safe_file_name

    assert safe_file_name(name) == folder


def test_an_ideal_world_hands_every_robot_the_joint_state_and_plan_of_the_tick() -> None:
    """With instant links the fast world skips them: every robot and the base station see
    this tick's estimates, and an unchanged plan keeps its objects."""
    mission = parse_mission_text(team_mission_text(3))
    start = np.array([value for robot in mission.robots for value in robot.start])
    world = FastWorld(mission, start, IDEAL)
    for t in (0.0, 1.0):
        estimates = world.sense(t)
        joint = np.concatenate(estimates)
        for index in range(3):
            view = world.view(index, t, estimates[index])
            assert np.array_equal(view, joint) and not view.flags.writeable
        for (pose, sent_s), estimate in zip(world.states_at_base(t).values(), estimates,
                                            strict=True):
            assert np.array_equal(pose, estimate) and sent_s == t
        world.advance(t, [np.array([0.1, 0.0, 0.0])] * 3, 1.0)
    assert joint[0::3] == pytest.approx([0.1] * 3)  # the robots moved 1 s at 0.1 m/s
    active = (Activation("p1", "reach1", "r1", 0.0, 0.0, 15.0, -3.0),
              Activation("p2", "reach2", "r2", 0.0, 0.0, 15.0, -3.0))
    world.send_plan(0.0, active)
    plan = world.plan_at(0, 0.0)
    assert plan == active[:1] and world.plan_at(2, 0.0) == ()
    world.send_plan(0.1, active)
    assert world.plan_at(0, 0.1) is plan  # the planner's same objects: the same plan
    world.send_plan(0.2, active[1:])
    assert world.plan_at(0, 0.2) == () and world.plan_at(1, 0.2) == active[1:]

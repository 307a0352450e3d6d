"""`eventstl sweep`: parallel fast runs, a summary that agrees with `verify` on every run."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from eventstl.cli import main
from eventstl.sim.sweep import EventSweep
from eventstl.spec.errors import MissionError
from eventstl.spec.mission import load_mission

EXAMPLES = Path(__file__).resolve().parent.parent / "examples"
PHYSICAL = str(EXAMPLES / "paper_physical.yaml")


def test_a_sweep_summary_agrees_with_verify_on_its_runs(tmp_path, capsys) -> None:
    out = tmp_path / "sweep"
    # Creates that make 0.8 of their commanded speed (0.37 m/s on the ground): an alarm at 0 s
    # leaves r1 too little time for psi1 and psi3's round trip (and it is told so); at 20 s
    # both are met: both kinds of run.
    slow = tmp_path / "slow.yaml"
    slow.write_text("base: realistic\ncreate: {speed_scale: 0.8}\n")
    code = main(["sweep", PHYSICAL, "--seeds", "2", "--event", "alarm@0:20:20", "--world",
                 str(slow), "--jobs", "2", "--out", str(out), "--json"])
    printed = json.loads(capsys.readouterr().out)
    summary = json.loads((out / "summary.json").read_text())
    assert summary["runs"] == 4 and printed["runs"] == 4
    verdicts = {}
    for run in summary["per_run"]:
        verified = main(["verify", str(Path(run["run"]) / "run.mcap"), "--json"])
        document = json.loads(capsys.readouterr().out)
        assert document["judged_on"] == "truth"
        assert (verified == 0) == run["satisfied"] == document["satisfied"]
        violated = [name for name, item in document["items"].items() if not item["satisfied"]]
        assert violated == run["violated"]
        verdicts[(run["event_t"], run["seed"])] = run["satisfied"]
    assert summary["satisfied"] == sum(verdicts.values())
    assert summary["violated"] == 4 - summary["satisfied"]
    assert summary["success_rate"] == pytest.approx(summary["satisfied"] / 4)
    assert set(verdicts) == {(0.0, 0), (0.0, 1), (20.0, 0), (20.0, 1)}
    assert verdicts == {(0.0, 0): False, (0.0, 1): False, (20.0, 0): True, (20.0, 1): True}
    assert code == 1
    assert summary["safety_violations"] == 0
    assert summary["feedback_before_violation"] == 2
    assert set(summary["min_robustness"]) == {"psi1", "psi2", "psi3", "psi4"}
    assert (out / "sweep.png").stat().st_size > 5_000


def test_a_sweep_in_one_process_prints_a_line_per_run(tmp_path, capsys) -> None:
    code = main(["sweep", PHYSICAL, "--seeds", "2", "--jobs", "1", "--out", str(tmp_path)])
    captured = capsys.readouterr()
    assert code == 0
    assert captured.err.count("sweep ") == 2 and "sweep 2/2: seed 1: satisfied" in captured.err
    assert "2/2 runs satisfied" in captured.out


def test_event_ranges_are_checked() -> None:
    mission = load_mission(PHYSICAL)
    assert EventSweep.parse("alarm@0:24:6", mission).times_s == (0.0, 6.0, 12.0, 18.0, 24.0)
    for bad in ("alarm@5", "siren@0:4:1", "alarm@4:0:1", "alarm@0:4:0", "alarm@0:99:1"):
        with pytest.raises(MissionError):
            EventSweep.parse(bad, mission)


def test_bad_sweep_arguments_exit_2(tmp_path, capsys) -> None:
    assert main(["sweep", PHYSICAL, "--seeds", "0", "--out", str(tmp_path)]) == 2
    assert main(["sweep", PHYSICAL, "--jobs", "0", "--out", str(tmp_path)]) == 2
    assert main(["sweep", PHYSICAL, "--world", "moon", "--out", str(tmp_path)]) == 2
    assert "error:" in capsys.readouterr().err

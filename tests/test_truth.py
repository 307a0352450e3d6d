"""Truth in the logs: `verify` judges a simulated run on the true poses when they are logged."""

from __future__ import annotations

import json

from test_cli_runs import R2_STAYS, _along, run_messages

from eventstl import cli
from eventstl.base_station.recorder import RunRecorder, read_run, robot_state_topic, truth_topic
from eventstl.wire.messages import truth_payload


def record_believed_run(path) -> None:
    """The good scripted run as the robots reported it, but r2 truly never left its start (its
    estimate drifted where the plan wanted it): the robots believe the mission met."""
    with RunRecorder(path) as recorder:
        for topic, payload, log_time_ns in run_messages():
            recorder.write(topic, payload, log_time_ns)
            if topic == robot_state_topic("r2"):
                x, y = _along(R2_STAYS, payload.t)
                recorder.write(truth_topic("r2"), truth_payload(payload.t, x, y, 0.0),
                               log_time_ns)
            elif topic == robot_state_topic("r1"):
                recorder.write(truth_topic("r1"), truth_payload(
                    payload.t, payload.x, payload.y, payload.theta), log_time_ns)


def test_verify_judges_the_truth_and_reports_the_estimation_error(tmp_path, monkeypatch,
                                                                    capsys) -> None:
    monkeypatch.setattr(cli, "COMMAND_MODULES", ("eventstl.cli.runs",))
    log = tmp_path / "run.mcap"
    record_believed_run(log)
    assert read_run(log).has_truth
    code = cli.main(["verify", str(log), "--json"])
    document = json.loads(capsys.readouterr().out)
    assert code == 1
    assert document["judged_on"] == "truth"
    assert document["items"]["psi2"]["verdict"] == "violated"  # r2 never reached [2, 1]
    error = document["estimation_error"]
    # r2's estimate ends at (1.9, 0.9), its truth at (1, -1): 2.1 m apart.
    assert 2.0 < error["position_max_m"] < 2.2
    assert cli.main(["verify", str(log)]) == 1
    assert "judged on the simulator's true poses" in capsys.readouterr().out.replace("\n", " ")


def test_a_log_without_truth_is_judged_on_the_states(tmp_path, monkeypatch, capsys) -> None:
    monkeypatch.setattr(cli, "COMMAND_MODULES", ("eventstl.cli.runs",))
    log = tmp_path / "run.mcap"
    with RunRecorder(log) as recorder:
        for topic, payload, log_time_ns in run_messages():
            recorder.write(topic, payload, log_time_ns)
    assert cli.main(["verify", str(log), "--json"]) == 0
    document = json.loads(capsys.readouterr().out)
    assert document["judged_on"] == "estimate" and document["estimation_error"] is None

"""The MCAP run log: written by RunRecorder, read by the official mcap reader and by read_run."""

from __future__ import annotations

import json
import math
import threading
from pathlib import Path

import numpy as np
import pytest
from mcap.exceptions import EndOfFile
from mcap.reader import NonSeekingReader, make_reader
from mcap.writer import Writer

from eventstl.activation import Activation
from eventstl.base_station.recorder import (
    EVENTS_TOPIC,
    FEEDBACK_TOPIC,
    MISSION_TOPIC,
    PLAN_TOPIC,
    RunRecorder,
    next_segment_path,
    read_run,
    robot_state_topic,
    segment_path,
    topic_kind,
)
from eventstl.feedback import FeedbackKind
from eventstl.spec.abstraction import abstract
from eventstl.spec.errors import MissionError
from eventstl.spec.mission import load_mission
from eventstl.wire.messages import (
    SCHEMAS,
    BadPayload,
    encode,
    event_payload,
    events_payload,
    feedback_payload,
    plan_payload,
    robot_state_payload,
)
from eventstl.wire.mission import mission_payload

EXAMPLE = Path(__file__).resolve().parents[1] / "examples" / "paper_physical.yaml"
T0_NS = 1_700_000_000_000_000_000
STATE_RATE_HZ = 20.0
DURATION_S = 5.0
ALARM_ONSET_S = 2.03


def _log_time(t_s: float) -> int:
    return T0_NS + round(t_s * 1e9)


def _r1_pose(t_s: float) -> tuple[float, float, float]:
    """r1 drives a straight line at constant speed: linear interpolation is exact."""
    return 0.1 * t_s, -0.2 * t_s, 0.3


def _r2_theta(t_s: float) -> float:
    """r2 turns at 1 rad/s through +-pi (from 2.5 rad), reported wrapped."""
    return math.atan2(math.sin(2.5 + t_s), math.cos(2.5 + t_s))


@pytest.fixture(scope="module")
def mission():
    return load_mission(EXAMPLE)


def _write_run(path: Path, mission) -> None:
    with RunRecorder(path) as recorder:
        _write_messages(recorder, mission)


def _write_messages(recorder: RunRecorder, mission) -> None:
    """A 5 s run: both robots at 20 Hz (r2 a little longer), the alarm raised at 2.03 s."""
    propositions = abstract(mission).propositions
    recorder.write(MISSION_TOPIC, mission_payload(mission, propositions, T0_NS, 10.0),
                   T0_NS)
    recorder.write(EVENTS_TOPIC, events_payload(0.0, {"alarm": False}), _log_time(0.0))
    recorder.write(EVENTS_TOPIC, events_payload(ALARM_ONSET_S, {"alarm": True}),
                   _log_time(ALARM_ONSET_S))
    activation = Activation("psi1", "psi1", "r1", 0.0, 0.0, 15.0, -2.2)
    recorder.write(PLAN_TOPIC, plan_payload(0.0, 0, (0,), (1,), [activation]), _log_time(0.0))
    recorder.write(FEEDBACK_TOPIC,
                   feedback_payload(1.0, FeedbackKind.EVENT_RISK, ["psi3"], "waiting"),
                   _log_time(1.0))
    for step in range(int(DURATION_S * STATE_RATE_HZ) + 3):
        t_s = step / STATE_RATE_HZ
        if t_s <= DURATION_S:
            x, y, theta = _r1_pose(t_s)
            recorder.write(robot_state_topic("r1"),
                           robot_state_payload(t_s, x, y, theta, "run", 0.9), _log_time(t_s))
        recorder.write(robot_state_topic("r2"),
                       robot_state_payload(t_s, 1.0, -1.0, _r2_theta(t_s), "run", None),
                       _log_time(t_s))


@pytest.fixture(scope="module")
def run_path(tmp_path_factory, mission) -> Path:
    path = tmp_path_factory.mktemp("run") / "run.mcap"
    _write_run(path, mission)
    return path


def test_official_reader_sees_the_topics_schemas_and_times(run_path):
    with run_path.open("rb") as stream:
        reader = make_reader(stream, validate_crcs=True)
        summary = reader.get_summary()
        records = list(reader.iter_messages())
    topics = {channel.topic: channel for channel in summary.channels.values()}
    assert set(topics) == {"/mission", "/events", "/plan", "/feedback", "/robots/r1/state",
                           "/robots/r2/state"}
    expected_kinds = {"/mission": "mission", "/events": "events", "/plan": "plan",
                      "/feedback": "feedback", "/robots/r1/state": "robot_state",
                      "/robots/r2/state": "robot_state"}
    for topic, channel in topics.items():
        assert channel.message_encoding == "json"
        schema = summary.schemas[channel.schema_id]
        assert schema.encoding == "jsonschema"
        assert json.loads(schema.data) == SCHEMAS[expected_kinds[topic]]
    counts = {topic: summary.statistics.channel_message_counts[channel.id]
              for topic, channel in topics.items()}
    assert counts["/robots/r1/state"] == 101 and counts["/robots/r2/state"] == 103
    assert counts["/events"] == 2 and counts["/mission"] == 1
    log_times = [message.log_time for _, _, message in records]
    assert log_times == sorted(log_times) and log_times[0] == T0_NS
    last = records[-1]
    assert last[1].topic == "/robots/r2/state"
    assert last[2].log_time == _log_time(102 / STATE_RATE_HZ)
    assert json.loads(last[2].data)["t"] == pytest.approx(102 / STATE_RATE_HZ)


def test_read_run_reconstructs_the_run(run_path, mission):
    run = read_run(run_path)
    assert run.mission == mission
    assert run.t0_ns == T0_NS
    assert run.mission_payload.source == EXAMPLE.read_text()
    assert set(run.states) == {"r1", "r2"}
    assert [state.t for state in run.states["r1"]] == pytest.approx(
        [step / STATE_RATE_HZ for step in range(101)])
    assert run.states["r2"][0].battery is None
    assert [event.values["alarm"] for event in run.events] == [False, True]
    assert run.plans[0].active[0].item == "psi1"
    assert run.feedback == [feedback_payload(1.0, FeedbackKind.EVENT_RISK, ["psi3"], "waiting")]


def test_trace_resamples_onto_the_mission_grid(run_path):
    trace = read_run(run_path).trace()
    # Grid period 1 / 10 Hz up to the last instant both robots reported (r1 stops at 5 s).
    assert trace.times_s == pytest.approx(np.arange(51) / 10.0)
    assert trace.states.shape == (51, 6)
    expected_r1 = np.array([_r1_pose(t) for t in trace.times_s])
    assert trace.states[:, 0:3] == pytest.approx(expected_r1, abs=1e-12)
    expected_theta = np.array([_r2_theta(t) for t in trace.times_s])
    assert trace.states[:, 5] == pytest.approx(expected_theta, abs=1e-9)
    assert trace.states[:, 3:5] == pytest.approx(np.tile([1.0, -1.0], (51, 1)))
    alarm = trace.events["alarm"]
    assert not alarm[trace.times_s < ALARM_ONSET_S].any()
    assert alarm[trace.times_s >= ALARM_ONSET_S].all()
    assert set(trace.events) == {"alarm"}


def test_trace_interpolates_theta_the_short_way_round(tmp_path, mission):
    path = tmp_path / "turn.mcap"
    with RunRecorder(path) as recorder:
        recorder.write(MISSION_TOPIC, mission_payload(mission, (), T0_NS, 10.0), T0_NS)
        for t_s, theta in ((0.0, 3.0), (0.2, -3.0)):
            for robot in ("r1", "r2"):
                recorder.write(robot_state_topic(robot),
                               robot_state_payload(t_s, 0, 0, theta, "run", 1.0), _log_time(t_s))
    trace = read_run(path).trace()
    midpoint = trace.states[1, 2]
    assert abs(abs(midpoint) - math.pi) < 1e-9
    assert not trace.events["alarm"].any()


def test_trace_at_another_rate_and_bad_rates(run_path):
    run = read_run(run_path)
    trace = run.trace(rate_hz=4.0)
    assert trace.times_s == pytest.approx(np.arange(21) / 4.0)
    for bad in (0.0, -1.0, math.nan, math.inf):
        with pytest.raises(MissionError, match="rate"):
            run.trace(rate_hz=bad)


def test_trace_without_a_robot_state_names_the_robot(tmp_path, mission):
    path = tmp_path / "half.mcap"
    with RunRecorder(path) as recorder:
        recorder.write(MISSION_TOPIC, mission_payload(mission, (), T0_NS, 10.0), T0_NS)
        recorder.write(robot_state_topic("r1"), robot_state_payload(0, 0, 0, 0, "run", 1.0),
                       T0_NS)
    with pytest.raises(MissionError, match="no state of robot r2") as caught:
        read_run(path).trace()
    assert caught.value.path == str(path)


def test_concurrent_writers_lose_nothing(tmp_path, mission):
    path = tmp_path / "threads.mcap"
    per_thread = 300
    with RunRecorder(path) as recorder:
        recorder.write(MISSION_TOPIC, mission_payload(mission, (), T0_NS, 10.0), T0_NS)

        def write_states(robot: str) -> None:
            for step in range(per_thread):
                recorder.write(robot_state_topic(robot),
                               robot_state_payload(step * 0.01, step, 0, 0, "run", 1.0),
                               _log_time(step * 0.01))

        threads = [threading.Thread(target=write_states, args=(robot,))
                   for robot in ("r1", "r2", "r3", "r4")]
        for thread in threads:
            thread.start()
        for thread in threads:
            thread.join()
    run = read_run(path)
    assert {robot: len(states) for robot, states in run.states.items()} == {
        "r1": per_thread, "r2": per_thread, "r3": per_thread, "r4": per_thread}
    assert [state.x for state in run.states["r3"]] == list(range(per_thread))


def test_write_refuses_bad_payloads_unknown_topics_and_a_closed_log(tmp_path):
    recorder = RunRecorder(tmp_path / "x.mcap")
    with pytest.raises(BadPayload, match="field 't' must be float, got null"):
        recorder.write(EVENTS_TOPIC, events_payload(math.nan, {}), T0_NS)
    with pytest.raises(TypeError, match="a events payload is a EventsPayload"):
        recorder.write(EVENTS_TOPIC, event_payload(True), T0_NS)
    with pytest.raises(ValueError, match="not a run-log topic"):
        recorder.write("/odometry", event_payload(True), T0_NS)
    with pytest.raises(MissionError):
        robot_state_topic("r/1")
    recorder.close()
    recorder.close()
    with pytest.raises(ValueError, match="closed"):
        recorder.write(EVENTS_TOPIC, events_payload(0.0, {}), T0_NS)
    with pytest.raises(ValueError, match="closed"):
        recorder.write_encoded(EVENTS_TOPIC, "events", encode("events", events_payload(0, {})),
                               T0_NS)


def test_write_encoded_logs_the_bytes_as_given(tmp_path, mission):
    path = tmp_path / "encoded.mcap"
    state = robot_state_payload(0.5, 1.0, 2.0, 0.25, "run", 0.5)
    data = encode("robot_state", state)
    with RunRecorder(path) as recorder:
        recorder.write_encoded(MISSION_TOPIC, "mission",
                               encode("mission", mission_payload(mission, (), T0_NS, 10.0)),
                               T0_NS)
        recorder.write_encoded(robot_state_topic("r1"), "robot_state", data, _log_time(0.5))
        with pytest.raises(ValueError, match="carries robot_state payloads, not plan"):
            recorder.write_encoded(robot_state_topic("r1"), "plan", data, T0_NS)
        with pytest.raises(ValueError, match="not a run-log topic"):
            recorder.write_encoded("/odometry", "robot_state", data, T0_NS)
    with path.open("rb") as stream:
        logged = [message.data for _, channel, message in make_reader(stream).iter_messages()
                  if channel.topic == "/robots/r1/state"]
    assert logged == [data]
    assert read_run(path).states == {"r1": [state]}


def test_topic_kinds():
    assert topic_kind("/robots/r1/state") == "robot_state"
    assert topic_kind("/plan") == "plan"
    assert topic_kind("/robots//state") is None
    assert topic_kind("/robots/a/b/state") is None
    assert topic_kind("/foxglove/scene") is None


def test_flushed_chunks_reach_the_disk_before_close(tmp_path, mission):
    path = tmp_path / "live.mcap"
    recorder = RunRecorder(path, flush_interval_s=0.0)
    recorder.write(MISSION_TOPIC, mission_payload(mission, (), T0_NS, 10.0), T0_NS)
    payload = robot_state_payload(0, 0, 0, 0, "flushed-marker", 1.0)
    recorder.write(robot_state_topic("r1"), payload, T0_NS)
    messages = []
    with path.open("rb") as stream, pytest.raises(EndOfFile):
        # Records are read in file order until the file ends where the summary will go.
        for record in NonSeekingReader(stream).iter_messages(log_time_order=False):
            messages.append(record)
    recorder.close()
    assert any(b"flushed-marker" in message.data for _, _, message in messages)


# --- logs read_run refuses ---------------------------------------------------------------------


def _assert_refused(path: Path, match: str) -> None:
    with pytest.raises(MissionError, match=match) as caught:
        read_run(path)
    assert caught.value.path == str(path)


# --- logs cut short --------------------------------------------------------------------------


@pytest.fixture(scope="module")
def killed_run(tmp_path_factory, mission) -> tuple[bytes, Path]:
    """The bytes of a run as a killed recorder leaves them (every message flushed, no summary),
    and the same run closed properly."""
    directory = tmp_path_factory.mktemp("killed")
    recorder = RunRecorder(directory / "run.mcap", flush_interval_s=0.0)
    _write_messages(recorder, mission)
    live = recorder.path.read_bytes()
    recorder.close()
    return live, recorder.path


def test_a_log_whose_recorder_was_killed_is_salvaged(killed_run, tmp_path):
    live, closed = killed_run
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(live)
    salvaged, complete = read_run(cut), read_run(closed)
    assert salvaged.truncated and not complete.truncated
    for field in ("mission", "mission_payload", "states", "events", "plans", "feedback"):
        assert getattr(salvaged, field) == getattr(complete, field), field
    assert salvaged.recorded_until_s == pytest.approx(102 / STATE_RATE_HZ)


@pytest.mark.parametrize("fraction", [0.25, 0.4, 0.6, 0.9, 0.99])
def test_a_log_cut_anywhere_keeps_every_message_before_the_cut(killed_run, tmp_path, fraction):
    # The first ~12 % of the file is its header (the channel schemas, the mission): a cut
    # there keeps no state.
    live, closed = killed_run
    complete = read_run(closed)
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(live[: int(len(live) * fraction)])
    salvaged = read_run(cut)
    assert salvaged.truncated and salvaged.mission == complete.mission
    kept = sum(len(states) for states in salvaged.states.values())
    assert 0 < kept < sum(len(states) for states in complete.states.values())
    # One chunk per message: the messages kept are the run's first ones, in order.
    for robot, states in salvaged.states.items():
        assert states == complete.states[robot][: len(states)]
    assert salvaged.recorded_until_s <= complete.recorded_until_s


def test_a_longer_cut_keeps_more(killed_run, tmp_path):
    live, _ = killed_run
    kept = []
    for fraction in (0.2, 0.4, 0.6, 0.8):
        cut = tmp_path / f"cut{fraction}.mcap"
        cut.write_bytes(live[: int(len(live) * fraction)])
        kept.append(sum(len(states) for states in read_run(cut).states.values()))
    assert kept == sorted(kept) and len(set(kept)) == len(kept)


def test_a_log_cut_in_its_summary_has_every_message(run_path, tmp_path):
    data = run_path.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: len(data) - 40])  # the footer and the end of the summary are gone
    salvaged, complete = read_run(cut), read_run(run_path)
    assert not salvaged.truncated
    assert salvaged.states == complete.states and salvaged.events == complete.events


def test_a_log_killed_before_its_first_flush_is_refused(tmp_path, mission):
    recorder = RunRecorder(tmp_path / "early.mcap", flush_interval_s=3600.0)
    recorder.write(MISSION_TOPIC, mission_payload(mission, (), T0_NS, 10.0), T0_NS)
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(recorder.path.read_bytes())
    recorder.close()
    _assert_refused(cut, "the run log is empty")


def test_a_log_cut_inside_the_chunk_with_the_mission_is_refused(killed_run, tmp_path):
    live, _ = killed_run
    header_length = int.from_bytes(live[9:17], "little")  # after the magic and the opcode
    first_chunk_at = 8 + 1 + 8 + header_length
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(live[: first_chunk_at + 20])
    _assert_refused(cut, "ends before its /mission message")


@pytest.mark.parametrize("size", [5, 12])
def test_a_file_cut_inside_the_mcap_header_is_refused(run_path, tmp_path, size):
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(run_path.read_bytes()[:size])
    _assert_refused(cut, "not an MCAP run log")


def test_foreign_files_are_mission_errors(tmp_path):
    text = tmp_path / "notes.mcap"
    text.write_text("these are not the logs you are looking for\n" * 10)
    _assert_refused(text, "not an MCAP run log")
    _assert_refused(tmp_path / "missing.mcap", "cannot read the run log")


def test_corrupted_bytes_are_mission_errors(run_path, tmp_path):
    data = bytearray(run_path.read_bytes())
    rng = np.random.default_rng(7)
    for trial in range(20):
        damaged = bytearray(data)
        for offset in rng.integers(16, len(data) - 16, size=4):
            damaged[offset] ^= 0xFF
        path = tmp_path / f"damaged{trial}.mcap"
        path.write_bytes(bytes(damaged))
        try:
            read_run(path)
        except MissionError as error:
            assert error.path == str(path)


def _foreign_mcap(path: Path, topic: str, data: bytes) -> None:
    with path.open("wb") as stream:
        writer = Writer(stream)
        writer.start()
        channel = writer.register_channel(topic, "json", 0)
        writer.add_message(channel, T0_NS, data, T0_NS)
        writer.finish()


def test_mcap_of_something_else_is_refused_for_missing_mission(tmp_path):
    path = tmp_path / "other.mcap"
    _foreign_mcap(path, "/camera", b"{}")
    _assert_refused(path, "no /mission message")


def test_bad_payload_inside_a_log_names_topic_and_reason(tmp_path):
    path = tmp_path / "bad.mcap"
    _foreign_mcap(path, "/events", b'{"v": 1, "t": "soon", "values": {}}')
    _assert_refused(path, r"/events message logged at \d+ ns is not a valid events payload: "
                          r"field 't' must be float, got str")


def test_extra_foxglove_channels_are_ignored(tmp_path, mission):
    path = tmp_path / "extra.mcap"
    with path.open("wb") as stream:
        writer = Writer(stream)
        writer.start()
        extra = writer.register_channel("/foxglove/scene", "json", 0)
        mission_channel = writer.register_channel("/mission", "json", 0)
        writer.add_message(extra, T0_NS, b"not even json", T0_NS)
        writer.add_message(mission_channel, T0_NS,
                           encode("mission", mission_payload(mission, (), T0_NS, 10.0)), T0_NS)
        writer.finish()
    run = read_run(path)
    assert run.mission == mission and run.states == {} and run.events == []


def test_flush_if_due_saves_what_was_written_without_a_further_write(tmp_path, mission):
    path = tmp_path / "live.mcap"
    recorder = RunRecorder(path, flush_interval_s=0.0)
    recorder.write(MISSION_TOPIC, mission_payload(mission, (), T0_NS, 10.0), T0_NS)
    size_after_write = path.stat().st_size
    recorder.write_encoded(robot_state_topic("r1"), "robot_state", encode(
        "robot_state", robot_state_payload(0, 0, 0, 0, "quiet-marker", 1.0)), T0_NS)
    recorder.flush_if_due()
    assert path.stat().st_size > size_after_write
    assert any(state.mode == "quiet-marker" for state in read_run(path).states["r1"])
    recorder.close()
    recorder.flush_if_due()  # after close: nothing, no error


# --- a run continued by a restarted base station ------------------------------------------------


def _write_segment(path: Path, mission, t0_ns: int, times_s: list[float], mode: str) -> None:
    with RunRecorder(path) as recorder:
        recorder.write(MISSION_TOPIC, mission_payload(mission, (), t0_ns, 10.0), t0_ns)
        for t_s in times_s:
            recorder.write(robot_state_topic("r1"),
                           robot_state_payload(t_s, t_s, 0, 0, mode, None), t0_ns + int(t_s * 1e9))
            recorder.write(robot_state_topic("r2"),
                           robot_state_payload(t_s, 1, -1, 0, mode, None), t0_ns + int(t_s * 1e9))


def test_segments_of_one_run_are_read_as_one_and_stale_ones_are_ignored(tmp_path, mission):
    path = tmp_path / "run.mcap"
    assert next_segment_path(path) == path
    _write_segment(path, mission, T0_NS, [0.0, 0.1, 0.2], "first")
    stale = next_segment_path(path)
    assert stale == segment_path(path, 1) == tmp_path / "run.seg1.mcap"
    _write_segment(stale, mission, T0_NS - 10**9, [5.0], "stale")  # another run's leftover
    second = next_segment_path(path)
    assert second == tmp_path / "run.seg2.mcap"
    _write_segment(second, mission, T0_NS, [0.9, 1.0], "second")
    run = read_run(path)
    assert run.segments == (str(path), str(second))
    assert [state.mode for state in run.states["r1"]] == ["first"] * 3 + ["second"] * 2
    assert run.t0_ns == T0_NS and not run.truncated
    assert run.trace().times_s[-1] == pytest.approx(1.0)


def test_a_continued_run_is_truncated_only_if_its_last_segment_was_cut(killed_run, tmp_path,
                                                                       mission):
    live, _ = killed_run
    path = tmp_path / "run.mcap"
    path.write_bytes(live)  # the base station was killed here...
    _write_segment(segment_path(path, 1), mission, T0_NS, [6.0], "after")  # ...and went on
    run = read_run(path)
    assert len(run.segments) == 2 and not run.truncated
    assert run.states["r1"][-1].mode == "after"


def test_gaps_in_a_robots_states_are_found_and_left_unknown_in_the_trace(tmp_path, mission):
    path = tmp_path / "gappy.mcap"
    with RunRecorder(path) as recorder:
        recorder.write(MISSION_TOPIC, mission_payload(mission, (), T0_NS, 10.0), T0_NS)
        for step in range(31):  # 3 s at 10 Hz; r1 silent from 1.0 to 2.0 s
            t_s = step / 10
            if not 1.0 < t_s < 2.0:
                recorder.write(robot_state_topic("r1"),
                               robot_state_payload(t_s, t_s, 0, 0, "ok", None), _log_time(t_s))
            recorder.write(robot_state_topic("r2"),
                           robot_state_payload(t_s, 1, -1, 0, "ok", None), _log_time(t_s))
    run = read_run(path)
    assert run.state_gaps() == {"r1": [(1.0, 2.0)]}
    trace = run.trace()
    assert set(trace.unknown) == {"r1"}
    unknown_times = trace.times_s[trace.unknown["r1"]]
    assert unknown_times.tolist() == pytest.approx([1.1, 1.2, 1.3, 1.4, 1.5, 1.6, 1.7, 1.8, 1.9])


# Messages exactly as the untyped wire (before the msgspec structs) wrote them: optional
# fields absent, feedback on a state carrying its own "v", every record's "robots".
_OLD_STYLE = {
    "/events": b'{"v":1,"t":0.5,"values":{"alarm":false}}',
    "/plan": b'{"v":1,"t":0.5,"seq":3,"state":[0,2],"next":[1,2],"active":[{"prop":"psi1",'
             b'"item":"psi1","robot":"r1","t_int":0.0,"a":0.0,"b":null,"h0":-1.0}]}',
    "/robots/r1/state": b'{"v":1,"t":0.5,"x":0.25,"y":0.0,"theta":0.0,"mode":"ok","battery":null,'
                        b'"feedback":[{"v":1,"t":0.5,"kind":"hazard","items":["psi1"],'
                        b'"message":"r1 bumped","robots":["r1"]}]}',
    "/feedback": b'{"v":1,"t":0.5,"kind":"deadline_missed","items":["psi1"],"robots":[],'
                 b'"message":"late"}',
}


def test_a_log_written_before_the_typed_wire_reads_back(tmp_path, mission):
    path = tmp_path / "old.mcap"
    old_mission = json.loads(encode("mission", mission_payload(mission, (), T0_NS, 10.0)))
    with path.open("wb") as stream:
        writer = Writer(stream)
        writer.start()
        schema = writer.register_schema("eventstl.any", "jsonschema", b'{"type":"object"}')
        for topic, data in [("/mission", json.dumps(old_mission).encode()), *_OLD_STYLE.items()]:
            channel = writer.register_channel(topic, "json", schema)
            writer.add_message(channel, T0_NS + 500_000_000, data, T0_NS + 500_000_000)
        writer.finish()
    run = read_run(path)
    assert run.mission == mission and run.t0_ns == T0_NS
    assert run.plans[0].active[0].b is None and run.plans[0].seq == 3
    state = run.states["r1"][0]
    assert (state.x, state.battery, state.session) == (0.25, None, None)
    assert [record.message for record in state.feedback] == ["r1 bumped"]
    assert [(record.kind, record.robots) for record in run.feedback] == [("deadline_missed", [])]
    assert run.events[0].values == {"alarm": False}

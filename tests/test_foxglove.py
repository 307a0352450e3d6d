"""Foxglove channels, recorded and live: the scene, frames, log and status a run brings.

Read back the way Foxglove reads them: MCAP messages decoded through the schema stored in the
file (mcap-protobuf-support builds the classes from the FileDescriptorSet), and a live server
spoken to by a real WebSocket client with the Foxglove WebSocket subprotocol.
"""

from __future__ import annotations

import base64
import json
import queue
import re
import signal
import struct
import subprocess
import sys
import threading
import time
from pathlib import Path

import jsonschema
import pytest
from mcap.decoder import DecoderFactory as McapDecoderFactory
from mcap.reader import make_reader
from mcap.records import Schema
from mcap_protobuf.decoder import DecoderFactory
from websockets.sync.client import connect

from eventstl.activation import Activation
from eventstl.base_station.core import compile_mission
from eventstl.base_station.foxglove_out import FoxgloveLive, FoxgloveTee, parse_address
from eventstl.base_station.recorder import (
    EVENTS_TOPIC,
    FEEDBACK_TOPIC,
    MISSION_TOPIC,
    PLAN_TOPIC,
    RunRecorder,
    read_run,
    robot_state_topic,
)
from eventstl.base_station.scene import (
    SEPARATION_SHOWN_M,
    STATUS_SCHEMA,
    RegionState,
    SceneFeed,
)
from eventstl.cli import main
from eventstl.feedback import FeedbackKind
from eventstl.geometry import CREATE2_BODY_RADIUS_M
from eventstl.sim.fast import run_fast
from eventstl.spec.errors import MissionError
from eventstl.spec.mission import load_mission
from eventstl.wire.messages import (
    events_payload,
    feedback_payload,
    plan_payload,
    robot_state_payload,
)

EXAMPLES = Path(__file__).resolve().parent.parent / "examples"

MISSION = """\
name: scene-test
events: [alarm]
robots:
  r1: {model: create2, start: [0.0, 0.0, 0.0]}
  r2: {model: create2, start: [2.0, 0.0, 3.14159]}
spec: |
  goal: F[0,5] dist(r1, [1, 0]) < 0.3
  right: G[0,10] r2.x > 1.5
  apart: G[0,10] dist(r1, r2) > 0.5
"""


class JsonDecoderFactory(McapDecoderFactory):
    """JSON messages as Python values (what Foxglove's JSON channels hold)."""

    def decoder_for(self, message_encoding, schema):
        return json.loads if message_encoding == "json" else None


def decoded_messages(path: Path) -> dict[str, list]:
    """topic -> [(schema name, decoded message)] of every message of `path`, in log order."""
    found: dict[str, list] = {}
    with path.open("rb") as stream:
        reader = make_reader(stream, decoder_factories=[DecoderFactory(), JsonDecoderFactory()])
        for schema, channel, _message, decoded in reader.iter_decoded_messages(
                log_time_order=True):
            found.setdefault(channel.topic, []).append((schema.name, decoded))
    return found


@pytest.fixture
def compiled(tmp_path):
    path = tmp_path / "mission.yaml"
    path.write_text(MISSION)
    return compile_mission(load_mission(path))


def mission_payload_of(compiled) -> dict:
    from eventstl.base_station.core import BaseStationCore

    return BaseStationCore(compiled, t0_ns=1_000_000_000).mission_payload()


def activation(prop: str, item: str, robot: str, b: float) -> Activation:
    return Activation(prop, item, robot, t_int=0.0, a=0.0, b=b, h0=-1.0)


def entity(scene, entity_id: str):
    (found,) = [entity for entity in scene.entities if entity.id == entity_id]
    return found


def test_a_fast_run_records_the_foxglove_channels_beside_the_wire_ones(tmp_path) -> None:
    compiled = compile_mission(load_mission(EXAMPLES / "paper_physical.yaml"))
    outputs = run_fast(compiled, tmp_path / "out", plot=False)  # the log is read, not the figure
    messages = decoded_messages(outputs.mcap_path)
    schemas = {topic: {name for name, _ in entries} for topic, entries in messages.items()}
    assert schemas["/scene"] == {"foxglove.SceneUpdate"}
    assert schemas["/tf"] == {"foxglove.FrameTransforms"}
    assert schemas["/status"] == {"eventstl.status"}
    # verify still reads its own channels from the same file
    run = read_run(outputs.mcap_path)
    assert set(run.states) == {"r1", "r2"}
    # one transform per logged robot state, each the pose the state reports
    transforms = [message.transforms[0] for _, message in messages["/tf"]]
    assert len(transforms) == sum(len(states) for states in run.states.values())
    last_r1 = [transform for transform in transforms if transform.child_frame_id == "r1"][-1]
    assert last_r1.parent_frame_id == "world"
    assert last_r1.translation.x == pytest.approx(run.states["r1"][-1].x)
    assert last_r1.translation.y == pytest.approx(run.states["r1"][-1].y)
    # the robots' bodies ride on their frames; the goal disks sit in the world
    _, last_scene = messages["/scene"][-1]
    body = entity(last_scene, "robot/r1")
    assert body.frame_id == "r1" and body.frame_locked
    assert body.cylinders[0].size.x == pytest.approx(2 * CREATE2_BODY_RADIUS_M)
    goal = entity(last_scene, "prop/psi1/0")
    assert goal.frame_id == "world"
    assert (goal.cylinders[0].pose.position.x, goal.cylinders[0].pose.position.y) == (-2, 1)
    assert goal.cylinders[0].size.x == pytest.approx(1.0)
    # every item was met in this run, and the last scene and status say so
    assert goal.cylinders[0].color.g > goal.cylinders[0].color.r
    statuses = [message for _, message in messages["/status"]]
    for status in statuses:
        jsonschema.validate(status, STATUS_SCHEMA)
    assert statuses[-1]["props"]["psi1"] == "met"
    assert statuses[0]["props"]["psi1"] == "active"
    assert statuses[-1]["events"] == {"alarm": True}
    # r1 reached psi1's goal (h > 0) and left it for psi3's after the alarm
    assert max(status["h"]["psi1"] for status in statuses) > 0 > statuses[0]["h"]["psi1"]
    assert statuses[-1]["h"]["psi1"] < 0


def test_goal_half_plane_and_separation_are_coloured_by_state(tmp_path, compiled) -> None:
    feed = SceneFeed(compiled)
    path = tmp_path / "run.mcap"
    with FoxgloveTee(feed, RunRecorder(path)) as log:
        log.write(MISSION_TOPIC, mission_payload_of(compiled), 1_000_000_000)
        active = [activation("goal", "goal", "r1", 5.0), activation("right", "right", "r2", 10.0),
                  activation("apart", "apart", "r1", 10.0),
                  activation("apart", "apart", "r2", 10.0)]
        log.write(PLAN_TOPIC, plan_payload(1.0, 1, [0, 0, 0], [1, 0, 0], active), 2_000_000_000)
        # r1 reaches its goal; r2 stays right of x = 1.5 but comes within 0.5 m of r1
        log.write(robot_state_topic("r1"), robot_state_payload(2.0, 1.2, 0.0, 0.0, "ok", 0.9),
                  3_000_000_000)
        log.write(robot_state_topic("r2"), robot_state_payload(2.0, 1.6, 0.0, 0.0, "ok", 0.9),
                  3_000_000_000)
        log.write(PLAN_TOPIC, plan_payload(2.1, 2, [0, 0, 0], [1, 0, 0], active), 3_100_000_000)
        # the goal is dropped from the plan: its outcome stays shown
        log.write(PLAN_TOPIC, plan_payload(2.2, 3, [1, 0, 0], [1, 0, 0], active[1:]),
                  3_200_000_000)
        log.write(EVENTS_TOPIC, events_payload(2.3, {"alarm": True}), 3_300_000_000)
        log.write(FEEDBACK_TOPIC, feedback_payload(2.3, FeedbackKind.SPEC_VIOLATED, ["apart"],
                                                   "r1 and r2 came too close"), 3_300_000_000)
    messages = decoded_messages(path)
    scenes = [scene for _, scene in messages["/scene"]]
    first, reached, dropped = scenes[1], scenes[2], scenes[3]

    def rgba(scene, entity_id, primitive="cylinders"):
        colour = getattr(entity(scene, entity_id), primitive)[0].color
        return colour.r, colour.g, colour.b

    blue, green, red = (0.15, 0.45, 0.95), (0.1, 0.75, 0.25), (0.9, 0.15, 0.1)
    assert rgba(first, "prop/goal/0") == pytest.approx(blue)
    assert rgba(reached, "prop/goal/0") == pytest.approx(green)
    assert rgba(dropped, "prop/goal/0") == pytest.approx(green)
    # the half-plane x > 1.5: a box from x = 1.5 to the scene's edge, active, then held
    plane = entity(first, "prop/right/0").cubes[0]
    left_edge = plane.pose.position.x - plane.size.x / 2
    assert left_edge == pytest.approx(1.5)
    assert rgba(first, "prop/right/0", "cubes") == pytest.approx(blue)
    assert rgba(reached, "prop/right/0", "cubes") == pytest.approx(blue)
    # the separation is a line between the robots, red once they are 0.4 m apart
    line = entity(reached, "prop/apart/0").lines[0]
    assert [(point.x, point.y) for point in line.points] == [(1.2, 0.0), (1.6, 0.0)]
    assert (line.color.r, line.color.g, line.color.b) == pytest.approx(red)
    assert "0.40 m" in entity(reached, "prop/apart/0").texts[0].text
    statuses = [message for _, message in messages["/status"]]
    assert [status["props"]["goal"] for status in statuses] == ["active", "met", "met"]
    assert [status["active"] for status in statuses] == ["goal, right, apart"] * 2 + [
        "right, apart"]
    assert [status["events_on"] for status in statuses] == ["", "", ""]
    assert statuses[1]["min_h_active"] == pytest.approx(-0.1)
    assert statuses[1]["props"]["apart"] == "violated"
    assert statuses[1]["h"]["apart"] == pytest.approx(-0.1)
    ((_, log_message),) = messages["/log"]
    assert log_message.level == 4  # ERROR
    assert "apart" in log_message.message and "too close" in log_message.message
    assert (log_message.timestamp.seconds, log_message.timestamp.nanos) == (3, 300_000_000)


def test_a_separation_line_is_drawn_only_while_its_robots_are_near_its_bound(
        tmp_path, compiled) -> None:
    """A 32-robot team has 496 pairs: only those within SEPARATION_SHOWN_M of the bound get a
    line, and a line whose robots part is sent empty once, so Foxglove drops it."""
    path = tmp_path / "run.mcap"
    active = [activation("apart", "apart", "r1", 10.0), activation("apart", "apart", "r2", 10.0)]
    bound_m = 0.5
    r2_xs = [bound_m + SEPARATION_SHOWN_M + 0.5, bound_m + SEPARATION_SHOWN_M - 0.1, 3.0, 3.0]
    with FoxgloveTee(SceneFeed(compiled), RunRecorder(path)) as log:
        log.write(MISSION_TOPIC, mission_payload_of(compiled), 1_000_000_000)
        for step, r2_x in enumerate(r2_xs, start=1):
            log_ns = (1 + step) * 1_000_000_000
            log.write(robot_state_topic("r2"),
                      robot_state_payload(step, r2_x, 0.0, 0.0, "ok", 0.9), log_ns)
            log.write(PLAN_TOPIC, plan_payload(step, 1, [0, 0, 0], [0, 0, 0], active), log_ns)
    messages = decoded_messages(path)
    far, near, parted, gone = (
        [found for found in scene.entities if found.id == "prop/apart/0"]
        for _, scene in messages["/scene"][1:])
    assert far == [] and gone == []  # never drawn, or already cleared: not sent
    assert len(near[0].lines) == 1
    assert near[0].lines[0].points[1].x == pytest.approx(r2_xs[1])
    assert not parted[0].lines and not parted[0].texts  # clears the line drawn before
    # the status still judges the pair, near or far
    statuses = [status for _, status in messages["/status"]]
    assert [status["h"]["apart"] for status in statuses] == pytest.approx(
        [r2_x - bound_m for r2_x in r2_xs])


def test_without_an_activation_a_proposition_is_inactive(compiled) -> None:
    feed = SceneFeed(compiled)
    feed.observe("mission", mission_payload_of(compiled), 0)
    for prop in compiled.abstraction.propositions:
        assert feed.state(prop, 1.0) is RegionState.INACTIVE


def test_a_reach_deadline_passed_unmet_is_violated(compiled) -> None:
    feed = SceneFeed(compiled)
    feed.observe("plan", plan_payload(6.0, 1, [0, 0, 0], [1, 0, 0],
                                      [activation("goal", "goal", "r1", 5.0)]), 0)
    assert feed.state(compiled.abstraction.proposition("goal"), 6.0) is RegionState.VIOLATED


@pytest.mark.parametrize(("text", "address"), [
    ("8765", ("127.0.0.1", 8765)), ("0.0.0.0:9000", ("0.0.0.0", 9000)),
    ("[::1]:8765", ("::1", 8765)), ("localhost:0", ("localhost", 0)),
])
def test_foxglove_addresses(text, address) -> None:
    assert parse_address(text) == address


@pytest.mark.parametrize("text", ["", "host:", "host:http", "99999", ":-1"])
def test_bad_foxglove_addresses_are_refused(text) -> None:
    with pytest.raises(MissionError, match=r"\[HOST:\]PORT"):
        parse_address(text)


def _receive_json(websocket, op: str, timeout_s: float = 10.0) -> dict:
    deadline = time.monotonic() + timeout_s
    while True:
        message = websocket.recv(timeout=max(deadline - time.monotonic(), 0.01))
        if isinstance(message, str) and json.loads(message)["op"] == op:
            return json.loads(message)


def _receive_data(websocket, subscription_id: int, timeout_s: float = 10.0) -> bytes:
    """The payload of the next messageData frame (opcode 1) for `subscription_id`."""
    deadline = time.monotonic() + timeout_s
    while True:
        message = websocket.recv(timeout=max(deadline - time.monotonic(), 0.01))
        if isinstance(message, bytes) and message[0] == 1:
            (subscription,) = struct.unpack_from("<I", message, 1)
            if subscription == subscription_id:
                return message[13:]


def test_the_live_server_advertises_and_streams_the_same_channels(compiled) -> None:
    live = FoxgloveLive("127.0.0.1", 0)
    with FoxgloveTee(SceneFeed(compiled), live=live) as log:
        log.write(MISSION_TOPIC, mission_payload_of(compiled), 1_000_000_000)
        log.write(robot_state_topic("r1"), robot_state_payload(0.5, 0.2, 0.1, 0.3, "ok", 0.9))
        # foxglove-sdk's server speaks the Foxglove WebSocket protocol under its current name,
        # foxglove.sdk.v1 (the same messages as foxglove.websocket.v1)
        with connect(live.url, subprotocols=["foxglove.sdk.v1"]) as websocket:
            assert websocket.subprotocol == "foxglove.sdk.v1"
            assert _receive_json(websocket, "serverInfo")["name"] == "eventstl"
            channels = {}
            while not {"/scene", "/tf", "/mission", "/robots/r1/state"} <= set(channels):
                advertised = _receive_json(websocket, "advertise")["channels"]
                channels.update({channel["topic"]: channel for channel in advertised})
            assert channels["/scene"]["schemaName"] == "foxglove.SceneUpdate"
            assert channels["/tf"]["schemaName"] == "foxglove.FrameTransforms"
            assert channels["/mission"]["encoding"] == "json"
            websocket.send(json.dumps({"op": "subscribe", "subscriptions": [
                {"id": 7, "channelId": channels["/scene"]["id"]}]}))
            data = b""
            deadline = time.monotonic() + 10.0
            while not data and time.monotonic() < deadline:
                # subscribing takes effect asynchronously: keep planning until a scene arrives
                log.write(PLAN_TOPIC, plan_payload(1.0, 1, [0, 0, 0], [1, 0, 0],
                                                   [activation("goal", "goal", "r1", 5.0)]))
                try:
                    data = _receive_data(websocket, 7, timeout_s=0.5)
                except TimeoutError:
                    continue
    channel = channels["/scene"]
    schema = Schema(id=1, name=channel["schemaName"], encoding=channel["schemaEncoding"],
                    data=base64.b64decode(channel["schema"]))
    scene = DecoderFactory().decoder_for("protobuf", schema)(data)
    assert {item.id for item in scene.entities} >= {"robot/r1", "robot/r2", "prop/goal/0"}


def test_base_serves_foxglove_live_and_records_the_same_channels(tmp_path, free_port) -> None:
    mission = tmp_path / "m.yaml"
    mission.write_text(MISSION)
    record = tmp_path / "run.mcap"
    process = subprocess.Popen(
        [sys.executable, "-m", "eventstl", "base", str(mission), "--listen",
         f"tcp/127.0.0.1:{free_port}", "--foxglove", "127.0.0.1:0", "--record", str(record),
         "--duration", "60"],
        stderr=subprocess.PIPE, text=True)
    lines: list[str] = []
    urls: queue.Queue[str | None] = queue.Queue()

    def read_stderr() -> None:
        # Read all of it: a full pipe would block the base's logging, and the base with it.
        for line in process.stderr:
            lines.append(line)
            match = re.search(r"Foxglove live on (ws://\S+)", line)
            if match:
                urls.put(match[1])
        urls.put(None)

    reader = threading.Thread(target=read_stderr, daemon=True)
    reader.start()
    try:
        url = urls.get(timeout=60)
        assert url is not None, f"base printed no Foxglove URL: {''.join(lines)}"
        with connect(url, subprotocols=["foxglove.sdk.v1"]) as websocket:
            channels = {}
            while not {"/scene", "/plan", "/status"} <= set(channels):
                advertised = _receive_json(websocket, "advertise")["channels"]
                channels.update({channel["topic"]: channel for channel in advertised})
            websocket.send(json.dumps({"op": "subscribe", "subscriptions": [
                {"id": 1, "channelId": channels["/status"]["id"]}]}))
            status = json.loads(_receive_data(websocket, 1))
        jsonschema.validate(status, STATUS_SCHEMA)
        assert set(status["props"]) == {"goal", "right", "apart"}
    finally:
        process.send_signal(signal.SIGINT)
        process.wait(timeout=30)
        reader.join(timeout=10)
    assert process.returncode == 0, "".join(lines)
    topics = set(decoded_messages(record))
    assert {"/mission", "/plan", "/scene", "/status"} <= topics


def test_base_refuses_a_bad_foxglove_address_before_starting(tmp_path, capsys) -> None:
    mission = tmp_path / "m.yaml"
    mission.write_text(MISSION)
    assert main(["base", str(mission), "--foxglove", "localhost:http"]) == 2
    assert "--foxglove 'localhost:http': expected [HOST:]PORT" in capsys.readouterr().err


def test_the_shipped_layout_shows_channels_and_fields_a_run_has(tmp_path) -> None:
    layout = json.loads((Path(__file__).resolve().parent.parent / "deploy"
                         / "foxglove-layout.json").read_text())
    panels = {panel_id.split("!")[0] for panel_id in layout["configById"]}
    assert panels == {"3D", "Plot", "StateTransitions", "RosOut"}
    config = layout["configById"]
    assert config["3D!eventstl-scene"]["followTf"] == "world"
    assert set(config["3D!eventstl-scene"]["topics"]) == {"/scene"}
    assert config["RosOut!eventstl-feedback"]["topicToRender"] == "/log"
    paths = [series["value"] for panel in config.values() for series in panel.get("paths", [])]
    assert paths, "the plot and state-transition panels show something"
    for path in paths:
        topic, _, field = path.partition(".")
        assert topic == "/status" and field in STATUS_SCHEMA["required"], path

    def panel_ids(node):
        return [node] if isinstance(node, str) else [*panel_ids(node["first"]),
                                                     *panel_ids(node["second"])]

    assert sorted(panel_ids(layout["layout"])) == sorted(config)


def test_a_failing_scene_leaves_the_run_log_whole(tmp_path, compiled, monkeypatch,
                                                  caplog) -> None:
    feed = SceneFeed(compiled)

    def broken(*_args, **_kwargs):
        raise ZeroDivisionError("a shape the scene does not expect")

    monkeypatch.setattr(feed, "observe", broken)
    path = tmp_path / "run.mcap"
    with FoxgloveTee(feed, RunRecorder(path)) as log:
        log.write(MISSION_TOPIC, mission_payload_of(compiled), 1_000_000_000)
        log.write(PLAN_TOPIC, plan_payload(1.0, 1, [0, 0, 0], [1, 0, 0], []), 2_000_000_000)
    run = read_run(path)
    assert len(run.plans) == 1
    assert set(decoded_messages(path)) == {"/mission", "/plan"}
    assert "the Foxglove scene failed on a mission payload" in caplog.text

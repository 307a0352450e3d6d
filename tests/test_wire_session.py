"""Zenoh sessions from eventstl.wire.session, over a real router on a free 127.0.0.1 port."""

from __future__ import annotations

import json
import threading

import pytest

from eventstl.spec.errors import MissionError
from eventstl.wire import keys as wire_keys
from eventstl.wire.keys import FleetKeys
from eventstl.wire.messages import BadPayload, DropCounter, estop_payload, robot_state_payload
from eventstl.wire.session import (
    ZenohUnavailable,
    declare_json_subscriber,
    open_session,
    put_json,
    session_config,
)


def test_client_config_waits_for_its_router_and_scouting_is_off():
    config = session_config("client", connect="tcp/127.0.0.1:1")
    connect = json.loads(config.get_json("connect"))
    assert connect["endpoints"] == ["tcp/127.0.0.1:1"]
    assert connect["timeout_ms"] == -1
    assert connect["exit_on_failure"] is False
    assert json.loads(config.get_json("scouting/multicast/enabled")) is False
    assert json.loads(config.get_json("mode")) == "client"


def test_defaults_are_the_documented_endpoint():
    client = session_config("client")
    assert json.loads(client.get_json("connect/endpoints")) == [wire_keys.DEFAULT_ENDPOINT]
    router = session_config("router")
    assert json.loads(router.get_json("listen/endpoints")) == [wire_keys.DEFAULT_ENDPOINT]


def test_lease_option_sets_the_link_lease():
    config = session_config("peer", connect="tcp/127.0.0.1:1", lease_ms=1000)
    assert json.loads(config.get_json("transport/link/tx/lease")) == 1000


def test_config_file_wins_over_arguments(tmp_path):
    path = tmp_path / "zenoh.json5"
    path.write_text('{mode: "peer", connect: {endpoints: ["tcp/127.0.0.1:9"]}}')
    config = session_config("client", connect="tcp/127.0.0.1:1", config_file=path)
    assert json.loads(config.get_json("mode")) == "peer"
    assert json.loads(config.get_json("connect/endpoints")) == ["tcp/127.0.0.1:9"]


def test_bad_settings_are_mission_errors_without_rust_locations(tmp_path):
    with pytest.raises(MissionError) as caught:
        session_config("client", connect="not-an-endpoint")
    assert "not-an-endpoint" in caught.value.message and ".rs:" not in caught.value.message
    with pytest.raises(MissionError):
        session_config("satellite")
    broken = tmp_path / "broken.json5"
    broken.write_text("{mode: ")
    with pytest.raises(MissionError) as caught:
        session_config(config_file=broken)
    assert caught.value.path == str(broken)


def test_client_with_a_timeout_and_no_router_is_unavailable(free_port):
    with pytest.raises(ZenohUnavailable):
        open_session("client", connect=f"tcp/127.0.0.1:{free_port}", connect_timeout_s=0.3)


def test_second_router_on_a_busy_port_is_unavailable(zenoh_router):
    with pytest.raises(ZenohUnavailable) as caught:
        open_session("router", listen=zenoh_router.endpoint)
    assert "in use" in str(caught.value)


def test_json_put_reaches_a_subscriber_and_bad_payloads_are_counted(
    zenoh_client, wait_until
):
    keys = FleetKeys("t")
    publisher, subscriber_session = zenoh_client(), zenoh_client()
    received: list[tuple[str, dict]] = []
    lock = threading.Lock()
    drops = DropCounter()

    def on_state(key: str, payload: dict) -> None:
        with lock:
            received.append((key, payload))

    subscriber = declare_json_subscriber(
        subscriber_session, keys.any_robot_state, "robot_state", on_state, drops
    )
    state = robot_state_payload(1.5, 0.1, -0.2, 3.0, "run", 0.8)
    # A subscriber declared a moment ago may not be routed yet: repeat until one arrives.
    assert wait_until(lambda: put_json(publisher, keys.robot_state("r1"), "robot_state", state)
                      or received, timeout_s=10.0)
    publisher.put(keys.robot_state("r2"), b"\x00garbage")
    publisher.put(keys.robot_state("r2"), json.dumps({"v": 1, "t": 0.0}))
    assert wait_until(lambda: drops.total == 2)
    with lock:
        assert all(item == (keys.robot_state("r1"), state) for item in received)
    record = drops.snapshot()[keys.robot_state("r2")]
    assert record.count == 2 and "missing field 'x'" in record.last_reason
    subscriber.undeclare()


def test_peer_sessions_talk_through_the_router(zenoh_router, wait_until):
    keys = FleetKeys()
    got: list[dict] = []
    with open_session("peer", connect=zenoh_router.endpoint) as listener, open_session(
        "peer", connect=zenoh_router.endpoint
    ) as talker:
        listener.declare_subscriber(
            keys.estop, lambda sample: got.append(json.loads(sample.payload.to_bytes()))
        )
        assert wait_until(lambda: put_json(talker, keys.estop, "estop", estop_payload(True))
                          or got)
    assert got[0] == {"v": 1, "stop": True}


def test_put_json_refuses_a_malformed_payload(zenoh_client):
    with pytest.raises(BadPayload):
        put_json(zenoh_client(), FleetKeys().estop, "estop", {"v": 1, "stop": "yes"})

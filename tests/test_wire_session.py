"""Zenoh sessions from eventstl.wire.session, over a real router on a free 127.0.0.1 port."""

from __future__ import annotations

import json
import threading
import time

import msgspec
import pytest

from eventstl.spec.errors import MissionError
from eventstl.spec.mission import parse_mission_text
from eventstl.wire import keys as wire_keys
from eventstl.wire.keys import FleetKeys
from eventstl.wire.messages import (
    BadPayload,
    DropCounter,
    encode,
    estop_payload,
    robot_state_payload,
)
from eventstl.wire.mission import mission_payload
from eventstl.wire.session import (
    ZenohUnavailable,
    declare_json_subscriber,
    fetch_mission,
    open_client,
    open_session,
    put_json,
    query_mission,
    session_config,
)

MISSION_KEYS = FleetKeys("session-test")
MISSION = parse_mission_text("""\
name: session-test
robots:
  r1: {model: create2, start: [0.5, 0.0, 0.0]}
spec: |
  F[0,10] dist(r1, [2, 0]) < 0.5
""", "session-test.yaml")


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


def test_arguments_given_overlay_the_config_file_and_defaults_do_not(tmp_path):
    path = tmp_path / "zenoh.json5"
    path.write_text('{mode: "peer", connect: {endpoints: ["tcp/127.0.0.1:9"]}, '
                    'listen: {endpoints: ["tcp/127.0.0.1:8"]}}')
    config = session_config("client", connect="tcp/127.0.0.1:1", config_file=path, lease_ms=500)
    assert json.loads(config.get_json("mode")) == "peer"  # the file's
    assert json.loads(config.get_json("connect/endpoints")) == ["tcp/127.0.0.1:1"]  # the flag's
    assert json.loads(config.get_json("listen/endpoints")) == ["tcp/127.0.0.1:8"]  # kept
    assert json.loads(config.get_json("transport/link/tx/lease")) == 500
    untouched = session_config("client", config_file=path)  # no default endpoint over the file's
    assert json.loads(untouched.get_json("connect/endpoints")) == ["tcp/127.0.0.1:9"]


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


def test_open_client_is_none_without_a_router_and_a_session_with_one(free_port, zenoh_router,
                                                                     wait_until):
    assert open_client(f"tcp/127.0.0.1:{free_port}", 0.3) is None
    session = open_client(zenoh_router.endpoint, 10.0)
    assert session is not None
    with session:
        seen: list[bytes] = []
        zenoh_router.session.declare_subscriber("test/open-client",
                                                lambda sample: seen.append(
                                                    sample.payload.to_bytes()))
        assert wait_until(lambda: session.put("test/open-client", b"hi") or seen)
    assert seen[0] == b"hi"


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
        put_json(zenoh_client(), FleetKeys().estop, "estop",
                 msgspec.structs.replace(estop_payload(True), stop="yes"))


# --- asking the base station for its mission -------------------------------------------------


def _serve(session, data: bytes):
    return session.declare_queryable(
        MISSION_KEYS.mission, lambda query: query.reply(MISSION_KEYS.mission, data))


def test_query_mission_returns_the_served_payload_with_its_t0(zenoh_router, zenoh_client):
    t0_ns = time.time_ns()
    _serve(zenoh_router.session, encode("mission", mission_payload(MISSION, (), t0_ns, 20.0)))
    payload = query_mission(zenoh_client(), MISSION_KEYS)
    assert payload is not None
    assert payload.t0 == t0_ns and payload.source == MISSION.source_text


def test_query_mission_without_a_base_station_is_none(zenoh_client):
    assert query_mission(zenoh_client(), MISSION_KEYS) is None


def test_a_malformed_mission_payload_is_a_mission_error(zenoh_router, zenoh_client):
    _serve(zenoh_router.session, b'{"v": 1, "name": 3}')
    with pytest.raises(MissionError, match=f"mission on {MISSION_KEYS.mission} is malformed"):
        query_mission(zenoh_client(), MISSION_KEYS)


def test_fetch_mission_says_it_waits_and_gives_up_when_stopped(zenoh_client):
    stop = threading.Event()
    waits: list[bool] = []

    def on_wait() -> None:
        waits.append(True)
        stop.set()

    assert fetch_mission(zenoh_client(), MISSION_KEYS, stop, on_wait=on_wait) is None
    assert waits == [True]


def test_fetch_mission_gives_up_after_its_timeout(zenoh_client):
    assert fetch_mission(zenoh_client(), MISSION_KEYS, timeout_s=0.5) is None


def test_fetch_mission_asks_about_once_a_second_when_queries_come_back_unanswered(
        zenoh_router, zenoh_client):
    """A router whose fleet has no base station ends each query at once (as with a wrong
    `--fleet`): fetch_mission must still ask only about once a second, not spin."""
    queries: list[float] = []
    queryable = zenoh_router.session.declare_queryable(
        MISSION_KEYS.mission, lambda _query: queries.append(time.monotonic()))
    stop = threading.Event()
    fetcher = threading.Thread(target=fetch_mission, args=(zenoh_client(), MISSION_KEYS, stop),
                               daemon=True)
    try:
        fetcher.start()
        time.sleep(2.0)
    finally:
        stop.set()
        fetcher.join(timeout=10)
        queryable.undeclare()
    assert not fetcher.is_alive()
    assert 1 <= len(queries) <= 4, f"{len(queries)} mission queries in 2 s"


def test_fetch_mission_gets_a_mission_served_after_it_started_asking(zenoh_router,
                                                                     zenoh_client):
    answers: list[dict | None] = []
    fetcher = threading.Thread(
        target=lambda: answers.append(fetch_mission(zenoh_client(), MISSION_KEYS,
                                                    timeout_s=30.0)),
        daemon=True)
    fetcher.start()
    time.sleep(0.3)
    _serve(zenoh_router.session, encode("mission", mission_payload(MISSION, (), 7, 20.0)))
    fetcher.join(timeout=30)
    assert [answer.t0 for answer in answers] == [7]

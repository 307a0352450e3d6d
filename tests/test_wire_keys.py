"""Key expressions of the wire table, and ids refused as key chunks."""

from __future__ import annotations

import pytest
import zenoh

from eventstl.spec.errors import MissionError
from eventstl.wire.keys import FleetKeys, check_chunk


def test_every_wire_table_key_of_the_default_fleet():
    keys = FleetKeys()
    assert keys.mission == "eventstl/default/mission"
    assert keys.event("alarm") == "eventstl/default/event/alarm"
    assert keys.events == "eventstl/default/events"
    assert keys.plan == "eventstl/default/plan"
    assert keys.robot_state("r1") == "eventstl/default/robot/r1/state"
    assert keys.mocap("r2") == "eventstl/default/mocap/r2"
    assert keys.feedback == "eventstl/default/feedback"
    assert keys.estop == "eventstl/default/estop"
    assert keys.estop_state == "eventstl/default/estop/state"
    assert keys.robot_feedback("r1") == "eventstl/default/robot/r1/feedback"
    assert keys.alive("robot", "r1") == "eventstl/default/alive/robot/r1"


def test_fleet_name_is_the_second_chunk():
    assert FleetKeys("lab-2").robot_state("r1") == "eventstl/lab-2/robot/r1/state"


def test_wildcards_match_exactly_their_family():
    keys = FleetKeys("lab")
    state_pattern = zenoh.KeyExpr(keys.any_robot_state)
    assert state_pattern.intersects(zenoh.KeyExpr(keys.robot_state("r7")))
    assert not state_pattern.intersects(zenoh.KeyExpr(FleetKeys("other").robot_state("r7")))
    assert not state_pattern.intersects(zenoh.KeyExpr(keys.mocap("r7")))
    assert zenoh.KeyExpr(keys.any_event).intersects(zenoh.KeyExpr(keys.event("alarm")))
    assert not zenoh.KeyExpr(keys.any_event).intersects(zenoh.KeyExpr(keys.events))
    assert zenoh.KeyExpr(keys.any_alive("robot")).intersects(
        zenoh.KeyExpr(keys.alive("robot", "r1")))
    assert zenoh.KeyExpr(keys.any_mocap).intersects(zenoh.KeyExpr(keys.mocap("r1")))
    # an operator's estop command key covers neither the base's broadcast nor the reverse
    assert not zenoh.KeyExpr(keys.estop).intersects(zenoh.KeyExpr(keys.estop_state))
    feedback = zenoh.KeyExpr(keys.any_robot_feedback)
    assert feedback.intersects(zenoh.KeyExpr(keys.robot_feedback("r7")))
    assert not feedback.intersects(zenoh.KeyExpr(keys.robot_state("r7")))
    assert not zenoh.KeyExpr(keys.any_robot_state).intersects(zenoh.KeyExpr(
        keys.robot_feedback("r7")))


def test_every_built_key_is_a_canonical_zenoh_key():
    keys = FleetKeys("f")
    built = [keys.mission, keys.event("e"), keys.any_event, keys.events, keys.plan,
             keys.robot_state("r"), keys.any_robot_state, keys.mocap("r"), keys.any_mocap,
             keys.feedback, keys.estop, keys.alive("base", "b"), keys.any_alive("robot"),
             keys.robot_feedback("r"), keys.any_robot_feedback, keys.estop_state]
    for key in built:
        assert str(zenoh.KeyExpr(key)) == key


def test_chunk_after_names_the_robot_event_or_node():
    keys = FleetKeys()
    assert keys.chunk_after(keys.robot_state("r3"), "robot") == "r3"
    assert keys.chunk_after(keys.event("alarm"), "event") == "alarm"
    assert keys.chunk_after(keys.alive("robot", "r9"), "alive/robot") == "r9"
    assert keys.chunk_after(FleetKeys("x").robot_state("r3"), "robot") is None
    assert keys.chunk_after(keys.plan, "robot") is None


@pytest.mark.parametrize("bad", ["", "a/b", "r*", "r?", "r#1", "$r", "**"])
def test_ids_that_cannot_be_key_chunks_are_refused_with_the_reason(bad):
    with pytest.raises(MissionError) as caught:
        FleetKeys().robot_state(bad)
    assert "robot id" in caught.value.message
    with pytest.raises(MissionError):
        FleetKeys(bad)
    with pytest.raises(MissionError):
        FleetKeys().event(bad)


def test_refusal_names_the_offending_characters():
    with pytest.raises(MissionError) as caught:
        check_chunk("a/b*", "event name")
    assert "'/'" in caught.value.message and "'*'" in caught.value.message


def test_non_strings_are_refused():
    with pytest.raises(MissionError):
        check_chunk(7, "robot id")  # type: ignore[arg-type]


def test_ordinary_ids_pass_unchanged():
    for good in ["r1", "robot-2", "alarm_on", "Ünïcode", "a.b"]:
        assert check_chunk(good) == good


def test_robot_tokens_carry_the_session_and_the_wildcard_matches_with_or_without():
    keys = FleetKeys()
    token = keys.alive("robot", "r1", "ab12")
    assert token == "eventstl/default/alive/robot/r1/ab12"
    assert keys.alive_session(token, "robot") == ("r1", "ab12")
    assert keys.alive_session(keys.alive("robot", "r1"), "robot") == ("r1", "")
    assert keys.alive_session(keys.alive("base", "b"), "robot") == (None, "")
    for key in (token, keys.alive("robot", "r1")):
        assert zenoh.KeyExpr(keys.any_alive("robot")).intersects(zenoh.KeyExpr(key))
    with pytest.raises(MissionError):
        keys.alive("robot", "r1", "a/b")

"""Payloads of every kind round-trip; every malformed variant is a BadPayload with a reason.

The `jsonschema` library is the independent oracle: the schemas msgspec writes for the
structs must be valid draft 2020-12 schemas and agree with `decode` on which payloads are valid.
"""

from __future__ import annotations

import copy
import json
import math
import threading
from pathlib import Path

import jsonschema
import msgspec
import pytest

from eventstl.activation import Activation
from eventstl.feedback import FeedbackKind
from eventstl.spec.abstraction import HOLD, REACH, abstract
from eventstl.spec.ast import (
    Always,
    Conj,
    Dist,
    Eventually,
    Item,
    Mission,
    Num,
    Point,
    Pos,
    Predicate,
    RobotPos,
    RobotSpec,
    SimSettings,
    Spec,
)
from eventstl.spec.mission import load_mission, parse_mission_text
from eventstl.wire.messages import (
    KINDS,
    OTHER_KEYS,
    SCHEMAS,
    BadPayload,
    DropCounter,
    activation_from_payload,
    activation_to_payload,
    decode,
    encode,
    estop_payload,
    estop_state_payload,
    event_payload,
    events_payload,
    feedback_payload,
    mocap_payload,
    plan_activations,
    plan_payload,
    robot_state_payload,
    set_pose_payload,
    truth_payload,
)
from eventstl.wire.mission import PlanBounds, mission_from_payload, mission_payload

SOURCE = "name: tiny\nrobots:\n  r1: {model: create2, start: [0, 0, 0]}\nspec: |\n  F[0,5] dist(r1, [1, 0]) < 0.5\n"  # noqa: E501


def _tiny_mission() -> Mission:
    predicate = Predicate(
        lhs=Dist(RobotPos("r1"), Point(1.0, 0.0)), op="<", rhs=Num(0.5), negated=False,
        text="dist(r1, [1, 0]) < 0.5", pos=Pos(5, 10),
    )
    item = Item("psi1", Eventually(Conj((predicate,)), 0.0, 5.0, Pos(5, 3)),
                "F[0,5] dist(r1, [1, 0]) < 0.5", Pos(5, 3))
    separation = Predicate(
        lhs=Dist(RobotPos("r1"), RobotPos("r2")), op=">", rhs=Num(0.3), negated=False,
        text="dist(r1, r2) > 0.3", pos=Pos(6, 12),
    )
    apart = Item("apart", Always(Conj((separation,)), 0.0, math.inf, Pos(6, 10)),
                 "G dist(r1, r2) > 0.3", Pos(6, 3))
    return Mission(
        name="tiny",
        events=("alarm",),
        robots=(
            RobotSpec("r1", "create2", (0.0, 0.0, 0.0), None),
            RobotSpec("r2", "holonomic", (1.0, 2.0, 0.5), (0.6, 0.6, 0.5)),
        ),
        spec=Spec((item, apart)),
        sim=SimSettings(duration_s=10.0, rate_hz=10.0, events=()),
        source_path="tiny.yaml",
        source_text=SOURCE,
    )


ACTIVATIONS = (
    Activation("psi1", "psi1", "r1", 0.0, 0.0, 5.0, -1.0),
    Activation("apart#0", "apart", "r2", 2.5, 0.0, math.inf, 0.2),
)


def _examples() -> dict[str, msgspec.Struct]:
    mission = _tiny_mission()
    return {
        "event": event_payload(True),
        "events": events_payload(3.5, {"alarm": True, "door": False}),
        "plan": plan_payload(4.0, 7, (3, 0), (5, 1), ACTIVATIONS),
        "robot_state": robot_state_payload(
            1.25, 0.5, -0.25, 3.1, "run", 0.75,
            [feedback_payload(1.0, FeedbackKind.DEADLOCK, ["psi1"], "r1 is stuck", ["r1"])],
            session_id="a1b2c3"),
        "mocap": mocap_payload(1.0, 2.0, 3.0, -1.0),
        "set_pose": set_pose_payload(1.2, -0.35, 1.57),
        "truth": truth_payload(1.0, 2.0, 3.0, -1.0),
        "feedback": feedback_payload(2.0, FeedbackKind.QP_INFEASIBLE, ["psi1"],
                                     "r1 cannot reach [1, 0]"),
        "estop": estop_payload(False, by="operator"),
        "estop_state": estop_state_payload(True, 3, 1_700_000_000_000_000_000, "operator"),
        "mission": mission_payload(mission, abstract(mission).propositions,
                                   1_700_000_000_123_456_789, 10.0),
    }


EXAMPLES = _examples()


def _data(kind: str) -> dict:
    """The example of `kind` as the JSON data a sender puts (a fresh copy to change)."""
    return json.loads(encode(kind, EXAMPLES[kind]))


def _oracle_accepts(kind: str, payload: object) -> bool:
    return jsonschema.Draft202012Validator(SCHEMAS[kind]).is_valid(payload)


def test_there_is_an_example_and_a_schema_for_every_kind():
    assert set(EXAMPLES) == set(KINDS) == set(SCHEMAS)
    assert set(KINDS) == {"event", "events", "plan", "robot_state", "mocap", "truth", "set_pose",
                          "feedback", "estop", "estop_state", "mission"}


@pytest.mark.parametrize("kind", KINDS)
def test_schemas_are_valid_json_schemas(kind):
    jsonschema.Draft202012Validator.check_schema(SCHEMAS[kind])
    assert SCHEMAS[kind]["title"] == f"eventstl.{kind}"


@pytest.mark.parametrize("kind", KINDS)
def test_every_kind_round_trips_and_carries_the_version(kind):
    payload = EXAMPLES[kind]
    data = encode(kind, payload)
    assert json.loads(data)["v"] == 1
    assert decode(kind, data) == payload
    assert decode(kind, data.decode("utf-8")) == payload
    assert decode(kind, memoryview(data)) == payload
    assert isinstance(decode(kind, data), type(payload))
    assert _oracle_accepts(kind, json.loads(data))


def test_activations_round_trip_through_a_plan_including_an_infinite_end():
    decoded = decode("plan", encode("plan", EXAMPLES["plan"]))
    assert decoded.active[1].b is None
    assert b'"b":null' in encode("plan", decoded)
    assert plan_activations(decoded) == ACTIVATIONS
    assert activation_from_payload(decoded.active[1]).b == math.inf


def test_mission_payload_describes_the_mission():
    payload = _data("mission")
    assert payload["t0"] == 1_700_000_000_123_456_789
    assert payload["source"] == SOURCE
    assert payload["robots"][0] == {"id": "r1", "model": "create2", "start": [0.0, 0.0, 0.0],
                                    "max_speed": None}
    assert payload["robots"][1]["max_speed"] == [0.6, 0.6, 0.5]
    assert payload["items"] == [{"name": "psi1", "text": "F[0,5] dist(r1, [1, 0]) < 0.5"},
                                {"name": "apart", "text": "G dist(r1, r2) > 0.3"}]
    assert payload["propositions"] == [
        {"name": "psi1", "item": "psi1", "kind": REACH, "a": 0.0, "b": 5.0, "robots": ["r1"],
         "predicate": "dist(r1, [1, 0]) < 0.5"},
        {"name": "apart", "item": "apart", "kind": HOLD, "a": 0.0, "b": None,
         "robots": ["r1", "r2"], "predicate": "dist(r1, r2) > 0.3"},
    ]


def test_mission_payload_joins_a_propositions_predicates_with_and():
    mission = parse_mission_text(
        "name: two\nrobots:\n  r1: {model: create2, start: [0, 0, 0]}\nspec: |\n"
        "  both: F[0,5] (dist(r1, [1, 0]) < 0.5 & r1.theta > 1)\n"
        "  keep: G[0,5] (r1.x < 2 & r1.y < 2)\n"
    )
    abstraction = abstract(mission)
    payload = mission_payload(mission, abstraction.propositions, 0, 10.0, abstraction)
    assert [entry.predicate for entry in payload.propositions] == [
        "dist(r1, [1, 0]) < 0.5 & r1.theta > 1", "r1.x < 2", "r1.y < 2"]
    # Without the abstraction the mission is abstracted again, to the same texts.
    assert mission_payload(mission, abstraction.propositions, 0, 10.0) == payload
    assert mission_payload(mission, (), 0, 10.0).propositions == []


def test_a_mission_payload_without_predicate_texts_decodes():
    """Senders built before the field existed leave it out."""
    payload = _data("mission")
    for entry in payload["propositions"]:
        del entry["predicate"]
    decoded = decode("mission", json.dumps(payload))
    assert [entry.predicate for entry in decoded.propositions] == [None, None]
    assert json.loads(encode("mission", decoded)) == payload
    assert _oracle_accepts("mission", payload)


@pytest.mark.parametrize("kind, field", [("robot_state", "session"), ("estop", "by")])
def test_payloads_of_senders_without_the_optional_fields_decode(kind, field):
    """Logs and agents from before the session id (and the operator's name) still verify."""
    payload = {key: value for key, value in _data(kind).items() if key != field}
    decoded = decode(kind, json.dumps(payload))
    assert getattr(decoded, field) is None
    assert json.loads(encode(kind, decoded)) == payload  # None is left out, as before
    assert _oracle_accepts(kind, payload)


@pytest.mark.parametrize("kind, field, value", [("robot_state", "session", 7),
                                                ("estop", "by", 3),
                                                ("estop_state", "since", 1.5)])
def test_optional_fields_of_the_wrong_type_are_refused(kind, field, value):
    payload = {**_data(kind), field: value}
    with pytest.raises(BadPayload, match=field):
        decode(kind, json.dumps(payload))
    with pytest.raises(BadPayload, match=field):
        encode(kind, msgspec.structs.replace(EXAMPLES[kind], **{field: value}))


def test_mission_is_re_parsed_from_the_payload_source():
    mission = mission_from_payload(EXAMPLES["mission"])
    assert mission.name == "tiny" and mission.robot_names == ("r1",)
    assert mission.source_path == "tiny.yaml"
    assert mission.spec.items[0].name == "psi1"


def test_unknown_extra_fields_are_accepted_for_forward_compatibility():
    payload = dict(_data("mocap"), quality=0.9)
    assert decode("mocap", json.dumps(payload)) == EXAMPLES["mocap"]
    state = _data("robot_state")
    state["feedback"][0]["severity"] = "high"  # nested structs too
    assert decode("robot_state", json.dumps(state)) == EXAMPLES["robot_state"]


# --- malformed payloads ----------------------------------------------------------------------

FOREIGN = [
    b"",
    b"{",
    b"not json at all",
    b"\xff\xfe\x00\x01",
    b"\x89PNG\r\n\x1a\n",
    b"\xa2aa\x01ab\x02",  # CBOR
    b"[1, 2, 3]",
    b'"a string"',
    b"null",
    b"42",
    b"[" * 100_000,
]


@pytest.mark.parametrize("kind", KINDS)
@pytest.mark.parametrize("data", FOREIGN)
def test_foreign_bytes_are_bad_payloads(kind, data):
    with pytest.raises(BadPayload) as caught:
        decode(kind, data)
    assert caught.value.kind == kind and caught.value.reason


@pytest.mark.parametrize("kind", KINDS)
@pytest.mark.parametrize("version", [0, 2, "1", 1.5, True, None])
def test_wrong_version_is_refused(kind, version):
    payload = dict(_data(kind), v=version)
    with pytest.raises(BadPayload) as caught:
        decode(kind, json.dumps(payload))
    assert "version" in caught.value.reason
    assert not _oracle_accepts(kind, payload)


@pytest.mark.parametrize("kind", KINDS)
def test_missing_version_is_refused(kind):
    payload = {name: value for name, value in _data(kind).items() if name != "v"}
    with pytest.raises(BadPayload, match="missing field 'v'"):
        decode(kind, json.dumps(payload))


def _field_cases() -> list[tuple[str, str]]:
    return [(kind, name) for kind in KINDS for name in _data(kind)
            if name in SCHEMAS[kind]["required"] and name != "v"]


@pytest.mark.parametrize(("kind", "field"), _field_cases())
def test_every_missing_field_is_named(kind, field):
    payload = {name: value for name, value in _data(kind).items() if name != field}
    with pytest.raises(BadPayload) as caught:
        decode(kind, json.dumps(payload))
    assert caught.value.reason == f"missing field {field!r}"
    assert not _oracle_accepts(kind, payload)


def _wrong_value(value: object) -> object:
    """A JSON value of a type the field never takes."""
    if isinstance(value, str):
        return 12
    if isinstance(value, (dict, list)):
        return "text"
    return {"nested": True}


@pytest.mark.parametrize(("kind", "field"), _field_cases())
def test_every_ill_typed_field_is_named(kind, field):
    payload = _data(kind)
    payload[field] = _wrong_value(payload[field])
    with pytest.raises(BadPayload) as caught:
        decode(kind, json.dumps(payload))
    assert caught.value.reason.startswith(f"field {field!r} must be")
    assert not _oracle_accepts(kind, payload)


@pytest.mark.parametrize(
    ("kind", "change", "reason"),
    [
        ("event", lambda p: p.update(value=1), "field 'value' must be bool, got int"),
        ("estop", lambda p: p.update(stop="true"), "field 'stop' must be bool, got str"),
        ("events", lambda p: p["values"].update(alarm="on"),
         "field 'values[...]' must be bool, got str"),
        ("plan", lambda p: p.update(seq=-1), "field 'seq' must be int >= 0, got -1"),
        ("plan", lambda p: p.update(state=[1.5]), "field 'state[0]' must be int, got float"),
        ("plan", lambda p: p["active"][1].pop("t_int"), "missing field 'active[1].t_int'"),
        ("plan", lambda p: p["active"][0].update(robot=None),
         "field 'active[0].robot' must be str, got null"),
        ("plan", lambda p: p["active"][0].update(a=None),
         "field 'active[0].a' must be float, got null"),
        ("robot_state", lambda p: p.update(battery=1.5),
         "field 'battery' must be float <= 1.0, got 1.5"),
        ("robot_state", lambda p: p.update(x=True), "field 'x' must be float, got bool"),
        ("robot_state", lambda p: p.update(feedback=[1]),
         "field 'feedback[0]' must be object, got int"),
        ("feedback", lambda p: p.update(items=["psi1", 3]),
         "field 'items[1]' must be str, got int"),
        ("mission", lambda p: p["robots"][0].update(start=[0, 0]),
         "field 'robots[0].start' must be array of length 3, got [0, 0]"),
        ("mission", lambda p: p.update(t0=1.5), "field 't0' must be int, got float"),
        ("mission", lambda p: p.update(rate_hz=0), "field 'rate_hz' must be float > 0.0, got 0"),
        ("mission", lambda p: p["propositions"][0].pop("kind"),
         "missing field 'propositions[0].kind'"),
        ("mission", lambda p: p["propositions"][1].update(predicate=["dist(r1, r2) > 0.3"]),
         "field 'propositions[1].predicate' must be str | null, got array"),
    ],
)
def test_nested_and_ranged_fields_are_checked(kind, change, reason):
    payload = _data(kind)
    change(payload)
    with pytest.raises(BadPayload) as caught:
        decode(kind, json.dumps(payload))
    assert caught.value.reason.startswith(reason)
    assert not _oracle_accepts(kind, payload)


@pytest.mark.parametrize("number", [b"NaN", b"Infinity", b"-Infinity", b"1e999"])
def test_non_finite_numbers_are_refused(number):
    data = b'{"v":1,"t":0,"x":' + number + b',"y":0,"theta":0}'
    with pytest.raises(BadPayload):
        decode("mocap", data)


def test_battery_may_be_unknown():
    payload = robot_state_payload(0.0, 0.0, 0.0, 0.0, "idle", None)
    assert decode("robot_state", encode("robot_state", payload)).battery is None


@pytest.mark.parametrize(("kind", "field"), _field_cases())
def test_encode_refuses_an_ill_typed_field_as_decode_does(kind, field):
    """Structs are not checked when built; `encode` reads its bytes back as a receiver would."""
    data = _data(kind)
    data[field] = _wrong_value(data[field])
    with pytest.raises(BadPayload) as by_decode:
        decode(kind, json.dumps(data))
    wrong = msgspec.structs.replace(EXAMPLES[kind], **{field: data[field]})
    with pytest.raises(BadPayload) as by_encode:
        encode(kind, wrong)
    assert by_encode.value.reason == by_decode.value.reason


def test_encode_refuses_what_no_receiver_could_read():
    with pytest.raises(BadPayload, match="field 'x' must be float, got null .NaN and infinity"):
        encode("mocap", mocap_payload(0.0, math.nan, 0.0, 0.0))
    with pytest.raises(BadPayload, match="version"):
        encode("estop", msgspec.structs.replace(estop_payload(True), v=2))
    with pytest.raises(BadPayload, match="field 'x' must be float, got bool"):
        encode("mocap", msgspec.structs.replace(EXAMPLES["mocap"], x=True))
    nested_inf = copy.deepcopy(EXAMPLES["plan"])
    nested_inf.active[0].h0 = math.inf
    with pytest.raises(BadPayload, match=r"field 'active\[0\].h0' must be float, got null"):
        encode("plan", nested_inf)
    with pytest.raises(BadPayload, match="Encoding objects of type object is unsupported"):
        encode("event", msgspec.structs.replace(EXAMPLES["event"], value=object()))


def test_encode_takes_only_the_struct_of_its_kind():
    with pytest.raises(TypeError, match="a truth payload is a TruthPayload, got MocapPayload"):
        encode("truth", EXAMPLES["mocap"])
    with pytest.raises(TypeError, match="got dict"):
        encode("estop", {"v": 1, "stop": True})


def test_an_integer_where_a_number_is_asked_is_a_number():
    payload = dict(_data("mocap"), x=2)
    decoded = decode("mocap", json.dumps(payload))
    assert decoded.x == 2 and json.loads(encode("mocap", decoded)) == payload


def test_unknown_kind_is_a_programming_error():
    with pytest.raises(ValueError, match="unknown payload kind"):
        decode("telemetry", b"{}")
    with pytest.raises(ValueError, match="unknown payload kind"):
        encode("telemetry", EXAMPLES["event"])


def test_bad_payload_message_names_kind_and_reason():
    with pytest.raises(BadPayload) as caught:
        decode("estop", b'{"v": 1}')
    assert str(caught.value) == "bad estop payload: missing field 'stop'"


# --- dropping --------------------------------------------------------------------------------


def test_drop_counter_counts_per_key_and_keeps_the_last_reason():
    drops = DropCounter()
    assert drops.decode("estop", "k/a", b"{") is None
    assert drops.decode("estop", "k/a", b'{"v": 2, "stop": true}') is None
    assert drops.decode("estop", "k/b", b"[]") is None
    assert drops.decode("estop", "k/b", encode("estop", estop_payload(True))) == \
        estop_payload(True)
    snapshot = drops.snapshot()
    assert snapshot["k/a"].count == 2 and "version 2" in snapshot["k/a"].last_reason
    assert snapshot["k/b"].count == 1 and "JSON object" in snapshot["k/b"].last_reason
    assert drops.total == 3
    lines = drops.summary().splitlines()
    assert lines[0].startswith("dropped 2 malformed payload(s) on k/a")
    assert lines[1].startswith("dropped 1 malformed payload(s) on k/b")


def test_first_drop_per_key_is_logged_once(caplog):
    drops = DropCounter()
    with caplog.at_level("WARNING", logger="eventstl.wire.messages"):
        for _ in range(5):
            drops.drop("k/a", "bad")
        drops.drop("k/b", "worse")
    assert [record.getMessage() for record in caplog.records] == [
        "dropping malformed payload on k/a: bad",
        "dropping malformed payload on k/b: worse",
    ]


def test_drop_counter_is_thread_safe():
    drops = DropCounter()

    def hammer() -> None:
        for _ in range(2000):
            drops.drop("k", "bad")

    threads = [threading.Thread(target=hammer) for _ in range(4)]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join()
    assert drops.snapshot()["k"].count == 8000
    assert drops.summary() == "dropped 8000 malformed payload(s) on k: last bad"


def test_no_drops_no_summary():
    assert DropCounter().summary() == "" and DropCounter().total == 0


def test_drop_counter_names_a_bounded_number_of_keys():
    drops = DropCounter(max_keys=3)
    for index in range(1000):
        drops.drop(f"k/{index}", "bad")
    snapshot = drops.snapshot()
    assert len(snapshot) == 4 and drops.total == 1000
    assert snapshot[OTHER_KEYS].count == 997
    assert snapshot[OTHER_KEYS].last_reason == "on k/999: bad"
    assert drops.refuse("k/0", "worse") and not drops.refuse("k/0", None)
    assert drops.snapshot()["k/0"].count == 2


# --- plans against the mission ---------------------------------------------------------------


def _plan_with(entries: list) -> msgspec.Struct:
    return plan_payload(0.0, 1, [0], [0], (), encoded_active=entries)


def test_plan_bounds_accept_the_missions_activations_and_refuse_others():
    mission = load_mission(Path(__file__).resolve().parents[1] / "examples" /
                           "paper_physical.yaml")
    propositions = abstract(mission).propositions
    bounds = PlanBounds.of(propositions)
    every = [activation_to_payload(Activation(prop.name, prop.item, robot, 0.0, 0.0, 1.0, 0.0))
             for prop in propositions for robot in prop.robots]
    assert len(bounds.pairs) == len(every)
    assert bounds.problem(_plan_with(every)) is None
    assert bounds.problem(_plan_with([])) is None
    flood = every * 300
    assert "at most" in bounds.problem(_plan_with(flood))
    assert "twice" in bounds.problem(_plan_with(every[:1] * 2))
    stranger = msgspec.structs.replace(every[0], robot="r9")
    assert "does not have" in bounds.problem(_plan_with([stranger]))
    wrong_item = msgspec.structs.replace(every[0], item="psi9")
    assert "does not have" in bounds.problem(_plan_with([wrong_item]))


def _mutations(value, rng):
    """Copies of a payload with one value somewhere replaced by a value of another kind."""
    replacements = [None, True, 1, 1.5, -7, "x", [], {}, [1.5], {"a": 1}]
    if isinstance(value, dict):
        for key in list(value):
            for inner in _mutations(value[key], rng):
                yield {**value, key: inner}
            yield {k: v for k, v in value.items() if k != key}
    elif isinstance(value, list):
        for index in range(min(len(value), 3)):
            for inner in _mutations(value[index], rng):
                yield [*value[:index], inner, *value[index + 1:]]
    yield rng.choice(replacements)


def _decodes(kind: str, payload: object) -> bool:
    try:
        decode(kind, json.dumps(payload))
    except BadPayload:
        return False
    return True


@pytest.mark.parametrize("kind", KINDS)
def test_decode_agrees_with_the_schema_on_every_mutation(kind):
    """The structs and the JSON Schemas written from them accept the same payloads."""
    import random

    rng = random.Random(kind)
    payload = _data(kind)
    assert _decodes(kind, payload) and _oracle_accepts(kind, payload)
    disagreements = [candidate for candidate in _mutations(payload, rng)
                     if _decodes(kind, candidate) != _oracle_accepts(kind, candidate)]
    assert disagreements == []

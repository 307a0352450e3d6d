"""Payloads of every kind round-trip; every malformed variant is a BadPayload with a reason.

The `jsonschema` library is the independent oracle: the schemas must be valid draft 2020-12
schemas and agree with `decode` on which payloads are valid.
"""

from __future__ import annotations

import copy
import json
import math
import threading
from pathlib import Path

import jsonschema
import pytest

from eventstl.feedback import FeedbackKind
from eventstl.spec.abstraction import HOLD, REACH, Activation, abstract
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
    PlanBounds,
    activation_from_payload,
    activation_to_payload,
    decode,
    encode,
    estop_payload,
    estop_state_payload,
    event_payload,
    events_payload,
    feedback_payload,
    mission_from_payload,
    mission_payload,
    mocap_payload,
    plan_activations,
    plan_payload,
    robot_state_payload,
    set_pose_payload,
    truth_payload,
    validate,
)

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


def _examples() -> dict[str, dict]:
    mission = _tiny_mission()
    return {
        "event": event_payload(True),
        "events": events_payload(3.5, {"alarm": True, "door": False}),
        "plan": plan_payload(4.0, 7, (3, 0), (5, 1), ACTIVATIONS),
        "robot_state": robot_state_payload(1.25, 0.5, -0.25, 3.1, "run", 0.75,
                                           [{"item": "psi1", "slack": 0.1}],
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
    assert _oracle_accepts(kind, payload)


def test_activations_round_trip_through_a_plan_including_an_infinite_end():
    decoded = decode("plan", encode("plan", EXAMPLES["plan"]))
    assert decoded["active"][1]["b"] is None
    assert plan_activations(decoded) == ACTIVATIONS
    assert activation_from_payload(decoded["active"][1]).b == math.inf


def test_mission_payload_describes_the_mission():
    payload = EXAMPLES["mission"]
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
    assert [entry["predicate"] for entry in payload["propositions"]] == [
        "dist(r1, [1, 0]) < 0.5 & r1.theta > 1", "r1.x < 2", "r1.y < 2"]
    # Without the abstraction the mission is abstracted again, to the same texts.
    assert mission_payload(mission, abstraction.propositions, 0, 10.0) == payload
    assert mission_payload(mission, (), 0, 10.0)["propositions"] == []


def test_a_mission_payload_without_predicate_texts_decodes():
    """Senders built before the field existed leave it out."""
    payload = copy.deepcopy(EXAMPLES["mission"])
    for entry in payload["propositions"]:
        del entry["predicate"]
    assert decode("mission", json.dumps(payload)) == payload
    assert _oracle_accepts("mission", payload)


@pytest.mark.parametrize("kind, field", [("robot_state", "session"), ("estop", "by")])
def test_payloads_of_senders_without_the_optional_fields_decode(kind, field):
    """Logs and agents from before the session id (and the operator's name) still verify."""
    payload = {key: value for key, value in EXAMPLES[kind].items() if key != field}
    assert decode(kind, encode(kind, payload)) == payload
    assert _oracle_accepts(kind, payload)


@pytest.mark.parametrize("kind, field, value", [("robot_state", "session", 7),
                                                ("estop", "by", None),
                                                ("estop_state", "since", 1.5)])
def test_optional_fields_of_the_wrong_type_are_refused(kind, field, value):
    payload = {**EXAMPLES[kind], field: value}
    with pytest.raises(BadPayload, match=field):
        decode(kind, json.dumps(payload))
    with pytest.raises(BadPayload, match=field):
        encode(kind, payload)


def test_mission_is_re_parsed_from_the_payload_source():
    mission = mission_from_payload(EXAMPLES["mission"])
    assert mission.name == "tiny" and mission.robot_names == ("r1",)
    assert mission.source_path == "tiny.yaml"
    assert mission.spec.items[0].name == "psi1"


def test_unknown_extra_fields_are_accepted_for_forward_compatibility():
    payload = dict(EXAMPLES["mocap"], quality=0.9)
    assert decode("mocap", json.dumps(payload)) == payload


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
    payload = dict(EXAMPLES[kind], v=version)
    with pytest.raises(BadPayload) as caught:
        decode(kind, json.dumps(payload))
    assert "version" in caught.value.reason
    assert not _oracle_accepts(kind, payload)


@pytest.mark.parametrize("kind", KINDS)
def test_missing_version_is_refused(kind):
    payload = {name: value for name, value in EXAMPLES[kind].items() if name != "v"}
    with pytest.raises(BadPayload, match="missing field 'v'"):
        decode(kind, json.dumps(payload))


def _field_cases() -> list[tuple[str, str]]:
    return [(kind, name) for kind in KINDS for name in EXAMPLES[kind]
            if name in SCHEMAS[kind]["required"] and name != "v"]


@pytest.mark.parametrize(("kind", "field"), _field_cases())
def test_every_missing_field_is_named(kind, field):
    payload = {name: value for name, value in EXAMPLES[kind].items() if name != field}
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
    payload = dict(EXAMPLES[kind])
    payload[field] = _wrong_value(payload[field])
    with pytest.raises(BadPayload) as caught:
        decode(kind, json.dumps(payload))
    assert caught.value.reason.startswith(f"field {field!r} must be")
    assert not _oracle_accepts(kind, payload)


@pytest.mark.parametrize(
    ("kind", "change", "reason"),
    [
        ("event", lambda p: p.update(value=1), "field 'value' must be boolean, got integer"),
        ("estop", lambda p: p.update(stop="true"), "field 'stop' must be boolean, got string"),
        ("events", lambda p: p["values"].update(alarm="on"),
         "field 'values.alarm' must be boolean"),
        ("plan", lambda p: p.update(seq=-1), "field 'seq' must be >= 0"),
        ("plan", lambda p: p.update(state=[1.5]), "field 'state[0]' must be integer, got number"),
        ("plan", lambda p: p["active"][1].pop("t_int"), "missing field 'active[1].t_int'"),
        ("plan", lambda p: p["active"][0].update(robot=None),
         "field 'active[0].robot' must be string, got null"),
        ("plan", lambda p: p["active"][0].update(a=None), "field 'active[0].a' must be number"),
        ("robot_state", lambda p: p.update(battery=1.5), "field 'battery' must be <= 1"),
        ("robot_state", lambda p: p.update(x=True), "field 'x' must be number, got boolean"),
        ("robot_state", lambda p: p.update(feedback=[1]),
         "field 'feedback[0]' must be object"),
        ("feedback", lambda p: p.update(items=["psi1", 3]), "field 'items[1]' must be string"),
        ("mission", lambda p: p["robots"][0].update(start=[0, 0]),
         "field 'robots[0].start' needs at least 3 entries"),
        ("mission", lambda p: p.update(t0=1.5), "field 't0' must be integer"),
        ("mission", lambda p: p.update(rate_hz=0), "field 'rate_hz' must be > 0"),
        ("mission", lambda p: p["propositions"][0].pop("kind"),
         "missing field 'propositions[0].kind'"),
        ("mission", lambda p: p["propositions"][1].update(predicate=["dist(r1, r2) > 0.3"]),
         "field 'propositions[1].predicate' must be string, got array"),
    ],
)
def test_nested_and_ranged_fields_are_checked(kind, change, reason):
    payload = copy.deepcopy(EXAMPLES[kind])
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
    assert decode("robot_state", encode("robot_state", payload))["battery"] is None


@pytest.mark.parametrize("kind", KINDS)
def test_builders_pass_the_strict_check_and_it_changes_no_byte(kind):
    assert encode(kind, EXAMPLES[kind], strict=True) == encode(kind, EXAMPLES[kind])


@pytest.mark.parametrize(("kind", "field"), _field_cases())
def test_encode_refuses_a_missing_or_ill_typed_top_level_field_as_decode_does(kind, field):
    missing = {name: value for name, value in EXAMPLES[kind].items() if name != field}
    ill_typed = dict(EXAMPLES[kind], **{field: _wrong_value(EXAMPLES[kind][field])})
    for payload in (missing, ill_typed):
        with pytest.raises(BadPayload) as by_decode:
            decode(kind, json.dumps(payload))
        for strict in (False, True):
            with pytest.raises(BadPayload) as by_encode:
                encode(kind, payload, strict=strict)
            assert by_encode.value.reason == by_decode.value.reason


def test_encode_refuses_what_no_receiver_could_read():
    with pytest.raises(BadPayload, match="must be finite"):
        encode("mocap", mocap_payload(0.0, math.nan, 0.0, 0.0))
    with pytest.raises(BadPayload, match="missing field 'stop'"):
        encode("estop", {"v": 1})
    with pytest.raises(BadPayload, match="version"):
        encode("estop", {"v": 2, "stop": True})
    with pytest.raises(BadPayload, match="field 'x' must be number, got boolean"):
        encode("mocap", dict(EXAMPLES["mocap"], x=True))
    nested_nan = copy.deepcopy(EXAMPLES["plan"])
    nested_nan["active"][0]["h0"] = math.inf
    with pytest.raises(BadPayload, match="not JSON compliant"):
        encode("plan", nested_nan)
    with pytest.raises(BadPayload, match="not JSON serializable"):
        encode("robot_state", dict(EXAMPLES["robot_state"], feedback=[{"when": object()}]))


def test_encode_accepts_what_the_schema_accepts_in_other_python_types():
    assert decode("plan", encode("plan", dict(EXAMPLES["plan"], seq=7.0)))["seq"] == 7
    payload = dict(EXAMPLES["mocap"], x=2)
    assert decode("mocap", encode("mocap", payload)) == payload


def test_only_the_strict_encode_looks_inside_nested_fields():
    """Our builders' nested fields are proven valid above; the hot path trusts them."""
    payload = copy.deepcopy(EXAMPLES["plan"])
    payload["active"][0]["robot"] = None
    with pytest.raises(BadPayload, match="field 'active\\[0\\].robot' must be string"):
        encode("plan", payload, strict=True)
    with pytest.raises(BadPayload):
        decode("plan", encode("plan", payload))


def test_unknown_kind_is_a_programming_error():
    with pytest.raises(ValueError, match="unknown payload kind"):
        decode("telemetry", b"{}")
    with pytest.raises(ValueError, match="unknown payload kind"):
        validate("telemetry", {"v": 1})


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
    assert drops.decode("estop", "k/b", encode("estop", estop_payload(True))) == {"v": 1,
                                                                                  "stop": True}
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


def _plan_with(entries: list[dict]) -> dict:
    return {"v": 1, "t": 0.0, "seq": 1, "state": [0], "next": [0], "active": entries}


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
    stranger = dict(every[0], robot="r9")
    assert "does not have" in bounds.problem(_plan_with([stranger]))
    wrong_item = dict(every[0], item="psi9")
    assert "does not have" in bounds.problem(_plan_with([wrong_item]))


def _mutations(value, rng):
    """Copies of a payload with one value somewhere replaced by a value of another kind."""
    replacements = [None, True, 1, 1.5, -7, float("inf"), "x", [], {}, [1.5], {"a": 1}]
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


@pytest.mark.parametrize("kind", KINDS)
def test_the_fast_check_agrees_with_the_reasoned_one(kind):
    import random

    from eventstl.wire.messages import _CHECKS, _problem

    rng = random.Random(kind)
    payload = json.loads(encode(kind, EXAMPLES[kind]))
    assert _CHECKS[kind](payload) and _problem(payload, SCHEMAS[kind], "") is None
    disagreements = [
        candidate for candidate in _mutations(payload, rng)
        if _CHECKS[kind](candidate) != (_problem(candidate, SCHEMAS[kind], "") is None)
    ]
    assert disagreements == []

"""Feedback kinds: one str enum that stays the plain strings on the wire and in logs."""

from __future__ import annotations

import json

from eventstl.feedback import VIOLATION_KINDS, FeedbackKind, FeedbackRecord
from eventstl.wire.messages import decode, encode, feedback_from_record, feedback_payload


def test_a_kind_prints_and_serialises_as_its_plain_string():
    kind = FeedbackKind.DEADLINE_MISSED
    assert f"[{kind}]" == "[deadline_missed]"
    assert str(kind) == "deadline_missed"
    assert json.loads(json.dumps({"kind": kind})) == {"kind": "deadline_missed"}


def test_a_kind_decoded_from_the_wire_is_the_member_and_is_found_in_sets_of_members():
    payload = decode("feedback", encode("feedback", feedback_payload(
        1.0, FeedbackKind.SPEC_VIOLATED, ["psi1"], "violated")))
    assert payload.kind == FeedbackKind.SPEC_VIOLATED
    assert payload.kind in VIOLATION_KINDS
    assert FeedbackKind(payload.kind) is FeedbackKind.SPEC_VIOLATED
    assert "robot_rejoined" not in VIOLATION_KINDS


def test_every_kind_is_a_distinct_snake_case_string():
    values = [kind.value for kind in FeedbackKind]
    assert len(set(values)) == len(values)
    assert all(value == value.lower() and " " not in value for value in values)


def test_a_run_time_record_becomes_a_valid_wire_payload_naming_events_only_when_some():
    record = FeedbackRecord(2.5, FeedbackKind.EVENT_RISK, ("goal",), "if alarm ...",
                            events=("alarm",))
    payload = decode("feedback", encode("feedback", feedback_from_record(record)))
    assert json.loads(encode("feedback", payload)) == {
        "v": 1, "t": 2.5, "kind": "event_risk", "items": ["goal"], "events": ["alarm"],
        "message": "if alarm ..."}
    plain = FeedbackRecord(1.0, FeedbackKind.DEADLOCK, ("go",), "stuck", robots=("r1", "r2"))
    assert set(json.loads(encode("feedback", feedback_from_record(plain)))) == {
        "v", "t", "kind", "items", "robots", "message"}

"""The one walk of event expressions (`fold_events`) and what is built on it."""

from __future__ import annotations

import pytest

from eventstl.spec.ast import EventAnd, EventNot, EventOr, EventRef, event_names, fold_events

# (alarm & !door) | alarm
EXPR = EventOr(EventAnd(EventRef("alarm"), EventNot(EventRef("door"))), EventRef("alarm"))


def test_fold_events_evaluates_bottom_up_with_the_given_operators():
    def truth(values):
        return fold_events(EXPR, ref=lambda name: values[name], not_=lambda a: not a,
                           and_=lambda a, b: a and b, or_=lambda a, b: a or b)

    assert truth({"alarm": True, "door": True})
    assert not truth({"alarm": False, "door": False})
    text = fold_events(EXPR, ref=str, not_=lambda a: f"!{a}",
                       and_=lambda a, b: f"({a} & {b})", or_=lambda a, b: f"({a} | {b})")
    assert text == "((alarm & !door) | alarm)"


def test_event_names_are_each_mentioned_event_once_in_order():
    assert event_names(EXPR) == ("alarm", "door")


def test_something_that_is_not_an_event_expression_is_refused():
    with pytest.raises(TypeError, match="not an event expression"):
        event_names("alarm")  # type: ignore[arg-type]

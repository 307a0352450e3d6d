"""The spec language: every construct parses to the AST it means, every misuse is a
MissionError at the exact line and column of the mission file."""

from __future__ import annotations

import math

import pytest

from eventstl.spec.ast import (
    Always,
    AlwaysEither,
    AlwaysEventually,
    And,
    BinOp,
    Call,
    Conj,
    Dist,
    EventAnd,
    EventNot,
    EventOr,
    EventRef,
    Eventually,
    EventuallyAlways,
    Implies,
    Neg,
    Num,
    Or,
    Point,
    Pos,
    Predicate,
    RobotGroup,
    RobotPos,
    StateVar,
    Until,
)
from eventstl.spec.errors import MissionError
from eventstl.spec.parser import parse_spec

ROBOTS = ("r1", "r2")
EVENTS = ("alarm", "door")
X1, Y1, TH1 = StateVar("r1", "x"), StateVar("r1", "y"), StateVar("r1", "theta")
X2 = StateVar("r2", "x")


def spec(text: str, first_line: int = 1, first_col: int = 1):
    return parse_spec(text, "m.yaml", first_line, first_col, ROBOTS, EVENTS)


def formula(text: str):
    (item,) = spec(text).items
    return item.formula


def shape(pred: Predicate) -> tuple:
    """A predicate without its source text and position."""
    return (pred.lhs, pred.op, pred.rhs, pred.negated)


def conj_shape(conj: Conj) -> list[tuple]:
    return [shape(pred) for pred in conj.preds]


def expr(text: str):
    """The left side of `F[0,1] TEXT < 0`."""
    return formula(f"F[0,1] {text} < 0").phi.preds[0].lhs


def error(text: str, first_line: int = 1, first_col: int = 1) -> tuple[int, int, str]:
    with pytest.raises(MissionError) as caught:
        spec(text, first_line, first_col)
    assert caught.value.path == "m.yaml"
    return caught.value.line, caught.value.col, caught.value.message


# --- temporal operators -------------------------------------------------------------------


def test_eventually_always_and_until_keep_interval_and_operator_position():
    eventually = formula("F[2.5, 10] r1.x < 1")
    assert isinstance(eventually, Eventually)
    assert (eventually.a, eventually.b, eventually.pos) == (2.5, 10.0, Pos(1, 1))
    assert conj_shape(eventually.phi) == [(X1, "<", Num(1.0), False)]

    always = formula("G[0,25] dist(r1, r2) > 0.5")
    assert isinstance(always, Always)
    assert (always.a, always.b, always.pos) == (0.0, 25.0, Pos(1, 1))
    assert conj_shape(always.phi) == [(Dist(RobotPos("r1"), RobotPos("r2")), ">", Num(0.5), False)]

    until = formula("r1.x >= 0 U[1,5] r1.y <= 2")
    assert isinstance(until, Until)
    assert (until.a, until.b, until.pos) == (1.0, 5.0, Pos(1, 11))
    assert conj_shape(until.hold) == [(X1, ">=", Num(0.0), False)]
    assert conj_shape(until.goal) == [(Y1, "<=", Num(2.0), False)]


def test_g_without_interval_means_zero_to_infinity():
    always = formula("G dist(r1, r2) > 0.5")
    assert isinstance(always, Always)
    assert (always.a, always.b) == (0.0, math.inf)
    assert formula("G(r1.x < 1)").b == math.inf


def test_conjunction_under_one_operator_needs_parentheses():
    always = formula("G[0,1] (r1.x < 1 & !(r1.y > 2) & (!r2.x <= 3 & r1.theta > 0))")
    assert conj_shape(always.phi) == [
        (X1, "<", Num(1.0), False),
        (Y1, ">", Num(2.0), True),
        (X2, "<=", Num(3.0), True),
        (TH1, ">", Num(0.0), False),
    ]


def test_temporal_conjunction_disjunction_and_parentheses():
    both = formula("F[0,1] r1.x < 1 & G[0,2] r1.y < 1")
    assert isinstance(both, And)
    assert isinstance(both.left, Eventually) and isinstance(both.right, Always)
    either = formula("F[0,1] r1.x < 1 | F[0,2] r1.y < 1 & G[0,3] r2.x > 0")
    assert isinstance(either, Or)  # & binds tighter than |
    assert isinstance(either.right, And)
    grouped = formula("(F[0,1] r1.x < 1 | F[0,2] r1.y < 1) & G[0,3] r2.x > 0")
    assert isinstance(grouped, And) and isinstance(grouped.left, Or)


def test_a_parenthesised_conjunction_of_temporal_formulas_is_not_mistaken_for_comparisons():
    formula_ = formula("F[0,1] r1.x < 1 & (F[0,2] r1.x < 2 & G[0,3] r1.y < 3)")
    assert isinstance(formula_, And) and isinstance(formula_.right, And)
    assert isinstance(formula_.right.right, Always)
    line, col, message = error("F[0,1] r1.x < 1 & (r1.y < 2 & r2.x < 3)")
    assert (line, col) == (1, 19) and "F, G and U bind tighter than '&'" in message


def test_patrol_and_reach_then_stay_keep_both_intervals():
    patrol = formula("G[0,40] F[0,12] dist(r1, [1.5, 0]) < 0.3")
    assert isinstance(patrol, AlwaysEventually)
    assert (patrol.a, patrol.b, patrol.c, patrol.d, patrol.pos) == (0, 40, 0, 12, Pos(1, 1))
    assert conj_shape(patrol.phi) == [(Dist(RobotPos("r1"), Point(1.5, 0.0)), "<", Num(0.3),
                                       False)]
    stay = formula("F[2,5] G[1, 4] (r1.x < 1 & r1.y < 2)")
    assert isinstance(stay, EventuallyAlways)
    assert (stay.a, stay.b, stay.c, stay.d) == (2, 5, 1, 4)
    assert conj_shape(stay.phi) == [(X1, "<", Num(1.0), False), (Y1, "<", Num(2.0), False)]
    assert formula("F[0,5] G r1.x < 1").d == math.inf
    assert formula("G F[0,3] r1.x < 1").b == math.inf
    assert formula("G[0,9] (F[0,3] (r1.x < 1))").d == 3  # parentheses change nothing
    both = formula("G[0,9] F[0,3] r1.x < 1 & F[0,5] G[0,1] r2.x > 0")
    assert isinstance(both.left, AlwaysEventually) and isinstance(both.right, EventuallyAlways)


def test_nested_forms_parse_inside_a_condition():
    stay = formula("G(alarm -> F[0,10] G[0,5] dist(r1, [0, -1]) < 0.5)")
    assert isinstance(stay, Implies) and isinstance(stay.body, EventuallyAlways)
    assert (stay.body.a, stay.body.b, stay.body.c, stay.body.d) == (0, 10, 0, 5)
    patrol = formula("G(alarm -> G[0,20] F[0,5] r1.y < 1)")
    assert isinstance(patrol.body, AlwaysEventually) and patrol.body.d == 5
    stay = formula("G(r1.x > 1 -> G(alarm -> F[0,10] G[0,5] r1.y < 1))")
    assert isinstance(stay.body.body, EventuallyAlways)


def test_patrol_under_two_conditions_parses():
    patrol = formula("G(r1.x > 0 -> G(alarm -> G[0,9] F[0,1] r1.x < 1))")
    assert isinstance(patrol.body, Implies) and isinstance(patrol.body.body, AlwaysEventually)


def test_alternatives_under_a_nested_form_are_kept_in_its_node():
    patrol = formula("G[0,9] F[0,1] (r1.x < 1 | r1.y < 2 & r2.x > 0)")
    assert isinstance(patrol, AlwaysEventually)
    assert [conj_shape(phi) for phi in patrol.alternatives] == [
        [(X1, "<", Num(1.0), False)], [(Y1, "<", Num(2.0), False), (X2, ">", Num(0.0), False)]]
    stay = formula("G(alarm -> F[0,5] G (r1.x < 1 | r1.y < 2))")
    assert isinstance(stay.body, EventuallyAlways) and stay.body.d == math.inf
    assert [conj_shape(phi) for phi in stay.body.alternatives] == [
        [(X1, "<", Num(1.0), False)], [(Y1, "<", Num(2.0), False)]]
    assert [conj_shape(phi) for phi in formula("G[0,9] F[0,1] r1.x < 1").alternatives] == [
        [(X1, "<", Num(1.0), False)]]


def test_alternatives_in_what_a_u_holds_are_kept_and_its_goal_distributes():
    until = formula("(r1.x < 1 | r1.y < 2) U[0,5] (r2.x > 0 | r2.y > 0)")
    assert isinstance(until, Or) and isinstance(until.left, Until)
    for side in (until.left, until.right):
        assert [conj_shape(hold) for hold in side.holds] == [
            [(X1, "<", Num(1.0), False)], [(Y1, "<", Num(2.0), False)]]
    assert [conj_shape(side.goal) for side in (until.left, until.right)] == [
        [(X2, ">", Num(0.0), False)], [(StateVar("r2", "y"), ">", Num(0.0), False)]]
    assert [conj_shape(hold) for hold in formula("r1.x < 1 U[0,5] r2.x > 0").holds] == [
        [(X1, "<", Num(1.0), False)]]


def test_alternatives_under_g_are_kept_and_under_u_distribute_over_its_goal():
    zone = formula("G[0,30] (r1.x < 1 | r1.y < 2 & r2.x > 0)")
    assert isinstance(zone, AlwaysEither) and (zone.a, zone.b) == (0, 30)
    assert [conj_shape(phi) for phi in zone.alternatives] == [
        [(X1, "<", Num(1.0), False)], [(Y1, "<", Num(2.0), False), (X2, ">", Num(0.0), False)]]
    assert isinstance(formula("G (r1.x < 1 | r1.y < 2)"), AlwaysEither)
    assert isinstance(formula("G[0,3] (r1.x < 1 & r1.y < 2)"), Always), "no | : one G"
    until = formula("r1.x < 1 U[0,5] (r1.y < 2 | r2.x > 0)")
    assert isinstance(until, Or) and isinstance(until.left, Until)
    assert [conj_shape(side.goal) for side in (until.left, until.right)] == [
        [(Y1, "<", Num(2.0), False)], [(X2, ">", Num(0.0), False)]]
    assert until.left.hold == until.right.hold


def test_eventually_distributes_over_disjunction_in_order():
    either = formula("F[0,15] (r1.x < 1 | r1.y < 2)")
    assert isinstance(either, Or)
    assert [conj_shape(side.phi) for side in (either.left, either.right)] == [
        [(X1, "<", Num(1.0), False)], [(Y1, "<", Num(2.0), False)]]
    assert all((side.a, side.b) == (0, 15) for side in (either.left, either.right))
    normal = formula("F[0,1] ((r1.x < 1 | r1.y < 2) & r2.x > 0)")
    assert [conj_shape(side.phi) for side in (normal.left, normal.right)] == [
        [(X1, "<", Num(1.0), False), (X2, ">", Num(0.0), False)],
        [(Y1, "<", Num(2.0), False), (X2, ">", Num(0.0), False)]]


def test_too_many_alternatives_are_an_error_at_the_formula():
    text = "F[0,1] (" + " & ".join(f"(r1.x < {k} | r1.y < {k})" for k in range(5)) + ")"
    line, col, message = error(text)
    assert (line, col) == (1, 8) and "more than 16 alternatives" in message
    assert len(spec(text.replace(" & (r1.x < 4 | r1.y < 4)", "")).items) == 1  # 16 is fine


def test_a_disjunctive_state_condition_is_one_implication_per_alternative():
    split = formula("G(r1.x < 1 | r1.y < 2 -> F[0,3] r2.x > 0)")
    assert isinstance(split, And)
    assert [conj_shape(side.cond) for side in (split.left, split.right)] == [
        [(X1, "<", Num(1.0), False)], [(Y1, "<", Num(2.0), False)]]
    assert split.left.body == split.right.body
    events = formula("G(alarm | door -> F[0,3] r2.x > 0)")  # events keep their own |
    assert isinstance(events, Implies) and isinstance(events.cond, EventOr)


def test_implication_with_event_conditions():
    implies = formula("G(alarm -> F[0,10] dist(r1, [5, 5]) < 1)")
    assert isinstance(implies, Implies)
    assert implies.cond == EventRef("alarm")
    assert implies.pos == Pos(1, 1)
    assert isinstance(implies.body, Eventually) and implies.body.pos == Pos(1, 12)
    cond = formula("G(!alarm & (door | !door) -> F[0,1] r1.x < 1)").cond
    assert cond == EventAnd(
        EventNot(EventRef("alarm")), EventOr(EventRef("door"), EventNot(EventRef("door")))
    )
    assert formula("G(alarm | door & alarm -> F[0,1] r1.x < 1)").cond == EventOr(
        EventRef("alarm"), EventAnd(EventRef("door"), EventRef("alarm"))
    )


def test_implication_with_a_state_condition_and_a_compound_body():
    implies = formula("G(dist(r1, r2) < 1 & !(r1.x > 0) -> F[0,5] r1.x < 1 & G[0,5] r2.x > 0)")
    assert isinstance(implies.cond, Conj)
    assert conj_shape(implies.cond) == [
        (Dist(RobotPos("r1"), RobotPos("r2")), "<", Num(1.0), False),
        (X1, ">", Num(0.0), True),
    ]
    assert isinstance(implies.body, And)


def test_two_implication_levels_are_accepted():
    outer = formula("G(alarm -> G(door -> F[0,1] r1.x < 1))")
    assert isinstance(outer.body, Implies)
    assert outer.body.cond == EventRef("door")
    assert isinstance(outer.body.body, Eventually)
    assert outer.body.pos == Pos(1, 12)


# --- expressions ---------------------------------------------------------------------------


def test_every_expression_form():
    assert expr("2") == Num(2.0)
    assert expr("1.5e-1") == Num(0.15)
    assert expr(".5") == Num(0.5)
    assert expr("pi") == Num(math.pi)
    assert expr("r1.theta") == TH1
    assert expr("dist(r1, [3, -1])") == Dist(RobotPos("r1"), Point(3.0, -1.0))
    assert expr("dist([-2, 1.5], r2)") == Dist(Point(-2.0, 1.5), RobotPos("r2"))
    for fn in ("abs", "sqrt", "sin", "cos"):
        assert expr(f"{fn}(r1.x)") == Call(fn, (X1,))
    for fn in ("min", "max"):
        assert expr(f"{fn}(r1.x, 2)") == Call(fn, (X1, Num(2.0)))
    for op in "+-*/^":
        assert expr(f"r1.x {op} r1.y") == BinOp(op, X1, Y1)
    assert expr("-r1.x") == Neg(X1)
    assert expr("-3") == Num(-3.0)
    assert expr("((r1.x))") == X1


def test_arithmetic_precedence_and_associativity():
    assert expr("r1.x + r1.y * 2") == BinOp("+", X1, BinOp("*", Y1, Num(2.0)))
    assert expr("r1.x - r1.y - 2") == BinOp("-", BinOp("-", X1, Y1), Num(2.0))
    assert expr("r1.x / r1.y / 2") == BinOp("/", BinOp("/", X1, Y1), Num(2.0))
    assert expr("r1.x ^ r1.y ^ 2") == BinOp("^", X1, BinOp("^", Y1, Num(2.0)))
    # -x^2 is -(x^2); an exponent may carry its own sign
    assert expr("-r1.x ^ 2") == Neg(BinOp("^", X1, Num(2.0)))
    assert expr("r1.x ^ -1") == BinOp("^", X1, Num(-1.0))
    assert expr("(r1.x + 1) * 2") == BinOp("*", BinOp("+", X1, Num(1.0)), Num(2.0))


def test_comparison_sides_are_full_expressions():
    pred = formula("F[0,1] 0.5 > dist(r1, [0, 0]) - 1").phi.preds[0]
    assert shape(pred) == (
        Num(0.5),
        ">",
        BinOp("-", Dist(RobotPos("r1"), Point(0.0, 0.0)), Num(1.0)),
        False,
    )


# --- items, names, comments and positions -------------------------------------------------


def test_items_names_comments_and_blank_lines():
    parsed = spec(
        "# a comment line\n"
        "\n"
        "reach: F[0,10] dist(r1, [3, 1]) < 0.5   # trailing comment\n"
        "   G(alarm -> F[0,10] dist(r1, [5, 5]) < 1)\n"
        "psi_far: G[0,5] dist(r1, r2) > 0.3\n"
        "F[0,1] r2.x < 1\n"
    )
    assert [item.name for item in parsed.items] == ["reach", "psi2", "psi_far", "psi4"]
    assert [item.pos for item in parsed.items] == [Pos(3, 1), Pos(4, 4), Pos(5, 1), Pos(6, 1)]
    assert parsed.items[0].text == "reach: F[0,10] dist(r1, [3, 1]) < 0.5"
    assert parsed.items[1].text == "G(alarm -> F[0,10] dist(r1, [5, 5]) < 1)"
    assert parsed.item("psi_far") is parsed.items[2]
    with pytest.raises(KeyError):
        parsed.item("nope")


def test_empty_spec_has_no_items():
    assert spec("").items == ()
    assert spec("# only\n\n   \n").items == ()


def test_positions_are_mapped_into_the_mission_file():
    parsed = spec("a: F[0,1] r1.x < 1\n\nb: G(alarm -> F[0,2]  !(r1.y > 2))", 10, 3)
    first, second = parsed.items
    assert first.pos == Pos(10, 3)
    assert first.formula.pos == Pos(10, 6)
    assert first.formula.phi.preds[0].pos == Pos(10, 13)
    assert second.pos == Pos(12, 3)
    assert second.formula.pos == Pos(12, 6)
    assert second.formula.body.pos == Pos(12, 17)
    negated = second.formula.body.phi.preds[0]
    assert negated.pos == Pos(12, 25)
    assert negated.text == "!(r1.y > 2)"
    assert negated.negated


def test_predicate_text_is_the_source_text():
    item = spec("apart: G[0,30] (dist(r1, r2) > 0.3 & dist(r1,[0,0])<=2)").items[0]
    assert [pred.text for pred in item.formula.phi.preds] == [
        "dist(r1, r2) > 0.3",
        "dist(r1,[0,0])<=2",
    ]


def test_parser_never_evaluates_user_text():
    # a would-be Python expression is just an unknown name / function to the grammar
    line, col, message = error("F[0,1] __import__(r1.x) < 1")
    assert (line, col) == (1, 8)
    assert "unknown function '__import__'" in message


# --- errors, each at its exact position ---------------------------------------------------

ERRORS = [
    # (spec text, line, col, part of the message)
    ("F[0,10] dist(r3, [0, 0]) < 1", 1, 14, "unknown robot 'r3' (robots: r1, r2)"),
    ("F[0,10] r3.x < 1", 1, 9, "unknown robot 'r3' (robots: r1, r2)"),
    ("F[0,10] r1.z < 1", 1, 12, "unknown field 'z' of robot r1 (fields: x, y, theta, battery)"),
    ("G(fire -> F[0,1] r1.x < 1)", 1, 3, "unknown event 'fire' (events: alarm, door)"),
    ("G(r1 -> F[0,1] r1.x < 1)", 1, 3, "robot 'r1' used where an event is expected"),
    ("G(alarm -> F[0,1] alarm)", 1, 19, "event 'alarm' used where a comparison is expected"),
    ("F[0,1] alarm + 1 < 2", 1, 8, "event 'alarm' used where a number is expected"),
    ("F[0,1] r1 < 2", 1, 8, "robot 'r1' is not a number; use r1.x"),
    ("F[0,1] dist(alarm, r1) < 2", 1, 13, "event 'alarm' used where a robot is expected"),
    ("F[0,1] speed < 2", 1, 8, "unknown name 'speed'"),
    ("F[0,10]", 1, 8, "expected a comparison like dist(r1, [0, 0]) < 0.5"),
    (
        "F[0,10] dist(r1, [0, 0])",
        1,
        9,
        "expected a comparison like dist(r1, [0, 0]) < 0.5 after 'F[0,10]'",
    ),
    ("dist(r1, r2) > 0.5", 1, 1, "has no temporal operator"),
    ("alarm", 1, 1, "event 'alarm' alone is not a requirement"),
    ("F[0,1] r1.x < 1 & r1.y < 2", 1, 19, "F, G and U bind tighter than '&'"),
    ("F[5,2] r1.x < 1", 1, 2, "interval [5,2] is empty"),
    ("F[-1,2] r1.x < 1", 1, 3, "interval bounds must be >= 0 s, got -1"),
    ("G[0,-3] r1.x < 1", 1, 5, "interval bounds must be >= 0 s"),
    ("F[0,T] r1.x < 1", 1, 5, "interval bounds must be numbers (s), got 'T'"),
    ("r1.x < 0 U[0,2*3] r1.x < 1", 1, 14, "interval bounds must be numbers"),
    ("F(0,1) r1.x < 1", 1, 2, "expected an interval [a, b]"),
    ("G[0,5](alarm -> F[0,1] r1.x < 1)", 1, 2, "G(cond -> ...) takes no interval"),
    ("G alarm -> F[0,1] r1.x < 1", 1, 9, "'->' is only allowed directly inside G( ... )"),
    ("G(alarm -> door -> F[0,1] r1.x < 1)", 1, 17, "'->' is only allowed directly inside"),
    (
        "G(alarm -> G(door -> G(alarm -> F[0,1] r1.x < 1)))",
        1,
        22,
        "at most 2 nested G(cond -> ...) levels",
    ),
    ("F[0,1] (F[0,1] r1.x < 1)", 1, 9, "temporal operators cannot be nested after 'F[0,1]'"),
    ("G[0,1] G[0,1] r1.x < 1", 1, 8, "the nestings supported are G[a,b] F[c,d] phi and"),
    ("G[0,9] F[0,1] G[0,1] r1.x < 1", 1, 15, "temporal operators nest at most two deep"),
    ("F[0,9] G[0,1] (F[0,1] r1.x < 1)", 1, 15, "nest at most two deep"),
    ("G(alarm -> G[0,9] F[0,1] G[0,1] r1.x < 1)", 1, 26, "nest at most two deep"),
    ("G(alarm -> F[0,9] G (F[0,1] r1.x < 1))", 1, 21, "nest at most two deep"),
    ("G[0,9] F[0,1] r1.x < 1 & r1.y < 1", 1, 26, "F, G and U bind tighter than '&'"),
    ("G[0,9] F[3,1] r1.x < 1", 1, 9, "interval [3,1] is empty"),
    ("F[0,1] r1.x < 1 U[0,1] r1.y < 1", 1, 1, "temporal operators cannot be nested before"),
    ("G(F[0,1] r1.x < 1 -> F[0,1] r1.x < 1)", 1, 3, "temporal operators cannot be nested"),
    ("G(alarm & r1.x < 1 -> F[0,1] r1.x < 1)", 1, 3, "either events (alarm & !door) or"),
    ("F[0,1] !(r1.x < 1 & r1.y < 1)", 1, 8, "'!' applies to a single comparison"),
    ("!F[0,1] r1.x < 1", 1, 1, "'!' applies to one comparison or event, not to a formula"),
    ("F[0,1] r1.x = 1", 1, 13, "unexpected character '='; compare with <, <=, > or >="),
    ("F[0,1] r1.x < 1 && r1.y < 2", 1, 18, "write a single & for and"),
    ("F[0,1] r1.x < 1 < 2", 1, 17, "unexpected '<'"),
    ("F[0,1] r1.x <", 1, 14, "unexpected end of the item after 'F[0,1] r1.x <'"),
    ("F[0,1] (r1.x < 1", 1, 17, "expected ')'"),
    ("F[0 1] r1.x < 1", 1, 5, "unexpected '1'"),
    ("F[0,1] tan(r1.x) < 1", 1, 8, "unknown function 'tan' (functions: abs, cos, dist"),
    ("F[0,1] sqrt(r1.x, 2) < 1", 1, 8, "sqrt takes 1 argument, got 2"),
    ("F[0,1] max(r1.x) < 1", 1, 8, "max takes 2 arguments, got 1"),
    ("F[0,1] dist(r1) < 1", 1, 8, "dist takes 2 arguments, got 1"),
    ("F[0,1] dist(r1, r1.x) < 1", 1, 17, "dist takes robots or points [x, y]"),
    ("F[0,1] dist(r1, [0, r1.x]) < 1", 1, 21, "point coordinates must be numbers"),
    ("F[0,1] abs([1, 2]) < 1", 1, 12, "a point [x, y] can only be an argument of dist"),
    ("F[0,1] r1.x / 0 < 1", 1, 15, "division by zero"),
    ("F[0,1] sqrt(0 - 1) < r1.x", 1, 8, "sqrt of a negative number (-1)"),
    ("F[0,1] sqrt(-abs(2)) < r1.x", 1, 8, "sqrt of a negative number (-2)"),
    ("F[0,1] (r1.x < 1) + 1 < 2", 1, 9, "a comparison cannot be used as a number"),
    ("F[0,1] 1e999 < r1.x", 1, 8, "number 1e999 is too large"),
    ("F[0,1] r1.x < 1 U[0,1] r1.y < 1 U[0,1] r1.x < 1", 1, 33, "unexpected 'U'"),
    ("r1: F[0,1] r1.x < 1", 1, 1, "item name 'r1' is also a robot"),
    ("alarm: F[0,1] r1.x < 1", 1, 1, "item name 'alarm' is also an event"),
    ("F[0,1] r1.x < 1 $", 1, 17, "unexpected character '$'"),
    ("(" * 120 + "r1.x" + ")" * 120 + " < 1", 1, 1, "nested more than 100 levels"),
]


@pytest.mark.parametrize(("text", "line", "col", "message"), ERRORS)
def test_errors_name_the_exact_position(text: str, line: int, col: int, message: str):
    assert error(text)[:2] == (line, col)
    assert message in error(text)[2]


@pytest.mark.parametrize(("text", "line", "col", "message"), ERRORS[:12])
def test_error_positions_are_offset_by_the_block(text: str, line: int, col: int, message: str):
    assert error("\n\n" + text, first_line=7, first_col=5)[:2] == (line + 8, col + 4)


def test_duplicate_and_clashing_item_names():
    assert error("a: F[0,1] r1.x < 1\n\n  a: F[0,2] r1.x < 1") == (
        3,
        3,
        "item name 'a' is already used by the item at line 1",
    )
    # explicit name that an earlier unnamed item already has automatically
    line, col, message = error("F[0,1] r1.x < 1\npsi1: F[0,2] r1.x < 1")
    assert (line, col) == (2, 1)
    assert "item name 'psi1' is already used by the item at line 1" in message
    # an unnamed item whose automatic name an earlier item took explicitly
    line, col, message = error("psi2: F[0,1] r1.x < 1\nF[0,2] r1.x < 1")
    assert (line, col) == (2, 1)
    assert "automatic name 'psi2' is already used by the item at line 1" in message


def test_automatic_name_clashing_with_a_robot():
    with pytest.raises(MissionError) as caught:
        parse_spec("F[0,1] psi1.x < 1", "m.yaml", robots=("psi1",))
    assert (caught.value.line, caught.value.col) == (1, 1)
    assert "automatic name 'psi1' is also a robot" in caught.value.message


def test_names_need_robots_and_events_to_be_known():
    with pytest.raises(MissionError, match="unknown robot 'r1' \\(the mission has no robots\\)"):
        parse_spec("F[0,1] r1.x < 1")
    with pytest.raises(MissionError, match="unknown event 'alarm' \\(the mission has no events"):
        parse_spec("G(alarm -> F[0,1] r1.x < 1)", robots=("r1",))


def test_syntax_errors_say_what_could_come_next():
    assert error("F[0,1] r1.x r1.y < 1") == (
        1,
        13,
        "unexpected 'r1' after 'F[0,1] r1.x'; expected an operator or the end of the item",
    )
    assert error("F[0,1] dist(r1 [0, 0]) < 1")[2].endswith("expected an operator, ',' or ')'")
    assert error("G(alarm 2 -> F[0,1] r1.x < 1)")[2].endswith("expected an operator or ')'")
    assert error("F[0,1] r1.x ≤ 1") == (1, 13, "unexpected character '≤'; write <=")


# --- flat chains and separated(...) ----------------------------------------------------------

TEAM = ("a", "b", "c", "d")
SQUADS = (RobotGroup("front", ("c", "a")), RobotGroup("back", ("d",)))


def team_spec(text: str, first_line: int = 1, first_col: int = 1):
    return parse_spec(text, "m.yaml", first_line, first_col, TEAM, EVENTS, SQUADS)


def team_error(text: str) -> tuple[int, int, str]:
    with pytest.raises(MissionError) as caught:
        team_spec(text)
    return caught.value.line, caught.value.col, caught.value.message


def apart(first: str, second: str, distance: float) -> tuple:
    return (Dist(RobotPos(first), RobotPos(second)), ">", Num(distance), False)


def ast_depth(formula) -> int:
    if isinstance(formula, (And, Or)):
        return 1 + max(ast_depth(formula.left), ast_depth(formula.right))
    return 1


def in_order(formula) -> list:
    if isinstance(formula, (And, Or)):
        return in_order(formula.left) + in_order(formula.right)
    return [formula]


def test_separated_with_only_a_distance_is_every_pair_of_the_mission_in_robot_order():
    (item,) = team_spec("\n  apart: G[0,40] separated(0.3)", first_line=5, first_col=3).items
    preds = item.formula.phi.preds
    assert [shape(pred) for pred in preds] == [
        apart("a", "b", 0.3),
        apart("a", "c", 0.3),
        apart("a", "d", 0.3),
        apart("b", "c", 0.3),
        apart("b", "d", 0.3),
        apart("c", "d", 0.3),
    ]
    assert [pred.text for pred in preds][:2] == ["dist(a, b) > 0.3", "dist(a, c) > 0.3"]
    # every pair points at the call, in file coordinates
    assert {pred.pos for pred in preds} == {Pos(6, 20)}


def test_separated_is_exactly_the_pairs_written_out():
    short = team_spec("G[0,40] separated(.25)").items[0].formula
    written = team_spec(
        "G[0,40] (dist(a, b) > .25 & dist(a, c) > .25 & dist(a, d) > .25 & dist(b, c) > .25"
        " & dist(b, d) > .25 & dist(c, d) > .25)"
    ).items[0].formula
    assert conj_shape(short.phi) == conj_shape(written.phi)
    assert [p.text for p in short.phi.preds] == [p.text for p in written.phi.preds]


def test_separated_members_keep_their_listed_order_and_groups_expand_in_place():
    preds = team_spec("G[0,10] separated(d, front, 1)").items[0].formula.phi.preds
    assert [shape(pred) for pred in preds] == [apart("d", "c", 1.0), apart("d", "a", 1.0),
                                               apart("c", "a", 1.0)]
    assert preds[0].text == "dist(d, c) > 1"
    (pair,) = team_spec("F[0,10] separated(back, b, 2e-1)").items[0].formula.phi.preds
    assert shape(pair) == apart("d", "b", 0.2) and pair.text == "dist(d, b) > 2e-1"


def test_separated_joins_other_comparisons_and_can_be_a_condition():
    mixed = team_spec("G[0,10] (dist(a, [0, 0]) < 3 & separated(a, b, 0.5))").items[0]
    assert [pred.text for pred in mixed.formula.phi.preds] == [
        "dist(a, [0, 0]) < 3",
        "dist(a, b) > 0.5",
    ]
    trigger = team_spec("G(separated(c, d, 1) -> F[0,5] a.x < 1)").items[0].formula
    assert isinstance(trigger.cond, Conj)
    assert conj_shape(trigger.cond) == [apart("c", "d", 1.0)]


SEPARATED_ERRORS = [
    ("G[0,1] separated(a, e, 0.3)", 1, 21, "unknown robot or group 'e' (robots: a, b, c, d; "
     "groups: front, back)"),
    ("G[0,1] separated(alarm, a, 0.3)", 1, 18, "event 'alarm' used where a robot or group"),
    ("G[0,1] separated(a, 0.3)", 1, 8, "needs at least two robots to keep apart, got a"),
    ("G[0,1] separated(back, 0.3)", 1, 8, "needs at least two robots to keep apart, got d"),
    ("G[0,1] separated(a, b, 0)", 1, 24, "the distance of separated(...) must be > 0 m, got 0"),
    ("G[0,1] separated(-0.3)", 1, 18, "must be > 0 m, got -0.3"),
    ("G[0,1] separated(a, b)", 1, 21, "separated(...) ends with the distance in m"),
    ("G[0,1] separated(0.3, a, b)", 1, 26, "ends with the distance in m, as in separated(0.3)"),
    ("G[0,1] separated(a, a.x)", 1, 21, "ends with the distance in m"),
    ("G[0,1] separated()", 1, 8, "separated(...) needs a distance (m)"),
    ("G[0,1] separated(a, [0, 0], 0.3)", 1, 21, "takes robots and groups, then one distance"),
    ("G[0,1] separated(a, front, 0.3)", 1, 21, "robot a (in group front) is already listed"),
    ("G[0,1] separated(b, b, 0.3)", 1, 21, "robot b is already listed in this separated"),
    ("separated(0.3)", 1, 1, "'separated(0.3)' has no temporal operator"),
    ("F[0,1] a.x < 1 & separated(0.3)", 1, 18, "F, G and U bind tighter than '&'"),
    ("F[0,1] separated(0.3) < 1", 1, 8, "separated(...) is a formula (every pair apart)"),
    ("G[0,1] !separated(0.3)", 1, 8, "'!' applies to a single comparison"),
    ("F[0,1] dist(front, a) < 1", 1, 13, "group 'front' used where a robot is expected"),
    ("front: F[0,1] a.x < 1", 1, 1, "item name 'front' is also a robot group"),
]


@pytest.mark.parametrize(("text", "line", "col", "message"), SEPARATED_ERRORS)
def test_bad_uses_of_separated_are_errors_at_their_position(text, line, col, message):
    found_line, found_col, found_message = team_error(text)
    assert message in found_message
    assert (found_line, found_col) == (line, col)


def test_separated_in_a_one_robot_mission_has_no_pairs_to_keep():
    with pytest.raises(MissionError, match="needs at least two robots to keep apart, got r1"):
        parse_spec("G[0,1] separated(0.3)", robots=("r1",))


def test_a_flat_conjunction_of_a_thousand_items_is_not_nesting():
    items = [f"G[0,{k + 1}] a.x < {k}" for k in range(1000)]
    formula = team_spec(" & ".join(items)).items[0].formula
    leaves = in_order(formula)
    assert [leaf.b for leaf in leaves] == [float(k + 1) for k in range(1000)]
    assert all(isinstance(leaf, Always) for leaf in leaves)
    assert ast_depth(formula) == 11  # ceil(log2(1000)) levels of And, then the leaves
    either = team_spec(" | ".join(items)).items[0].formula
    assert isinstance(either, Or) and len(in_order(either)) == 1000


def test_a_flat_conjunction_of_a_thousand_comparisons_keeps_them_in_order():
    comparisons = " & ".join(f"dist(a, [{k}, 0]) > 0.1" for k in range(1000))
    preds = team_spec(f"G[0,40] ({comparisons})").items[0].formula.phi.preds
    assert [pred.text for pred in preds] == [f"dist(a, [{k}, 0]) > 0.1" for k in range(1000)]


def test_a_long_event_condition_is_balanced_too():
    condition = " | ".join(["alarm", "door"] * 300)
    cond = team_spec(f"G({condition} -> F[0,1] a.x < 1)").items[0].formula.cond
    depth, stack = 0, [(cond, 1)]
    while stack:
        node, level = stack.pop()
        depth = max(depth, level)
        if isinstance(node, EventOr):
            stack += [(node.left, level + 1), (node.right, level + 1)]
    assert depth == 11


def test_three_operands_keep_the_left_associative_shape():
    formula = team_spec("F[0,1] a.x < 1 & F[0,2] a.x < 1 & F[0,3] a.x < 1").items[0].formula
    assert isinstance(formula.left, And) and isinstance(formula.right, Eventually)
    assert formula.right.b == 3.0


def test_real_nesting_is_still_limited():
    deep = "G[0,1] " + "(" * 101 + "a.x < 1" + ")" * 101
    assert team_error(deep)[2] == "this item is nested more than 100 levels deep"

"""The trace monitor on hand-built specs and signals, robustness worked out by hand.

Predicate robustness is given directly (one value per sample) so each case isolates one
operator; tests/test_monitor_mission.py runs the monitor on real compiled predicates.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from eventstl.spec.ast import (
    Always,
    AlwaysEventually,
    And,
    Conj,
    EventAnd,
    EventNot,
    EventOr,
    EventRef,
    Eventually,
    EventuallyAlways,
    Implies,
    Item,
    Num,
    Or,
    Pos,
    Predicate,
    Spec,
    Until,
)
from eventstl.spec.errors import MissionError
from eventstl.spec.monitor import (
    ROBUSTNESS_CAP,
    SATISFIED,
    UNDECIDED,
    VIOLATED,
    Trace,
    evaluate_spec,
    resample,
    spec_events,
    spec_predicates,
)

HERE = Pos(1, 1)


def pred(name: str) -> Predicate:
    """A placeholder predicate; its values are given per test."""
    return Predicate(Num(0.0), "<", Num(1.0), negated=False, text=name, pos=HERE)


MU, NU, HOLD, GOAL, COND = (pred(name) for name in ("mu", "nu", "hold", "goal", "cond"))


def conj(*preds: Predicate) -> Conj:
    return Conj(tuple(preds))


def F(a: float, b: float, *preds: Predicate) -> Eventually:
    return Eventually(conj(*preds), a, b, HERE)


def G(a: float, b: float, *preds: Predicate) -> Always:
    return Always(conj(*preds), a, b, HERE)


def U(a: float, b: float) -> Until:
    return Until(conj(HOLD), conj(GOAL), a, b, HERE)


def judge(formula, values: dict, events: dict | None = None, period_s: float = 1.0):
    """The verdict of one item `psi` on signals with samples every `period_s` from t=0."""
    length = len(next(iter(values.values())))
    times = period_s * np.arange(length)
    spec = Spec((Item("psi", formula, "psi", HERE),))
    report = evaluate_spec(
        spec,
        times,
        {p: np.asarray(v, dtype=float) for p, v in values.items()},
        {name: np.asarray(v, dtype=bool) for name, v in (events or {}).items()},
    )
    return report.items["psi"]


def onsets(length: int, *ranges: tuple[int, int]) -> np.ndarray:
    """A bool signal true on each [start, stop) sample range."""
    held = np.zeros(length, dtype=bool)
    for start, stop in ranges:
        held[start:stop] = True
    return held


# --- predicates, conjunction, F, G ----------------------------------------------------------


def test_eventually_is_the_maximum_over_its_window():
    mu = [-3.0, -1.0, 0.5, -2.0, 4.0, -5.0, -5.0]
    verdict = judge(F(1, 3, MU), {MU: mu})
    assert verdict.robustness == 0.5  # samples 1..3; the 4.0 at t=4 is outside
    assert verdict.satisfied and verdict.verdict == SATISFIED and verdict.complete


def test_eventually_reached_before_its_window_is_not_satisfied():
    # F[5,15]: the goal is held only at t=3, before the window opens.
    mu = np.full(20, -1.0)
    mu[3] = 0.4
    mu[5:16] = np.linspace(-0.9, -0.2, 11)
    verdict = judge(F(5, 15, MU), {MU: mu})
    assert verdict.verdict == VIOLATED and not verdict.satisfied
    assert verdict.robustness == pytest.approx(-0.2)
    assert verdict.first_violation_t == 15.0  # known at the deadline


def test_always_is_the_minimum_over_its_window_and_reports_the_first_failure():
    mu = [-9.0, 2.0, 1.0, -0.5, 3.0, -0.7, -9.0, 1.0]
    verdict = judge(G(1, 5, MU), {MU: mu})
    assert verdict.robustness == -0.7
    assert verdict.verdict == VIOLATED
    assert verdict.first_violation_t == 3.0  # t=0 and t=6 are outside the window


def test_a_conjunction_is_the_minimum_of_its_predicates():
    mu = [1.0, 2.0, 3.0, 4.0]
    nu = [5.0, 0.5, 6.0, 7.0]
    assert judge(G(0, 3, MU, NU), {MU: mu, NU: nu}).robustness == 0.5
    assert judge(F(0, 3, MU, NU), {MU: mu, NU: nu}).robustness == 4.0


def test_window_bounds_follow_the_sample_period():
    # At 0.1 s, F[0.5, 1.0] covers samples 5..10 only.
    mu = np.full(15, -1.0)
    mu[4] = 1.0
    mu[11] = 1.0
    assert judge(F(0.5, 1.0, MU), {MU: mu}, period_s=0.1).verdict == VIOLATED
    mu[10] = 0.25
    assert judge(F(0.5, 1.0, MU), {MU: mu}, period_s=0.1).robustness == 0.25


def test_a_window_without_a_sample_is_refused():
    with pytest.raises(MissionError, match="holds no sample"):
        judge(F(0.02, 0.05, MU), {MU: np.ones(5)}, period_s=0.1)


# --- until --------------------------------------------------------------------------------


def test_until_takes_the_best_goal_instant_whose_hold_lasts_from_the_window_start():
    # [a,b] = [1,4]; the hold is checked from t+a = 1, so hold(0) < 0 does not matter.
    hold = [-5.0, 3.0, 2.0, 0.5, 4.0, 4.0, -1.0]
    goal = [9.0, -1.0, 1.5, -2.0, 6.0, 9.0, 9.0]
    # t2=1: min(-1, 3) = -1; t2=2: min(1.5, 2) = 1.5; t2=3: min(-2, .5) = -2;
    # t2=4: min(6, min(3, 2, .5, 4)) = 0.5  ->  max = 1.5
    verdict = judge(U(1, 4), {HOLD: hold, GOAL: goal})
    assert verdict.robustness == 1.5 and verdict.satisfied


def test_until_fails_when_the_hold_breaks_before_the_goal():
    hold = [1.0, 1.0, -0.3, 1.0, 1.0, 1.0]
    goal = [-1.0, -1.0, -1.0, 2.0, -1.0, -1.0]
    # t2=3 needs hold on [0,3] which includes -0.3; every earlier t2 has goal -1.
    verdict = judge(U(0, 4), {HOLD: hold, GOAL: goal})
    assert verdict.robustness == -0.3
    assert verdict.verdict == VIOLATED
    assert verdict.first_violation_t == 2.0  # once the hold broke, nothing can save it


def test_until_counts_the_goal_instant_in_the_hold():
    hold = [1.0, 1.0, -0.2]
    goal = [-1.0, -1.0, 3.0]
    assert judge(U(0, 2), {HOLD: hold, GOAL: goal}).robustness == -0.2


# --- implications: events, per-instant re-arming, predicate conditions ----------------------


def test_an_alarm_raised_twice_needs_two_visits():
    length = 40
    alarm = onsets(length, (2, 3), (20, 21))
    mu = np.full(length, -1.0)
    mu[5] = 0.5  # serves the alarm at t=2
    formula = Implies(EventRef("alarm"), F(0, 10, MU), HERE)
    verdict = judge(formula, {MU: mu}, {"alarm": alarm})
    assert verdict.verdict == VIOLATED
    assert verdict.robustness == -1.0
    assert verdict.first_violation_t == 30.0  # the second alarm's deadline

    mu[26] = 0.3  # and this one the alarm at t=20
    verdict = judge(formula, {MU: mu}, {"alarm": alarm})
    assert verdict.verdict == SATISFIED
    assert verdict.robustness == 0.3 and not verdict.vacuous


def test_an_alarm_that_stays_on_re_arms_the_obligation_at_every_instant():
    # alarm on 2..9: the instant t=9 needs a visit in [9, 14]; the visit at 4 is not enough.
    length = 30
    alarm = onsets(length, (2, 10))
    mu = np.full(length, -1.0)
    mu[4] = 0.5
    formula = Implies(EventRef("alarm"), F(0, 5, MU), HERE)
    assert judge(formula, {MU: mu}, {"alarm": alarm}).verdict == VIOLATED
    mu[12] = 0.7  # serves t = 7..9 but not t = 5, 6
    assert judge(formula, {MU: mu}, {"alarm": alarm}).first_violation_t == 10.0
    mu[12] = -1.0
    mu[10] = 0.7  # [5, 10] .. [9, 14] all contain 10; [2, 7] .. [4, 9] contain 4
    verdict = judge(formula, {MU: mu}, {"alarm": alarm})
    assert verdict.verdict == SATISFIED and verdict.robustness == 0.5


def test_a_trigger_that_never_holds_is_vacuous_at_the_cap():
    length = 12
    formula = Implies(EventRef("alarm"), F(0, 5, MU), HERE)
    verdict = judge(formula, {MU: np.full(length, -2.0)}, {"alarm": np.zeros(length, bool)})
    assert verdict.robustness == ROBUSTNESS_CAP
    assert verdict.vacuous and verdict.satisfied and verdict.complete
    assert verdict.first_violation_t is None


def test_event_conditions_combine_with_not_and_or():
    length = 20
    a = onsets(length, (2, 4))
    b = onsets(length, (3, 8))
    mu = np.full(length, -1.0)
    mu[[2, 3]] = 0.5  # serves instants 2 and 3 only (F[0,0] is "now")
    now = F(0, 0, MU)
    events = {"a": a, "b": b}
    both = Implies(EventAnd(EventRef("a"), EventRef("b")), now, HERE)  # only t=3
    assert judge(both, {MU: mu}, events).verdict == SATISFIED
    either = Implies(EventOr(EventRef("a"), EventRef("b")), now, HERE)  # t=2..7
    assert judge(either, {MU: mu}, events).verdict == VIOLATED
    a_not_b = Implies(EventAnd(EventRef("a"), EventNot(EventRef("b"))), now, HERE)  # t=2
    assert judge(a_not_b, {MU: mu}, events).robustness == 0.5
    not_a = Implies(EventNot(EventRef("a")), now, HERE)  # every t but 2, 3
    assert judge(not_a, {MU: mu}, events).robustness == -1.0


def test_a_predicate_condition_uses_its_own_robustness():
    # G(cond -> F[0,1] mu) = min_t max(-cond(t), max(mu(t), mu(t+1)))
    cond = [-2.0, 0.5, 1.0, -0.1, -3.0]
    mu = [0.0, -4.0, -0.6, -0.8, 9.0]
    # t=0: max(2, 0) = 2; t=1: max(-.5, -.6) = -.5; t=2: max(-1, -.6) = -.6;
    # t=3: max(.1, 9) = 9; t=4: max(3, 9) = 9  ->  -0.6
    formula = Implies(conj(COND), F(0, 1, MU), HERE)
    verdict = judge(formula, {COND: cond, MU: mu})
    assert verdict.robustness == pytest.approx(-0.6)
    assert verdict.verdict == VIOLATED
    assert verdict.first_violation_t == 2.0  # the instant t=1 fails once mu(2) is known


def test_nested_implications_re_arm_inside_the_outer_trigger():
    length = 20
    outer = onsets(length, (5, 6))
    inner = onsets(length, (2, 3), (10, 11))
    mu = np.full(length, -1.0)
    mu[10] = 1.0
    formula = Implies(EventRef("outer"), Implies(EventRef("inner"), F(0, 0, MU), HERE), HERE)
    events = {"outer": outer, "inner": inner}
    # From t=5 on, inner fires only at 10 (served); the inner at 2 is before the outer.
    assert judge(formula, {MU: mu}, events).robustness == 1.0
    inner[15] = True
    assert judge(formula, {MU: mu}, events).robustness == -1.0


# --- and / or of temporal formulas -------------------------------------------------------


def test_and_or_of_temporal_formulas_take_min_and_max():
    mu = [1.0, 2.0, -1.0, 0.0]
    nu = [-3.0, 0.5, 0.25, -2.0]
    reach_mu, reach_nu = F(0, 3, MU), F(0, 3, NU)  # 2.0 and 0.5
    keep_mu = G(0, 3, MU)  # -1.0
    assert judge(And(reach_mu, reach_nu), {MU: mu, NU: nu}).robustness == 0.5
    assert judge(Or(keep_mu, reach_nu), {MU: mu, NU: nu}).robustness == 0.5
    assert judge(And(keep_mu, reach_nu), {MU: mu, NU: nu}).verdict == VIOLATED


# --- windows past the end of the trace ----------------------------------------------------


def test_an_open_reach_window_is_undecided_not_satisfied():
    mu = np.full(11, -1.0)  # t = 0..10, the deadline is 15
    verdict = judge(F(0, 15, MU), {MU: mu})
    assert verdict.verdict == UNDECIDED and not verdict.satisfied
    assert not verdict.complete and verdict.deadline_beyond_end_s == 15.0
    assert verdict.robustness == -1.0  # on the samples that exist
    assert verdict.first_violation_t is None


def test_an_open_reach_window_already_met_is_satisfied_but_incomplete():
    mu = np.full(11, -1.0)
    mu[6] = 0.2
    verdict = judge(F(0, 15, MU), {MU: mu})
    assert verdict.verdict == SATISFIED and verdict.satisfied
    assert not verdict.complete and verdict.deadline_beyond_end_s == 15.0


def test_an_open_hold_window_is_undecided_until_it_breaks():
    mu = np.full(11, 1.0)
    verdict = judge(G(0, 15, MU), {MU: mu})
    assert verdict.verdict == UNDECIDED and not verdict.satisfied
    assert verdict.robustness == 1.0
    mu[4] = -0.5
    verdict = judge(G(0, 15, MU), {MU: mu})
    assert verdict.verdict == VIOLATED and verdict.first_violation_t == 4.0
    assert not verdict.complete


def test_an_obligation_triggered_near_the_end_is_open():
    length = 11  # t = 0..10
    alarm = onsets(length, (8, 9))
    mu = np.full(length, -1.0)
    formula = Implies(EventRef("alarm"), F(0, 5, MU), HERE)
    verdict = judge(formula, {MU: mu}, {"alarm": alarm})
    assert verdict.verdict == UNDECIDED and verdict.deadline_beyond_end_s == 13.0
    mu[9] = 0.1
    verdict = judge(formula, {MU: mu}, {"alarm": alarm})
    assert verdict.verdict == SATISFIED and not verdict.complete
    # The same alarm earlier is a closed obligation.
    early = onsets(length, (2, 3))
    verdict = judge(formula, {MU: mu}, {"alarm": early})
    assert verdict.complete and verdict.verdict == VIOLATED and verdict.first_violation_t == 7.0


def test_unbounded_always_is_judged_on_the_recorded_horizon():
    mu = np.full(10, 0.5)
    verdict = judge(G(0, math.inf, MU), {MU: mu})
    assert verdict.verdict == SATISFIED and verdict.complete
    mu[7] = -0.1
    assert judge(G(0, math.inf, MU), {MU: mu}).first_violation_t == 7.0


def test_unbounded_until_runs_to_the_end_of_the_horizon():
    hold = [1.0, 0.8, 0.6, 0.4, 0.2]
    goal = [-1.0, -1.0, -1.0, -1.0, 5.0]
    assert judge(U(0, math.inf), {HOLD: hold, GOAL: goal}).robustness == pytest.approx(0.2)
    assert judge(U(1, math.inf), {HOLD: hold, GOAL: goal}).robustness == pytest.approx(0.2)


# --- the report and its inputs ------------------------------------------------------------


def test_report_to_dict_has_the_report_json_shape():
    length = 6
    spec = Spec(
        (
            Item("reach", F(0, 3, MU), "reach", HERE),
            Item("keep", G(0, 5, NU), "keep", HERE),
        )
    )
    values = {MU: np.linspace(-1, 1, length), NU: np.full(length, -0.5)}
    report = evaluate_spec(spec, np.arange(length) * 1.0, values, {})
    as_dict = report.to_dict()
    assert as_dict["satisfied"] is False and report.verdict == VIOLATED
    assert list(as_dict["items"]) == ["reach", "keep"]
    assert as_dict["items"]["keep"]["robustness"] == -0.5
    assert as_dict["items"]["keep"]["satisfied"] is False
    assert as_dict["items"]["reach"]["satisfied"] is True
    assert as_dict["items"]["reach"]["robustness"] == pytest.approx(0.2)
    assert as_dict["period_s"] == 1.0 and as_dict["end_s"] == 5.0


def test_spec_walkers_find_predicates_and_events_once():
    formula = And(
        Implies(EventOr(EventRef("a"), EventNot(EventRef("b"))), F(0, 1, MU, NU), HERE),
        Implies(conj(COND), U(0, 2), HERE),
    )
    spec = Spec((Item("x", formula, "x", HERE), Item("y", G(0, 1, MU), "y", HERE)))
    assert spec_predicates(spec) == (MU, NU, COND, HOLD, GOAL)
    assert spec_events(spec) == ("a", "b")


def test_missing_event_values_are_bad_input():
    formula = Implies(EventRef("alarm"), F(0, 1, MU), HERE)
    with pytest.raises(MissionError, match="no values for event 'alarm'"):
        judge(formula, {MU: np.ones(4)})


def test_a_trace_that_does_not_start_at_mission_start_is_refused():
    spec = Spec((Item("psi", F(0, 1, MU), "psi", HERE),))
    with pytest.raises(MissionError, match="not at the mission start"):
        evaluate_spec(spec, 5.0 + np.arange(4), {MU: np.ones(4)}, {})


def test_trace_validates_its_shapes():
    with pytest.raises(ValueError, match="strictly increasing"):
        Trace(np.array([0.0, 0.1, 0.1]), np.zeros((3, 3)), {})
    with pytest.raises(ValueError, match=r"shape \(T, 3N\)"):
        Trace(np.array([0.0, 0.1]), np.zeros((2, 4)), {})
    with pytest.raises(ValueError, match="event 'alarm'"):
        Trace(np.array([0.0, 0.1]), np.zeros((2, 3)), {"alarm": [True]})
    with pytest.raises(ValueError, match="finite"):
        Trace(np.array([0.0, 0.1]), np.array([[0, 0, 0], [np.nan, 0, 0]]), {})
    trace = Trace([0.0, 0.1], [[0, 0, 0, 1, 1, 1]] * 2, {"alarm": [0, 1]})
    assert trace.robot_count == 2 and trace.events["alarm"].dtype == bool


def test_resample_keeps_headings_on_their_branch_and_holds_events():
    times = np.array([0.0, 0.13, 0.31, 0.4])
    states = np.array([[0.0, 0.0, 3.10], [1.3, 0.0, -3.12], [3.1, 0.0, -3.0], [4.0, 0.0, -2.9]])
    trace = Trace(times, states, {"alarm": [False, True, False, False]})
    assert trace.sample_period_s() is None
    grid = resample(trace, 0.1)
    assert grid.sample_period_s() == pytest.approx(0.1)
    np.testing.assert_allclose(grid.times_s, [0.0, 0.1, 0.2, 0.3, 0.4])
    np.testing.assert_allclose(grid.states[:, 0], [0.0, 1.0, 2.0, 3.0, 4.0])
    # Between 3.10 and -3.12 the heading crosses pi, not 0: |theta| stays near pi.
    assert np.all(np.abs(grid.states[:, 2]) > 2.8)
    assert grid.events["alarm"].tolist() == [False, False, True, True, False]


# --- gaps in a robot's states -------------------------------------------------------------


def judge_with_gap(formula, values: dict, unknown: dict, events: dict | None = None):
    length = len(next(iter(values.values())))
    spec = Spec((Item("psi", formula, "psi", HERE),))
    report = evaluate_spec(
        spec, np.arange(length, dtype=float),
        {p: np.asarray(v, dtype=float) for p, v in values.items()},
        {name: np.asarray(v, dtype=bool) for name, v in (events or {}).items()},
        unknown={p: np.asarray(v, dtype=bool) for p, v in unknown.items()},
    )
    return report.items["psi"]


GAP = onsets(10, (4, 7))
"""Samples 4..6 are only interpolated."""


def test_an_always_met_only_across_a_gap_is_undecided_and_rests_on_it():
    verdict = judge_with_gap(G(0, 9, MU), {MU: np.ones(10)}, {MU: GAP})
    assert verdict.verdict == UNDECIDED and verdict.rests_on_gap and not verdict.satisfied
    assert verdict.robustness == 1.0  # the interpolated value, still reported


def test_a_violation_outside_the_gap_stays_a_violation():
    mu = np.ones(10)
    mu[8] = -1.0
    verdict = judge_with_gap(G(0, 9, MU), {MU: mu}, {MU: GAP})
    assert verdict.verdict == VIOLATED and not verdict.rests_on_gap
    assert verdict.first_violation_t == 8.0


def test_an_eventually_met_outside_the_gap_stays_met_and_one_met_inside_it_is_undecided():
    mu = np.full(10, -1.0)
    mu[2] = 0.5
    assert judge_with_gap(F(0, 9, MU), {MU: mu}, {MU: GAP}).verdict == SATISFIED
    inside = np.full(10, -1.0)
    inside[5] = 0.5
    verdict = judge_with_gap(F(0, 9, MU), {MU: inside}, {MU: GAP})
    assert verdict.verdict == UNDECIDED and verdict.rests_on_gap


def test_a_predicate_condition_inside_the_gap_counts_the_other_way_round():
    # G(cond -> F[0,1] goal): goal never holds, cond false everywhere it is known. Whether
    # cond held inside the gap decides the item.
    formula = Implies(conj(COND), F(0, 1, GOAL), HERE)
    values = {COND: np.full(10, -1.0), GOAL: np.full(10, -1.0)}
    assert judge(formula, values).verdict == SATISFIED
    verdict = judge_with_gap(formula, values, {COND: GAP})
    assert verdict.verdict == UNDECIDED and verdict.rests_on_gap


def test_resampling_keeps_unknown_samples_unknown():
    trace = Trace(np.arange(5, dtype=float), np.zeros((5, 3)), {},
                  unknown={"r1": [False, False, True, False, False]})
    finer = resample(trace, 0.5)
    assert finer.unknown["r1"].tolist() == [False, False, True, True, True, True, False, False,
                                            False]
    with pytest.raises(ValueError, match="unknown samples"):
        Trace(np.arange(5, dtype=float), np.zeros((5, 3)), {}, unknown={"r1": [True]})


# --- nested windows ---------------------------------------------------------------------


def test_a_patrol_needs_a_visit_in_every_window():
    # G[0,4] F[0,2]: visits at t = 1 and t = 4 serve the instants 0..1 and 2..4.
    mu = [-1.0, 0.5, -2.0, -1.5, 0.3, -3.0, -3.0]
    verdict = judge(AlwaysEventually(conj(MU), 0, 4, 0, 2, HERE), {MU: mu})
    assert verdict.robustness == 0.3 and verdict.verdict == SATISFIED and verdict.complete
    mu[4] = -0.2  # now nothing serves the instants 2..4
    late = judge(AlwaysEventually(conj(MU), 0, 4, 0, 2, HERE), {MU: mu})
    assert late.robustness == -0.2 and late.verdict == VIOLATED
    assert late.first_violation_t == 4.0  # the instant 2 is lost at its deadline 2 + 2


def test_reach_then_stay_takes_the_best_instant_to_start_the_stay():
    # F[0,3] G[0,2]: staying from t = 2 (min 0.7) beats t = 1 (0.2), t = 0 (-1), t = 3 (-2).
    mu = [-1.0, 0.2, 0.9, 0.8, 0.7, -2.0]
    verdict = judge(EventuallyAlways(conj(MU), 0, 3, 0, 2, HERE), {MU: mu})
    assert verdict.robustness == 0.7 and verdict.verdict == SATISFIED and verdict.complete
    forever = judge(EventuallyAlways(conj(MU), 0, 3, 0, math.inf, HERE), {MU: mu})
    assert forever.robustness == -2.0 and forever.verdict == VIOLATED  # no stay to the end


def test_an_unbounded_patrol_is_undecided_at_best():
    mu = np.tile([1.0, -1.0], 10)
    verdict = judge(AlwaysEventually(conj(MU), 0, math.inf, 0, 3, HERE), {MU: mu})
    assert verdict.verdict == UNDECIDED and not verdict.complete
    assert verdict.deadline_beyond_end_s == 22.0  # the last instant's window [19, 22]
    mu[5:9] = -1.0  # the instant 5 is never served: violated whatever comes after the end
    assert judge(AlwaysEventually(conj(MU), 0, math.inf, 0, 3, HERE), {MU: mu}).verdict \
        == VIOLATED

"""The robot's safety rules without Zenoh or ptys: every combination of faults, the mode's
precedence, the latches (deadman until a fresh plan, the skew warning) and the feedback."""

from __future__ import annotations

import itertools

import pytest

from eventstl.onboard.safety import (
    HOLD_FEEDBACK,
    MOCAP_TIMEOUT_S,
    PLAN_TIMEOUT_S,
    SKEW_WARN_S,
    SKEW_WINDOW,
    WAITING_MODE,
    ClockSkew,
    Hold,
    RobotSafety,
    SafetyInputs,
)

NOW_S = 100.0
FRESH_S = NOW_S - 0.05
STALE_PLAN_S = NOW_S - PLAN_TIMEOUT_S - 0.1
STALE_MOCAP_S = NOW_S - MOCAP_TIMEOUT_S - 0.1

FAULTS = {
    # fault -> (SafetyInputs fields, the hold it must cause when the robot is not waiting)
    "asleep": ({"asleep": "r1: asleep in Passive"}, Hold.ASLEEP),
    "not_answering": ({"not_answering": "r1: no frame"}, Hold.NOT_ANSWERING),
    "tripped": ({"tripped": "r1 dropped to PASSIVE"}, Hold.TRIPPED),
    "hazard": ({"hazards": ("bump left",)}, Hold.HAZARD),
    "estop": ({"estopped": True}, Hold.ESTOP),
    "deadman": ({"deadman_tripped": True}, Hold.DEADMAN),
    "deadman_gone": ({"deadman_alive": False}, Hold.DEADMAN),
    "duplicate": ({"other_agents": 1}, Hold.DUPLICATE),
    "base_gone": ({"base_present": False}, Hold.BASE_LOST),
    "foreign_run": ({"base_problem": "another mission"}, Hold.BASE_LOST),
    "stale_plan": ({"plan_received_s": STALE_PLAN_S}, Hold.BASE_LOST),
    "run_ended": ({"base_present": False, "run_ended": True}, Hold.RUN_ENDED),
    "skew": ({"skew_s": 0.25}, Hold.CLOCK_SKEW),
    "stale_mocap": ({"mocap": True, "mocap_received_s": STALE_MOCAP_S}, Hold.NO_POSE),
    "pose_lost": ({"pose_lost": "restarted"}, Hold.POSE_UNKNOWN),
}
WAITING = {
    "no_plan": {"plan_received_s": None},
    "before_t0": {"t": -1.0},
    "no_first_fix": {"mocap": True, "mocap_received_s": None},
    "releasing_deadman": {"deadman_holding": True},
}
HEALTHY = {"now_s": NOW_S, "t": 5.0, "plan_received_s": FRESH_S, "mocap_received_s": FRESH_S}


def _inputs(*fields: dict) -> SafetyInputs:
    merged = dict(HEALTHY)
    for more in fields:
        merged.update(more)
    return SafetyInputs(**merged)


def test_a_healthy_robot_drives_and_reports_its_controller_status():
    decision = RobotSafety("r1").decide(_inputs())
    assert decision.may_drive and not decision.holds and not decision.feedback
    assert decision.mode("relaxed") == "relaxed"


@pytest.mark.parametrize("count", range(len(FAULTS) + 1))
def test_every_combination_of_faults_holds_for_each_and_the_mode_is_the_first(count):
    for names in itertools.combinations(FAULTS, count):
        if {"stale_plan", "base_gone"} <= set(names):
            continue  # the base_lost message names one cause; both are covered apart
        if "run_ended" in names and {"stale_plan", "base_gone", "foreign_run"} & set(names):
            continue  # a base that ended its run is gone: its other troubles are moot
        fields = [FAULTS[name][0] for name in names]
        expected = {FAULTS[name][1] for name in names}
        decision = RobotSafety("r1").decide(_inputs(*fields))
        assert set(decision.holds) == expected, names
        assert decision.may_drive == (not expected), names
        first = next((hold.value for hold in Hold if hold in expected), "ok")
        assert decision.mode("ok") == first, names
        assert [kind for kind, _ in decision.feedback] == [
            HOLD_FEEDBACK[hold].began for hold in Hold if hold in expected], names


@pytest.mark.parametrize("waiting", WAITING)
@pytest.mark.parametrize("fault", FAULTS)
def test_waiting_never_drives_and_a_lost_base_is_no_fault_before_the_plan_or_t0(waiting, fault):
    fields, hold = FAULTS[fault]
    decision = RobotSafety("r1").decide(_inputs(fields, WAITING[waiting]))  # waiting's win
    assert not decision.may_drive
    overridden = (fault, waiting) in {("stale_plan", "no_plan"), ("stale_mocap", "no_first_fix")}
    base_not_due = hold in (Hold.BASE_LOST, Hold.RUN_ENDED) and waiting in ("no_plan",
                                                                          "before_t0")
    expected = set() if overridden or base_not_due else {hold}
    assert set(decision.holds) == expected
    assert decision.mode("ok") == (hold.value if expected else WAITING_MODE)


def test_a_deadman_trip_holds_until_a_plan_arrives_after_it():
    safety = RobotSafety("r1")
    assert safety.decide(_inputs()).may_drive
    tripped = safety.decide(_inputs({"now_s": 101.0, "plan_received_s": 100.95,
                                     "deadman_tripped": True}))
    assert tripped.mode() == "deadman" and tripped.feedback[0][0] == "deadman"
    # The loop beats again, but the newest plan is older than the trip: still held.
    held = safety.decide(_inputs({"now_s": 101.05, "plan_received_s": 100.95}))
    assert set(held.holds) == {Hold.DEADMAN} and not held.feedback
    fresh = safety.decide(_inputs({"now_s": 101.2, "plan_received_s": 101.15}))
    assert fresh.may_drive
    assert fresh.feedback == [("deadman_cleared", "r1: " + HOLD_FEEDBACK[Hold.DEADMAN]
                               .ended_message)]


def test_a_deadman_trip_is_held_and_said_even_when_a_plan_came_in_during_that_tick():
    # After SIGCONT the agent's Zenoh thread may take a plan while the loop's first tick reads
    # the robot: the trip is still held (and reported) on that tick, cleared on the next.
    safety = RobotSafety("r1")
    assert safety.decide(_inputs()).may_drive
    tripped = safety.decide(_inputs({"now_s": 101.0, "plan_received_s": 101.01,
                                     "deadman_tripped": True}))
    assert tripped.mode() == "deadman" and tripped.feedback[0][0] == "deadman"
    cleared = safety.decide(_inputs({"now_s": 101.05, "plan_received_s": 101.01}))
    assert cleared.may_drive and cleared.feedback[0][0] == "deadman_cleared"


def test_holds_give_feedback_once_when_they_begin_change_and_end():
    safety = RobotSafety("r1")
    estop = {"estopped": True}
    assert [kind for kind, _ in safety.decide(_inputs(estop)).feedback] == ["estop"]
    assert safety.decide(_inputs(estop)).feedback == []
    bump = safety.decide(_inputs(estop, {"hazards": ("bump left",)}))
    assert [kind for kind, _ in bump.feedback] == ["hazard"]
    other = safety.decide(_inputs(estop, {"hazards": ("cliff right",)}))
    assert other.feedback == [("hazard", "r1 senses cliff right")]
    assert [kind for kind, _ in safety.decide(_inputs()).feedback] == ["hazard_cleared",
                                                                       "resume"]


def test_skew_warns_once_above_20_ms_holds_above_the_limit_and_warns_again_after_recovering():
    safety = RobotSafety("r1", skew_limit_s=0.1)
    warned = safety.decide(_inputs({"skew_s": 0.03}))
    assert warned.may_drive
    assert [kind for kind, _ in warned.feedback] == ["clock_skew_warning"]
    assert "30 ms ahead of" in warned.feedback[0][1]
    assert safety.decide(_inputs({"skew_s": 0.04})).feedback == []
    held = safety.decide(_inputs({"skew_s": -0.15}))
    assert held.mode() == "clock_skew" and "150 ms behind" in held.holds[Hold.CLOCK_SKEW]
    assert safety.decide(_inputs({"skew_s": SKEW_WARN_S / 2})).may_drive
    again = safety.decide(_inputs({"skew_s": 0.05}))
    assert [kind for kind, _ in again.feedback] == ["clock_skew_warning"]


def test_the_skew_limit_is_the_robots_setting():
    assert RobotSafety("r1", skew_limit_s=0.3).decide(_inputs({"skew_s": 0.25})).may_drive
    with pytest.raises(ValueError, match="positive"):
        RobotSafety("r1", skew_limit_s=0.0)


def test_clock_skew_is_the_lag_nearest_zero_over_a_full_window():
    skew = ClockSkew()
    for k in range(SKEW_WINDOW - 1):
        skew.add(10.0 + k, 10.0 + k - 0.2)
    assert skew.skew_s is None  # not enough plans yet
    skew.add(20.0, 19.85)  # one plan that came through fast
    assert skew.skew_s == pytest.approx(0.15)
    for k in range(SKEW_WINDOW):
        skew.add(30.0 + k, 30.0 + k + 0.12 + 0.01 * k)  # behind: negative
    assert skew.skew_s == pytest.approx(-0.12)


def _round_trips(skew, offset_s, there_s, back_s, start_t=10.0):
    """SKEW_WINDOW plans to a robot whose clock is `offset_s` ahead, each echoing the state the
    robot sent 0.1 s before it: `there_s` and `back_s` are the delays (s) each way, per plan."""
    for k in range(SKEW_WINDOW):
        sent_t = start_t + k + offset_s  # on the robot's clock
        received_t = start_t + k + there_s[k]  # on the base's
        plan_t = received_t + 0.05
        skew.add(plan_t + back_s[k] + offset_s, plan_t, echo=(sent_t, received_t))


def test_a_slow_link_is_not_a_wrong_clock_when_plans_echo_the_robots_state():
    """0.15 s each way reads as a clock 0.15 s ahead from the plans alone; the round trip
    sees no skew. A real offset is still measured under the same latency."""
    slow = [0.15] * SKEW_WINDOW
    skew = ClockSkew()
    _round_trips(skew, 0.0, slow, slow)
    assert skew.skew_s == pytest.approx(0.0, abs=1e-9)
    one_way = ClockSkew()
    for k in range(SKEW_WINDOW):
        one_way.add(10.15 + k, 10.0 + k)
    assert one_way.skew_s == pytest.approx(0.15)
    ahead = ClockSkew()
    _round_trips(ahead, 0.2, slow, slow)
    assert ahead.skew_s == pytest.approx(0.2)


def test_the_round_trip_of_least_delay_bounds_the_skew_under_jitter():
    """Uneven delays make each round trip's estimate off by half their difference; the one
    with the least total delay is taken (here 0.02 s there and back: exact)."""
    there = [0.02 + 0.03 * k for k in range(SKEW_WINDOW)]
    back = [0.02 + 0.05 * (k % 3) for k in range(SKEW_WINDOW)]
    skew = ClockSkew()
    _round_trips(skew, -0.04, there, back)
    assert skew.skew_s == pytest.approx(-0.04)
    assert RobotSafety("r1").decide(_inputs({"skew_s": skew.skew_s})).may_drive


def test_an_unknown_pose_holds_until_told_and_is_unknown_again_after_a_reconnect():
    safety = RobotSafety("r1")
    lost = safety.decide(_inputs({"pose_lost": "restarted into its run"}))
    assert lost.mode() == "pose_unknown"
    assert lost.feedback == [("pose_unknown", "r1's pose is unknown: restarted into its run; "
                              "measure it and tell it with `eventstl pose r1 X Y THETA`")]
    assert set(safety.decide(_inputs()).holds) == {Hold.POSE_UNKNOWN}  # latched
    told = safety.decide(_inputs({"pose_set": True}))
    assert told.may_drive and [kind for kind, _ in told.feedback] == ["pose_known"]
    assert safety.decide(_inputs({"pose_set": True})).may_drive  # told again: nothing held
    again = safety.decide(_inputs({"pose_set": True, "pose_lost": "link re-connected"}))
    assert set(again.holds) == {Hold.POSE_UNKNOWN}  # lost after it was told


def test_a_base_that_ended_its_run_is_no_lost_base():
    safety = RobotSafety("r1")
    assert safety.decide(_inputs()).may_drive
    ended = safety.decide(_inputs({"base_present": False, "run_ended": True}))
    assert not ended.may_drive and ended.mode() == "run_ended"
    assert ended.feedback == [("run_ended", "r1 holds its wheels: the base station ended the "
                                            "run; waiting for the next one")]
    # Said, but the base is still there: nothing to hold for.
    assert safety.decide(_inputs({"run_ended": True})).may_drive

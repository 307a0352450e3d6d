"""Per-instant bookkeeping of the nested forms under a condition, without a planner."""

from __future__ import annotations

import math

from eventstl.base_station.obligations import ArmedAfter, Obligations
from eventstl.spec.abstraction import REACH, Proposition
from eventstl.spec.ast import EventRef


def armed_at(armed: ArmedAfter, cond_at: set[float], until: float) -> list[float]:
    """The instants (0.1 s grid, up to `until`) at which the patrol is armed."""
    out = []
    for step in range(round(until * 10) + 1):
        t = round(0.1 * step, 1)
        if armed.update(t, t in cond_at):
            out.append(t)
    return out


def test_a_patrol_is_armed_from_a_after_each_instant_of_its_condition_until_b() -> None:
    """cond at 1.0-1.2 s and at 5.0 s, G[0.5, 2] F ...: armed on [1.5, 3.2] and [5.5, 7]."""
    cond = {1.0, 1.1, 1.2, 5.0}
    armed = armed_at(ArmedAfter(0.5, 2.0, 1e-9), cond, 8.0)
    expected = [round(0.1 * k, 1) for k in range(15, 33)] + \
        [round(0.1 * k, 1) for k in range(55, 71)]
    assert armed == expected


def test_an_unbounded_patrol_stays_armed_and_remembers_one_run() -> None:
    armed = ArmedAfter(1.0, math.inf, 1e-9)
    times = armed_at(armed, {2.0, 4.0, 6.0}, 30.0)
    assert times[0] == 3.0 and times[-1] == 30.0 and len(times) == 271
    assert len(armed._runs) == 1, "with b = inf only the first run can matter"


def test_a_reach_met_as_its_trigger_comes_is_met_now() -> None:
    """A robot already in the goal when the alarm comes meets that instant at once: the
    reach-then-stay's hold must be armed then (the instant was never open before the tick)."""
    obligations = Obligations(Proposition("p", "item", REACH, 0.0, 10.0, (0,), ("r1",),
                                          EventRef("alarm")))
    obligations.update(1.0, trigger_holds=False, prop_holds=True)
    assert not obligations.met_now, "nothing was open"
    obligations.update(1.1, trigger_holds=True, prop_holds=True)
    assert obligations.met_now and not obligations.is_open
    obligations.update(1.2, trigger_holds=True, prop_holds=False)
    assert not obligations.met_now and obligations.is_open

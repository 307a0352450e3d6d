"""STL -> LTL abstraction (paper Sec. V-A): timed items become controllable propositions.

Shared by the base station (which plans over the propositions) and the onboard agents (which
turn the activations in a plan into CBFs), so both sides name propositions the same way.
"""

from __future__ import annotations

from dataclasses import dataclass

from eventstl.spec.ast import Conj, EventExpr

REACH = "reach"  # F[a,b] phi, and the goal of phi1 U[a,b] phi2: phi must hold once in the window
HOLD = "hold"  # G[a,b] phi, and the hold part of an until: phi must hold all through the window


@dataclass(frozen=True)
class Proposition:
    """A controllable proposition pi_{mu,[a,b]} of the abstract LTL formula.

    `predicates` index `Abstraction.predicates` and are conjoined. `a`, `b` (s) are relative to
    the activation time t_int: the item's start (0) for top-level items, the trigger's onset for
    items under `G(cond -> ...)`. `trigger` is that antecedent, None for top-level items.
    """

    name: str
    item: str
    kind: str
    a: float
    b: float
    predicates: tuple[int, ...]
    robots: tuple[str, ...]
    trigger: EventExpr | Conj | None


@dataclass(frozen=True)
class Activation:
    """One CBF a plan switches on for one robot: proposition `prop` of `item`, active on
    [t_int + a, t_int + b] (s, mission time); h0 is the proposition's h at t_int."""

    prop: str
    item: str
    robot: str
    t_int: float
    a: float
    b: float
    h0: float

"""What a plan switches on: one CBF for one robot, as the planner chooses it and the robot's
controller enforces it.

The planner (base station) makes activations, the wire carries them (wire/messages.py
`ActivationPayload`), the controllers (onboard, and the fast simulator) turn them into CBFs.
A neutral module, so the wire does not load the mission parser to carry a plan. Depends on
nothing else in eventstl.
"""

from __future__ import annotations

from dataclasses import dataclass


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

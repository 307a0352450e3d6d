"""The mission on the wire: its payload built from a spec Mission, parsed back, and the bounds
a plan of that mission keeps.

The one place the wire meets the mission parser (spec): the base station serves the mission,
agents and the world parse it back from its text, and agents refuse plans that switch on
what their mission does not have. wire/messages.py defines the payload itself.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

from eventstl.spec.abstraction import Abstraction, Proposition, abstract
from eventstl.spec.ast import Mission
from eventstl.spec.mission import parse_mission_text
from eventstl.wire.messages import (
    WIRE_VERSION,
    MissionItem,
    MissionPayload,
    MissionProposition,
    MissionRobot,
    PlanPayload,
    end_to_wire,
)


def mission_payload(
    mission: Mission,
    propositions: Sequence[Proposition],
    t0_ns: int,
    rate_hz: float,
    abstraction: Abstraction | None = None,
) -> MissionPayload:
    """The mission as the base station serves it; `t0_ns` is mission start (Unix ns).

    Each proposition carries its predicates' text, looked up in `abstraction` (the one the
    propositions come from); without it the mission is abstracted again (about 1 ms).
    """
    if abstraction is None and propositions:
        abstraction = abstract(mission)
    return MissionPayload(
        v=WIRE_VERSION,
        name=mission.name,
        t0=int(t0_ns),
        source=mission.source_text,
        source_path=mission.source_path,
        robots=[MissionRobot(id=robot.name, model=robot.model,
                             start=tuple(float(value) for value in robot.start),
                             max_speed=None if robot.max_speed is None
                             else tuple(float(value) for value in robot.max_speed))
                for robot in mission.robots],
        events=list(mission.events),
        items=[MissionItem(name=item.name, text=item.text) for item in mission.spec.items],
        propositions=[MissionProposition(name=proposition.name, item=proposition.item,
                                         kind=proposition.kind, a=float(proposition.a),
                                         b=end_to_wire(proposition.b),
                                         robots=list(proposition.robots),
                                         predicate=abstraction.predicate_text(proposition))
                      for proposition in propositions],
        rate_hz=float(rate_hz),
    )


def mission_from_payload(payload: MissionPayload) -> Mission:
    """The Mission of a (decoded) mission payload, parsed from its source text.

    Parsing the text, not trusting the structured fields, keeps one parser the authority;
    errors point into `source_path` as the base station loaded it.
    """
    return parse_mission_text(payload.source, payload.source_path)


@dataclass(frozen=True)
class PlanBounds:
    """What a plan of one mission may switch on: each (proposition, item, robot) of the
    mission at most once, so at most propositions x robots activations.

    A schema-valid plan can still carry thousands of activations (each one a QP row on the
    robot); `problem` refuses it in O(1) by its length before looking at any entry.
    """

    pairs: frozenset[tuple[str, str, str]]

    @classmethod
    def of(cls, propositions: Sequence[Proposition]) -> PlanBounds:
        return cls(frozenset((prop.name, prop.item, robot)
                             for prop in propositions for robot in prop.robots))

    def problem(self, payload: PlanPayload) -> str | None:
        """Why a (decoded) plan is not a plan of this mission, or None."""
        active = payload.active
        if len(active) > len(self.pairs):
            return (f"activates {len(active)} CBFs; the mission has at most "
                    f"{len(self.pairs)} (propositions x robots)")
        seen: set[tuple[str, str, str]] = set()
        for entry in active:
            pair = (entry.prop, entry.item, entry.robot)
            if pair not in self.pairs:
                return (f"activates {pair[0]} of {pair[1]} for {pair[2]}, which the mission "
                        "does not have: is the base station running another mission?")
            if pair in seen:
                return f"activates {pair[0]} for {pair[2]} twice"
            seen.add(pair)
        return None

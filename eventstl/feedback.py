"""What eventstl tells the user about a mission: the feedback kinds and the a-priori record.

One enum names every kind, so the producers (the a-priori checks, the planner, the controllers,
the agents, the base station) and the readers (the CLI, the plots, the tests) cannot drift
apart. The kinds are a `str` enum: on the wire, in logs and in report.json they stay the plain
strings they always were. Depends on nothing else in eventstl.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from enum import Enum


class FeedbackKind(str, Enum):
    """Every kind of feedback record, grouped by who sends it."""

    # a priori (`eventstl check`, and the base station before a run)
    CONFLICT = "conflict"
    INADMISSIBLE_EVENTS = "inadmissible_events"
    REALIZABILITY = "realizability"
    TIMING = "timing"
    # the planner
    SPEC_VIOLATED = "spec_violated"
    DEADLINE_MISSED = "deadline_missed"
    EVENT_RISK = "event_risk"
    # a robot's controller
    DEADLOCK = "deadlock"
    DEADLINE_UNREACHABLE = "deadline_unreachable"
    QP_INFEASIBLE = "qp_infeasible"
    CONTROLLER_STOPPED = "controller_stopped"
    # a robot's agent: its holds beginning and ending, and what it was told
    ROBOT_ASLEEP = "robot_asleep"
    ROBOT_AWAKE = "robot_awake"
    ROBOT_NOT_ANSWERING = "robot_not_answering"
    ROBOT_ANSWERING = "robot_answering"
    ROBOT_TRIPPED = "robot_tripped"
    ROBOT_RECOVERED = "robot_recovered"
    HAZARD = "hazard"
    HAZARD_CLEARED = "hazard_cleared"
    ESTOP = "estop"
    RESUME = "resume"
    DEADMAN = "deadman"
    DEADMAN_CLEARED = "deadman_cleared"
    DUPLICATE_AGENT = "duplicate_agent"
    DUPLICATE_AGENT_GONE = "duplicate_agent_gone"
    BASE_LOST = "base_lost"
    BASE_BACK = "base_back"
    RUN_ENDED = "run_ended"  # the base ended its run cleanly; its robots hold, saying so
    CLOCK_SKEW_HOLD = "clock_skew_hold"
    CLOCK_SKEW_OK = "clock_skew_ok"
    CLOCK_SKEW_WARNING = "clock_skew_warning"
    NO_POSE = "no_pose"
    POSE_BACK = "pose_back"
    POSE_UNKNOWN = "pose_unknown"
    POSE_KNOWN = "pose_known"
    POSE_SET = "pose_set"
    # the base station about its fleet and its network
    ROBOT_LOST = "robot_lost"
    ROBOT_REJOINED = "robot_rejoined"
    CLOCK_SKEW = "clock_skew"
    BAD_PAYLOAD = "bad_payload"
    DUPLICATE_ROBOT = "duplicate_robot"
    DUPLICATE_RESOLVED = "duplicate_resolved"
    ROBOT_MISSING = "robot_missing"
    STATE_GAP = "state_gap"
    ROBOT_OUT_OF_STEP = "robot_out_of_step"
    ROBOT_IN_STEP = "robot_in_step"
    BATTERY_UNKNOWN = "battery_unknown"

    def __str__(self) -> str:
        """The plain string, so f-strings and %s print `deadline_missed` on every Python."""
        return self.value

    __hash__ = str.__hash__
    """Hash as the string, so a kind decoded from the wire is found in a set of members."""


VIOLATION_KINDS = frozenset({FeedbackKind.SPEC_VIOLATED, FeedbackKind.DEADLINE_MISSED})
"""Planner feedback that means the run has violated its mission: `base` then exits 1."""


@dataclass(frozen=True)
class FeedbackRecord:
    """One run-time feedback record of the planner or a controller: at mission time `t` (s),
    about `items`, naming the `robots` and `events` involved."""

    t: float
    kind: FeedbackKind
    items: tuple[str, ...]
    message: str
    robots: tuple[str, ...] = ()
    events: tuple[str, ...] = ()


class Severity(str, Enum):
    """How much an a-priori finding matters: a warning fails `check --strict`."""

    WARNING = "warning"
    INFO = "info"

    def __str__(self) -> str:
        return self.value


@dataclass(frozen=True)
class Feedback:
    """One piece of a-priori feedback, in plain words and as data.

    `data` holds the numbers behind the message (JSON-ready).
    """

    kind: FeedbackKind
    severity: Severity
    items: tuple[str, ...]
    robots: tuple[str, ...]
    propositions: tuple[str, ...]
    events: tuple[str, ...]
    message: str
    data: Mapping[str, object] = field(default_factory=dict)

    def to_dict(self) -> dict[str, object]:
        return {
            "kind": self.kind.value,
            "severity": self.severity.value,
            "items": list(self.items),
            "robots": list(self.robots),
            "propositions": list(self.propositions),
            "events": list(self.events),
            "message": self.message,
            "data": dict(self.data),
        }

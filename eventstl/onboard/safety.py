"""The onboard agent's safety state machine, transport-free: when a robot may drive, and why not.

`RobotAgent` gathers what it knows each tick (the Create's state, the plan's age, the base's
liveliness, estop, the deadman watchdog, the clock skew, the motion-capture age) into
`SafetyInputs`; `RobotSafety.decide()` returns a `SafetyDecision`: the reasons to hold the
wheels (in `Hold` order, the published `mode` is the first), whether the controller is still
waiting (starting up, no feedback), and the feedback for holds that began or ended. Kept apart
from Zenoh and the serial port so every combination is unit-tested without either (as
`BaseStationCore` is for the base station).

Latches (state kept across ticks): a deadman trip holds until a plan arrives after it (a
frozen or overrunning loop never drives on a stale plan); an unknown odometry pose holds until
an operator tells the pose (`eventstl pose`), never reset silently; a clock-skew warning is
given once until the skew is back below SKEW_WARN_S. `ClockSkew` measures the skew over the last
SKEW_WINDOW plans.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field
from enum import Enum

from eventstl.feedback import FeedbackKind
from eventstl.onboard.limits import DEFAULT_SKEW_LIMIT_S

PLAN_TIMEOUT_S = 0.4
MOCAP_TIMEOUT_S = 0.5
SKEW_WARN_S = 0.02
"""Above this the robot warns once (`clock_skew_warning` feedback) and keeps driving."""
SKEW_WINDOW = 10
"""Plans (2 s at the base's 5 Hz) over which the skew is taken (`ClockSkew`)."""


class Hold(Enum):
    """Why the wheels are held, in order of precedence; the value is the published mode."""

    ASLEEP = "asleep"
    NOT_ANSWERING = "not_answering"
    TRIPPED = "tripped"
    HAZARD = "hazard"
    ESTOP = "estop"
    DEADMAN = "deadman"
    DUPLICATE = "duplicate"
    BASE_LOST = "base_lost"
    RUN_ENDED = "run_ended"
    CLOCK_SKEW = "clock_skew"
    NO_POSE = "no_pose"
    POSE_UNKNOWN = "pose_unknown"


WAITING_MODE = "waiting"


@dataclass(frozen=True)
class HoldFeedback:
    """Feedback kinds of a hold: when it begins, when it ends (and the message then)."""

    began: FeedbackKind
    ended: FeedbackKind
    ended_message: str


HOLD_FEEDBACK: dict[Hold, HoldFeedback] = {
    Hold.ASLEEP: HoldFeedback(FeedbackKind.ROBOT_ASLEEP, FeedbackKind.ROBOT_AWAKE,
                              "the Create 2 is awake and answers again"),
    Hold.NOT_ANSWERING: HoldFeedback(FeedbackKind.ROBOT_NOT_ANSWERING,
                                     FeedbackKind.ROBOT_ANSWERING, "the Create 2 answers again"),
    Hold.TRIPPED: HoldFeedback(FeedbackKind.ROBOT_TRIPPED, FeedbackKind.ROBOT_RECOVERED,
                               "the Create 2 is back in its mode"),
    Hold.HAZARD: HoldFeedback(FeedbackKind.HAZARD, FeedbackKind.HAZARD_CLEARED,
                              "no bump, cliff or wheel drop any more"),
    Hold.ESTOP: HoldFeedback(FeedbackKind.ESTOP, FeedbackKind.RESUME, "estop released"),
    Hold.DEADMAN: HoldFeedback(FeedbackKind.DEADMAN, FeedbackKind.DEADMAN_CLEARED,
                               "the control loop is beating again and has a fresh plan"),
    Hold.DUPLICATE: HoldFeedback(FeedbackKind.DUPLICATE_AGENT, FeedbackKind.DUPLICATE_AGENT_GONE,
                                 "no other agent runs as this robot any more"),
    Hold.BASE_LOST: HoldFeedback(FeedbackKind.BASE_LOST, FeedbackKind.BASE_BACK,
                                 "the base station's plan is back"),
    Hold.RUN_ENDED: HoldFeedback(FeedbackKind.RUN_ENDED, FeedbackKind.BASE_BACK,
                                 "a base station's plan is back"),
    Hold.CLOCK_SKEW: HoldFeedback(FeedbackKind.CLOCK_SKEW_HOLD, FeedbackKind.CLOCK_SKEW_OK,
                                  "the clock agrees with the base station's again"),
    Hold.NO_POSE: HoldFeedback(FeedbackKind.NO_POSE, FeedbackKind.POSE_BACK,
                               "motion-capture poses are back"),
    Hold.POSE_UNKNOWN: HoldFeedback(FeedbackKind.POSE_UNKNOWN, FeedbackKind.POSE_KNOWN,
                                    "its odometry continues from the pose it was told"),
}


@dataclass(frozen=True)
class SafetyInputs:
    """What the agent knows at one tick. Times: `now_s` and `*_received_s` are monotonic s;
    `t` is mission time s."""

    now_s: float
    t: float
    asleep: str | None = None
    """Why the Create 2 is taken to be asleep (silent after the OI's sleep time in Passive
    mode), None if it is not."""
    not_answering: str | None = None
    """Why the Create 2 gives no sensor frame (or the port failed), None if it answers."""
    tripped: str | None = None
    """Why the Create left the commanded OI mode, None if it is in it."""
    hazards: tuple[str, ...] = ()
    """Bumps, cliffs and wheel drops sensed now."""
    estopped: bool = False
    base_present: bool = True
    """A base station's liveliness token is up."""
    run_ended: bool = False
    """The base station said it ended its run: its plans stopping and its token going are
    then no fault."""
    base_problem: str | None = None
    """Why the base station's run cannot be followed (asking which run it serves, another
    mission), None if it can."""
    plan_received_s: float | None = None
    """When the latest plan arrived; None before the first."""
    deadman_tripped: bool = False
    """The watchdog stopped the wheels since the last tick (the loop was silent too long)."""
    deadman_alive: bool = True
    deadman_holding: bool = False
    """The watchdog holds the wheels stopped until released (at start-up, after a trip): this
    tick must hold them too, so that its release is true."""
    other_agents: int = 0
    """Live Zenoh sessions besides this agent's whose liveliness token claims this robot id
    (another computer configured as it, an orphaned agent of an earlier run)."""
    mocap: bool = False
    """The pose comes from motion capture (`--pose mocap`)."""
    mocap_received_s: float | None = None
    """When the latest motion-capture fix arrived; None before the first."""
    skew_s: float | None = None
    """This robot's mission clock minus the base station's (`ClockSkew.skew_s`), None while
    unknown."""
    pose_lost: str | None = None
    """Why the odometry pose became unknown at this tick (a restart into a run this robot was
    already in, a re-connected serial link), None if it did not."""
    pose_set: bool = False
    """An operator told the robot its pose at this tick."""


@dataclass(frozen=True)
class SafetyDecision:
    """What the agent must do this tick."""

    holds: dict[Hold, str]
    """Reasons to hold the wheels, each with its message."""
    waiting: bool
    """Not a fault: no plan yet, mission time before 0, no first motion-capture fix, or the
    one tick that releases the deadman watchdog."""
    feedback: list[tuple[FeedbackKind, str]] = field(default_factory=list)
    """(kind, message) for holds that began, changed or ended, and skew warnings."""

    @property
    def may_drive(self) -> bool:
        return not self.holds and not self.waiting

    def mode(self, controller_status: str | None = None) -> str:
        """The published mode: the first hold, else waiting, else the controller's status."""
        for hold in Hold:
            if hold in self.holds:
                return hold.value
        if self.waiting or controller_status is None:
            return WAITING_MODE
        return controller_status


class ClockSkew:
    """This robot's mission clock against the base station's, from the plans' stamps.

    A plan alone gives a lag, the skew plus the network delay, so a slow link would read as a
    clock ahead. A plan that echoes this robot's last state (sent at t1 on this clock, received
    at t2 on the base's), itself sent at t3 and received here at t4, is a round trip, as NTP
    uses: skew = ((t1 - t2) + (t4 - t3)) / 2, exact when the two ways take as long, off by at
    most half the round-trip delay (t4 - t1) - (t3 - t2); the window's round trip of least
    delay is taken. Without echoes (an older base station) the lag nearest zero is.
    """

    def __init__(self, window: int = SKEW_WINDOW) -> None:
        self._lags_s: deque[float] = deque(maxlen=window)
        self._round_trips: deque[tuple[float, float]] = deque(maxlen=window)
        """(round-trip delay s, skew s) per echoing plan."""

    def add(self, local_t: float, plan_t: float,
            echo: tuple[float, float] | None = None) -> None:
        """One plan: stamped `plan_t` (base mission time s), received at local mission time
        `local_t`, echoing (t of this robot's state, base mission time it arrived) if given."""
        self._lags_s.append(local_t - plan_t)
        if echo is None:
            return
        sent_t, received_t = echo
        delay_s = (local_t - sent_t) - (plan_t - received_t)
        if delay_s >= 0.0:  # a negative delay is no round trip (a state of another t0)
            self._round_trips.append((delay_s, 0.5 * ((sent_t - received_t)
                                                      + (local_t - plan_t))))

    @property
    def skew_s(self) -> float | None:
        """Positive: this clock is ahead; None until the window is full."""
        if len(self._lags_s) < self._lags_s.maxlen:
            return None
        if self._round_trips:
            return min(self._round_trips)[1]
        return min(self._lags_s, key=abs)


class RobotSafety:
    """The state machine behind `decide()`: latches and the holds of the previous tick."""

    def __init__(self, robot_id: str, *, skew_limit_s: float = DEFAULT_SKEW_LIMIT_S) -> None:
        if not math.isfinite(skew_limit_s) or skew_limit_s <= 0.0:
            raise ValueError(f"the clock-skew limit must be a positive number of s, "
                             f"got {skew_limit_s!r}")
        self.robot_id = robot_id
        self.skew_limit_s = skew_limit_s
        self._holds: dict[Hold, str] = {}
        self._deadman_trip_s: float | None = None
        self._pose_lost: str | None = None
        self._skew_warned = False

    @property
    def holds(self) -> dict[Hold, str]:
        """The holds of the last decision."""
        return self._holds

    def decide(self, inputs: SafetyInputs) -> SafetyDecision:
        holds: dict[Hold, str] = {}
        me = self.robot_id
        if inputs.asleep is not None:
            holds[Hold.ASLEEP] = inputs.asleep
        if inputs.not_answering is not None:
            holds[Hold.NOT_ANSWERING] = inputs.not_answering
        if inputs.tripped is not None:
            holds[Hold.TRIPPED] = inputs.tripped
        if inputs.hazards:
            holds[Hold.HAZARD] = f"{me} senses {', '.join(inputs.hazards)}"
        if inputs.estopped:
            holds[Hold.ESTOP] = f"{me} is emergency-stopped until `resume`"
        deadman = self._deadman(inputs)
        if deadman is not None:
            holds[Hold.DEADMAN] = deadman
        if inputs.other_agents:
            holds[Hold.DUPLICATE] = (
                f"{me} stopped: {inputs.other_agents} other agent(s) run as {me} (a second "
                f"computer configured as {me}, or an orphaned agent); stop all but one")
        waiting = inputs.plan_received_s is None or inputs.t < 0.0
        base = self._base_problem(inputs)
        if not waiting and base is not None and inputs.run_ended:
            holds[Hold.RUN_ENDED] = (f"{me} holds its wheels: the base station ended the run; "
                                     "waiting for the next one")
        elif not waiting and base is not None:
            holds[Hold.BASE_LOST] = f"{me} stopped: {base}"
        feedback: list[tuple[FeedbackKind, str]] = []
        skew_s = inputs.skew_s
        if skew_s is None or abs(skew_s) <= SKEW_WARN_S:
            self._skew_warned = False
        elif abs(skew_s) > self.skew_limit_s:
            holds[Hold.CLOCK_SKEW] = (f"{me} stopped: {self._skew_text(skew_s)} (limit "
                                      f"{self.skew_limit_s:g} s): synchronise the clocks")
        elif not self._skew_warned:
            self._skew_warned = True
            feedback.append((FeedbackKind.CLOCK_SKEW_WARNING,
                             f"{me}: {self._skew_text(skew_s)} (warning above "
                             f"{SKEW_WARN_S:g} s, hold above {self.skew_limit_s:g} s)"))
        if inputs.mocap:
            if inputs.mocap_received_s is None:
                waiting = True
            elif inputs.now_s - inputs.mocap_received_s > MOCAP_TIMEOUT_S:
                holds[Hold.NO_POSE] = (f"{me} stopped: no motion-capture pose for more than "
                                       f"{MOCAP_TIMEOUT_S:g} s")
        if inputs.pose_set:
            self._pose_lost = None
        if inputs.pose_lost is not None:
            self._pose_lost = inputs.pose_lost
        if self._pose_lost is not None:
            holds[Hold.POSE_UNKNOWN] = (f"{me}'s pose is unknown: {self._pose_lost}; measure it "
                                        f"and tell it with `eventstl pose {me} X Y THETA`")
        waiting = waiting or inputs.deadman_holding
        feedback[:0] = self._transitions(holds)
        return SafetyDecision(holds=holds, waiting=waiting, feedback=feedback)

    def _deadman(self, inputs: SafetyInputs) -> str | None:
        if not inputs.deadman_alive:
            return f"{self.robot_id} stopped: the deadman watchdog is gone; restarting it"
        if inputs.deadman_tripped:
            # Held (and said) at least on the tick that sees the trip: a plan that came in
            # while this tick read the robot clears it on the next one.
            self._deadman_trip_s = inputs.now_s
        elif self._deadman_trip_s is None:
            return None
        elif (inputs.plan_received_s is not None
              and inputs.plan_received_s > self._deadman_trip_s):
            self._deadman_trip_s = None
            return None
        return (f"{self.robot_id} stopped by its deadman: the control loop was silent for too "
                "long (frozen, overrun or blocked); waiting for a fresh plan")

    @staticmethod
    def _base_problem(inputs: SafetyInputs) -> str | None:
        if not inputs.base_present:
            return "the base station's liveliness token is gone"
        if inputs.base_problem is not None:
            return inputs.base_problem
        if inputs.plan_received_s is not None and (
                inputs.now_s - inputs.plan_received_s > PLAN_TIMEOUT_S):
            return f"no plan for more than {PLAN_TIMEOUT_S:g} s"
        return None

    @staticmethod
    def _skew_text(skew_s: float) -> str:
        direction = "ahead of" if skew_s > 0 else "behind"
        return f"the mission clock is {abs(skew_s) * 1000:.0f} ms {direction} the base station's"

    def _transitions(self, holds: dict[Hold, str]) -> list[tuple[FeedbackKind, str]]:
        """Feedback for holds that began, changed or ended since the last tick."""
        feedback = []
        for hold in Hold:
            kinds = HOLD_FEEDBACK[hold]
            message = holds.get(hold)
            if message is not None and message != self._holds.get(hold):
                feedback.append((kinds.began, message))
            elif message is None and hold in self._holds:
                feedback.append((kinds.ended, f"{self.robot_id}: {kinds.ended_message}"))
        self._holds = holds
        return feedback

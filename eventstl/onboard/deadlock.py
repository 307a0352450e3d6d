"""Deadlock detection for one robot: reach goals open, no progress, so detour or report.

In a dense crossing the separation rows can cancel every robot's nominal command at once
(each robot's safe command is zero) and a CBF-QP stays there. No safety row is ever relaxed to
get out: instead the nominal command is turned to the robot's right (`NominalController`'s
detour) while the robot is stalled. Every robot applies the same rule, so in a symmetric jam
they all circulate the same way, like traffic on a roundabout, and slip past each other. The
robots holding a stalled one back may have nowhere to be: a robot with no reach open gives way
to a neighbour pressing on their separation (`NominalController`, `give_way_m`).

Progress is the sum of h over the robot's open REACH predicates (m for distances): it must
rise by `progress` within `stall_time_s`, else the robot is stalled. A stalled robot whose
commands have also kept it (nearly) still for `stall_time_s` is deadlocked and detours; one
that still moves (edging around a crowd, squeezing into a goal between parked robots) is left
to its QP, which does better there than a detour. A set of open goals that changes starts
afresh. A stalled robot is reported when its spare time, the time left to its nearest
deadline minus what it needs at full speed, falls below `report_spare_s`, so the user learns
about a jam the rule has not resolved while the deadline is still ahead; once per set of goals
until the spare time recovers, not again after each short spurt.
"""

from __future__ import annotations

import math
from dataclasses import dataclass


@dataclass(frozen=True)
class DeadlockSettings:
    stall_time_s: float = 1.0
    """No progress (and, to detour, no motion) for this long with a reach goal open."""
    stop_speed_m_s: float = 0.05
    """A command moving the control point slower than this keeps the robot still."""
    progress: float = 0.05
    """How much the summed h of the open goals must rise to count as progress (m, rad)."""
    detour_rad: float = math.pi / 2.0
    """While deadlocked the nominal command turns this far to the robot's right."""
    detour_time_s: float = 3.0
    """A detour lasts at least this long once started."""
    report_spare_s: float = 3.0
    """Report a deadlock when the spare time to the nearest deadline falls below this (s)."""


@dataclass(frozen=True)
class DeadlockVerdict:
    """What the controller does this tick: detour (turn the nominal command right), report
    (new this tick: deadlocked with too little spare time left), and for how long (s) the
    robot has made no progress."""

    detour: bool
    report: bool
    stalled_s: float


CLEAR = DeadlockVerdict(detour=False, report=False, stalled_s=0.0)


class DeadlockMonitor:
    """Tracks one robot's progress towards its open reach goals over mission time (s)."""

    def __init__(self, settings: DeadlockSettings) -> None:
        self.settings = settings
        self._goals: tuple[object, ...] = ()
        self._best = 0.0
        self._since = 0.0
        self._detour_until = -math.inf
        self._reported = False
        self._still_since = 0.0

    def clear(self) -> DeadlockVerdict:
        """No goal is open: nothing to be deadlocked about."""
        self._goals = ()
        self._detour_until = -math.inf
        self._reported = False
        return CLEAR

    def update(
        self,
        t: float,
        goals: tuple[object, ...],
        progress: float,
        spare_s: float,
        speed_m_s: float,
    ) -> DeadlockVerdict:
        """The verdict at time t (s) for open `goals` (any hashable keys), their summed h, the
        spare time (s) to the nearest of their deadlines (inf without one) and the speed of
        the control point under the previous command (m/s)."""
        settings = self.settings
        if speed_m_s >= settings.stop_speed_m_s:
            self._still_since = t
        if goals != self._goals:
            self._goals = goals
            self._best = progress
            self._since = t
            self._still_since = t
            self._detour_until = -math.inf
            self._reported = False
        elif progress >= self._best + settings.progress:
            self._best = progress
            self._since = t
        if spare_s >= settings.report_spare_s:
            self._reported = False
        stalled = t - self._since
        still = t - self._still_since
        if min(stalled, still) >= settings.stall_time_s and t >= self._detour_until:
            self._detour_until = t + settings.detour_time_s
        report = (
            stalled >= settings.stall_time_s
            and spare_s < settings.report_spare_s
            and not self._reported
        )
        self._reported = self._reported or report
        return DeadlockVerdict(detour=t < self._detour_until, report=report, stalled_s=stalled)

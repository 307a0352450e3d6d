"""An agent's estop latch, transport-free: operators' commands and the base station's broadcast.

Operators' `estop` commands latch and release it (the fast path: a stop reaches the wheels
without passing through the base station's loop). The base station's `estop/state` broadcast
only ever latches it: an agent that missed the command, or started during the stop, stops too;
a broadcast saying "not latched" never releases a robot, because a resume is an operator's
word, as it always was.

One race is handled: a broadcast the base sent just before it heard a resume can reach the
agent just after the resume did. A latched broadcast is therefore taken as stale while the
base has not yet broadcast the release, for at most STALE_AFTER_RESUME_S after the resume;
after that it latches again (a base station that never heard the resume keeps the fleet
stopped, the safe side).
"""

from __future__ import annotations

STALE_AFTER_RESUME_S = 1.0
"""How long after a resume (s) a latched broadcast may be one sent before the base heard it."""


class EstopLatch:
    """Whether the robot is estopped; times are monotonic s."""

    def __init__(self) -> None:
        self.latched = False
        self._resumed_s: float | None = None  # a resume the base has not confirmed yet

    def command(self, stop: bool, now_s: float) -> bool:
        """An operator's estop (True) or resume (False); returns the latch."""
        self.latched = stop
        self._resumed_s = None if stop else now_s
        return self.latched

    def broadcast(self, stop: bool, now_s: float) -> bool:
        """The base station's word on the fleet's latch; True if it stops the robot now."""
        if not stop:
            self._resumed_s = None  # the base has the resume: later latches are real
            return False
        if self._resumed_s is not None and now_s - self._resumed_s < STALE_AFTER_RESUME_S:
            return False
        newly = not self.latched
        self.latched, self._resumed_s = True, None
        return newly

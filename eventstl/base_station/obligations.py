"""Per-instant bookkeeping of the obligations a timed proposition has opened.

`G(alarm -> F[0,10] mu)` asks, for EVERY instant s at which alarm holds, for some t in
[s, s+10] with mu. An obligation therefore re-arms while the alarm stays on, and its activation
time t_int is the earliest instant whose obligation is still open: the alarm's onset, or the
first instant after mu last held (docs/architecture.md, "Known traps"). Top-level items open
one obligation at t = 0.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

from eventstl.spec.abstraction import HOLD, Proposition


@dataclass(frozen=True)
class Window:
    """The absolute mission-time window (s) in which a proposition's CBF must act.

    For REACH, mu must hold once in [start, end]; for HOLD, throughout it. `t_int` is the
    activation time the window was derived from (start - a).
    """

    t_int: float
    start: float
    end: float


class Obligations:
    """Open instants of one proposition and the window they demand now.

    REACH instants are kept as the sampled mission times (s) at which the trigger held, so the
    bookkeeping is exact at the control rate and bounded by b * rate entries; HOLD keeps only
    the first and last, which is all its window needs (it may over-hold across a gap in the
    trigger shorter than b, never under-hold).
    """

    def __init__(self, prop: Proposition) -> None:
        self.prop = prop
        self.met_now = False
        self._open: deque[float] = deque()
        if prop.trigger is None:
            self._open.append(0.0)

    def update(self, t: float, trigger_holds: bool, prop_holds: bool) -> list[float]:
        """Advance to mission time t (s); return the instants whose deadline passed unmet.
        `met_now` is then whether mu met an open instant (one opened now included)."""
        a, b = self.prop.a, self.prop.b
        self.met_now = False
        if self.prop.kind == HOLD:
            # Only the first and last open instants shape the union window, so keep just
            # those (a trigger held under an unbounded G would otherwise grow without end).
            if self.prop.trigger is not None and trigger_holds:
                if len(self._open) == 2:
                    self._open[-1] = t
                else:
                    self._open.append(t)
            if self._open and self._open[-1] + b < t:
                self._open.clear()
            return []
        if self.prop.trigger is not None and trigger_holds:
            self._open.append(t)
        missed = []
        while self._open and self._open[0] + b < t:
            missed.append(self._open.popleft())
        if prop_holds:
            while self._open and self._open[0] + a <= t:
                self._open.popleft()
                self.met_now = True
        return missed

    def window(self) -> Window | None:
        """The window of the oldest open instant (REACH), or the union of all open (HOLD)."""
        if not self._open:
            return None
        first = self._open[0]
        end = (self._open[-1] if self.prop.kind == HOLD else first) + self.prop.b
        return Window(t_int=first, start=first + self.prop.a, end=end)

    @property
    def is_open(self) -> bool:
        return bool(self._open)


class ArmedAfter:
    """Whether a patrol under `G(cond -> G[a,b] F[c,d] phi)` is armed at t: iff cond held at
    some sampled instant s with s + a <= t <= s + b (s).

    Kept as the runs [first, last] of instants at which cond held; a run that ended more than
    b ago can arm nothing again and is dropped, and with b = inf only the first run matters, so
    it is bounded by the onsets of cond within b seconds.
    """

    def __init__(self, a: float, b: float, tolerance_s: float) -> None:
        self.a, self.b, self.tolerance_s = a, b, tolerance_s
        self._runs: deque[list[float]] = deque()
        self._holding = False

    def update(self, t: float, cond_holds: bool) -> bool:
        """Advance to mission time t (s) with cond's value now; whether the patrol is armed."""
        if cond_holds and self._holding:
            self._runs[-1][1] = t
        elif cond_holds and not (self._runs and math.isinf(self.b)):
            self._runs.append([t, t])
        self._holding = cond_holds and bool(self._runs)
        while self._runs and self._runs[0][1] + self.b < t - self.tolerance_s:
            self._runs.popleft()
        return bool(self._runs) and self._runs[0][0] + self.a <= t + self.tolerance_s

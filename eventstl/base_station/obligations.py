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
from collections.abc import Sequence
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

    `snapshot()`/`restore()` carry this history through a base station restart (the journal):
    the instants at which cond rose are what the per-instant obligations after them need.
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

    def snapshot(self) -> dict[str, object]:
        """The history as JSON data: the runs (mission s), whether cond held at the last
        update."""
        return {"runs": [list(run) for run in self._runs], "holding": self._holding}

    def checked(self, snapshot: object) -> ArmingHistory:
        """A `snapshot()` as an `ArmingHistory`; ValueError if it is not one of this patrol's."""
        if not isinstance(snapshot, dict):
            raise ValueError("an arming history is not an object")
        runs, holding = snapshot.get("runs"), snapshot.get("holding")
        if not (isinstance(runs, list) and isinstance(holding, bool)
                and all(isinstance(run, list) and len(run) == 2 and _finite_pair(run)
                        and run[0] <= run[1] for run in runs)):
            raise ValueError("not an arming history of this patrol")
        return ArmingHistory(tuple((float(first), float(last)) for first, last in runs),
                             holding)

    def restore(self, history: ArmingHistory) -> None:
        """Continue from a `checked()` snapshot."""
        self._runs = deque([first, last] for first, last in history.runs)
        self._holding = history.holding


@dataclass(frozen=True)
class ArmingHistory:
    """What `ArmedAfter` keeps: the runs (first, last) of instants (s) its condition held,
    and whether it held at the last update."""

    runs: tuple[tuple[float, float], ...]
    holding: bool


class Latch:
    """Whether the outer conditions of `G(c1 -> G(c2 -> ...))` (c1, ...; outermost first) have
    held in turn: c1 at some sampled instant, each next one at that instant or after, so that
    c2 opens obligations only from then on (`spec.abstraction.Once`). Journaled with the
    planner (`snapshot()`: one bool per condition)."""

    def __init__(self, levels: int) -> None:
        self._seen = [False] * levels

    def update(self, holds: Sequence[bool]) -> bool:
        """The outer conditions' values now, outermost first; whether all have held."""
        for level, now in enumerate(holds):
            self._seen[level] = self._seen[level] or (
                now and (level == 0 or self._seen[level - 1]))
        return all(self._seen)

    def snapshot(self) -> list[bool]:
        return list(self._seen)

    def checked(self, snapshot: object) -> tuple[bool, ...]:
        """A `snapshot()` as a tuple; ValueError if it is not one of this latch's."""
        if not (isinstance(snapshot, list) and len(snapshot) == len(self._seen)
                and all(isinstance(value, bool) for value in snapshot)):
            raise ValueError("not a latch of this condition")
        return tuple(snapshot)

    def restore(self, seen: tuple[bool, ...]) -> None:
        self._seen = list(seen)


def _finite_pair(values: list[object]) -> bool:
    return all(not isinstance(v, bool) and isinstance(v, (int, float)) and math.isfinite(v)
               for v in values)

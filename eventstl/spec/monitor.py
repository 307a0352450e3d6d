"""Offline monitor: per-item robustness and verdict of a recorded or simulated trace.

The semantics are the paper's table (Sec. III-C), per instant, in discrete time on the trace's
samples (sample 0 is mission time 0):

- a predicate has robustness h, `!pred` has -h (the compiled predicate carries the sign), a
  conjunction the minimum, alternatives (`G[a,b] (phi1 | phi2)`, what a U holds, the phi of a
  nested form) the maximum, at each instant;
- `F[a,b] phi` at t is the maximum of phi over the samples in [t+a, t+b], `G[a,b] phi` the
  minimum, `phi1 U[a,b] phi2` the maximum over t2 in [t+a, t+b] of
  min(phi2(t2), min of phi1 over [t+a, t2]); `G[a,b] F[c,d] phi` and `F[a,b] G[c,d] phi` are
  the two windows composed (the inner formula's signal is the outer window's operand);
- `G(cond -> psi)` at t is the minimum over t' >= t of max(-cond(t'), psi(t')); an event
  condition is +ROBUSTNESS_CAP while true and -ROBUSTNESS_CAP while false (`!`, `&`, `|` are
  -, min, max); a predicate condition has its own robustness;
- items joined by `&` take the minimum, by `|` the maximum;
- `ROBOT.battery` (conditions only) is the charge the robot reported (`Trace.battery`);
  samples without one are unknown, judged like a gap's.

A run is judged on its horizon: `G` without bounds and `G(cond -> psi)` range over the recorded
instants. A finite window that reaches past the last sample is cut: the reported robustness uses
the samples that exist (as rtamt does), the item is marked incomplete with the deadline that lies
beyond the end, and its verdict is decided only if every completion of the trace agrees
(robustness with the missing samples at -inf is >= 0: satisfied; at +inf is < 0: violated),
else it is "undecided" and not satisfied. Samples a gap in a robot's states left unknown
(`Trace.unknown`, poses interpolated across it) are treated the same way: the verdict must
hold with them at -inf and at +inf (a predicate in a condition the other way round), else it
is "undecided", and the item is marked `rests_on_gap` when the interpolated poses alone would
have decided it. Robustness is capped to +-ROBUSTNESS_CAP so reports are plain JSON; an item
at +ROBUSTNESS_CAP is vacuous (nothing in the trace constrained it, e.g. its trigger never
held).
"""

from __future__ import annotations

import math
from collections.abc import Iterator, Mapping
from dataclasses import dataclass, field
from enum import Enum

import numpy as np

from eventstl.spec.ast import (
    Always,
    AlwaysEither,
    AlwaysEventually,
    And,
    Conj,
    EventExpr,
    Eventually,
    EventuallyAlways,
    Implies,
    Mission,
    Or,
    Predicate,
    Spec,
    Temporal,
    Until,
    event_names,
    fold_events,
)
from eventstl.spec.errors import MissionError
from eventstl.spec.predicates import compile_predicate, observed_state

ROBUSTNESS_CAP = 1e6
"""Robustness of a true event (its negation when false) and the bound on reported robustness."""

UNIFORM_TOLERANCE = 1e-3
"""A trace is on a uniform grid if every step is within this fraction of the median step."""

_BOUND_TOLERANCE = 1e-6  # samples: a window bound this close to a sample includes it

SATISFIED = "satisfied"
VIOLATED = "violated"
UNDECIDED = "undecided"


@dataclass(frozen=True)
class Trace:
    """A run sampled on one time grid.

    `times_s` (T,) is mission time in s, strictly increasing; `states` (T, 3N) stacks
    (x m, y m, theta rad) per robot in mission order; `events` maps each environment event to
    its (T,) bool value at each sample. `unknown` maps a robot (by name) to the (T,) samples
    at which its pose is not known, only interpolated across a gap in its reports.
    `battery` maps a robot to its (T,) reported charge (fraction 0-1, NaN where it reported
    none); a robot not in it has no known charge.
    """

    times_s: np.ndarray
    states: np.ndarray
    events: dict[str, np.ndarray]
    unknown: dict[str, np.ndarray] = field(default_factory=dict)
    battery: dict[str, np.ndarray] = field(default_factory=dict)

    def __post_init__(self) -> None:
        times = np.asarray(self.times_s, dtype=float)
        states = np.asarray(self.states, dtype=float)
        if times.ndim != 1 or times.size == 0:
            raise ValueError(f"times_s must be a non-empty 1-D array, got shape {times.shape}")
        if np.any(np.diff(times) <= 0.0):
            raise ValueError("times_s must be strictly increasing")
        if states.ndim != 2 or states.shape[0] != times.size or states.shape[1] % 3 != 0:
            raise ValueError(
                f"states must have shape (T, 3N) with T={times.size}, got {states.shape}"
            )
        if not (np.all(np.isfinite(times)) and np.all(np.isfinite(states))):
            raise ValueError("times_s and states must be finite")
        events = {}
        for name, values in self.events.items():
            values = np.asarray(values, dtype=bool)
            if values.shape != times.shape:
                raise ValueError(f"event {name!r} has shape {values.shape}, expected {times.shape}")
            events[name] = values
        unknown = {}
        for name, values in self.unknown.items():
            values = np.asarray(values, dtype=bool)
            if values.shape != times.shape:
                raise ValueError(f"unknown samples of {name!r} have shape {values.shape}, "
                                 f"expected {times.shape}")
            unknown[name] = values
        battery = {}
        for name, values in self.battery.items():
            values = np.asarray(values, dtype=float)
            if values.shape != times.shape:
                raise ValueError(f"battery of {name!r} has shape {values.shape}, "
                                 f"expected {times.shape}")
            battery[name] = values
        object.__setattr__(self, "battery", battery)
        object.__setattr__(self, "times_s", times)
        object.__setattr__(self, "states", states)
        object.__setattr__(self, "events", events)
        object.__setattr__(self, "unknown", unknown)

    @property
    def robot_count(self) -> int:
        return self.states.shape[1] // 3

    def observed(self, robot_names: tuple[str, ...]) -> np.ndarray:
        """(T, 4N): the states, then each robot's charge (NaN unknown), for predicates that
        read a battery (`spec.predicates.observed_state`)."""
        unknown = np.full(self.times_s.shape, np.nan)
        charges = np.column_stack([self.battery.get(name, unknown) for name in robot_names])
        return observed_state(self.states, charges)

    def sample_period_s(self) -> float | None:
        """The grid step in s if the samples are uniform (one sample: None)."""
        if self.times_s.size < 2:
            return None
        steps = np.diff(self.times_s)
        period = float(np.median(steps))
        if np.max(np.abs(steps - period)) > UNIFORM_TOLERANCE * period:
            return None
        return period


def resample(trace: Trace, period_s: float) -> Trace:
    """The trace on a uniform grid from its first sample, step `period_s`.

    Positions are interpolated linearly, headings along the unwrapped angle (kept on the branch
    of the preceding sample, so a heading near +-pi does not swing through 0), events hold their
    last value (zero-order hold, as they were sensed), and so do the charges.
    """
    if not period_s > 0.0:
        raise ValueError(f"period_s must be positive, got {period_s}")
    times = trace.times_s
    steps = int(math.floor((times[-1] - times[0]) / period_s + 1e-9))
    grid = times[0] + period_s * np.arange(steps + 1)
    previous = np.clip(np.searchsorted(times, grid, side="right") - 1, 0, times.size - 1)
    states = np.empty((grid.size, trace.states.shape[1]))
    for column in range(trace.states.shape[1]):
        values = trace.states[:, column]
        if column % 3 == 2:
            unwrapped = np.unwrap(values)
            branch = unwrapped - values
            states[:, column] = np.interp(grid, times, unwrapped) - branch[previous]
        else:
            states[:, column] = np.interp(grid, times, values)
    events = {name: values[previous] for name, values in trace.events.items()}
    battery = {name: values[previous] for name, values in trace.battery.items()}
    # A grid sample between two original ones is unknown if either of them is.
    following = np.clip(previous + 1, 0, times.size - 1)
    unknown = {name: values[previous] | values[following]
               for name, values in trace.unknown.items()}
    return Trace(times_s=grid, states=states, events=events, unknown=unknown, battery=battery)


@dataclass(frozen=True)
class ItemVerdict:
    """The monitor's judgement of one spec item at mission time 0.

    `satisfied` is True only when the trace decides it (verdict "satisfied"); `complete` is False
    when a window the item needs reaches past the last sample, `deadline_beyond_end_s` being the
    latest such window end (s): a reach met early is satisfied all the same. In JSON `complete`
    is `windows_in_log`, so that `satisfied` beside it does not read as a contradiction.
    `first_violation_t` is the earliest time (s) at which the recorded prefix already violates
    the item.
    """

    robustness: float
    satisfied: bool
    verdict: str
    complete: bool
    vacuous: bool
    first_violation_t: float | None
    deadline_beyond_end_s: float | None
    rests_on_gap: bool = False

    def to_dict(self) -> dict:
        return {
            "robustness": self.robustness,
            "satisfied": self.satisfied,
            "verdict": self.verdict,
            "windows_in_log": self.complete,
            "vacuous": self.vacuous,
            "first_violation_t": self.first_violation_t,
            "deadline_beyond_end_s": self.deadline_beyond_end_s,
            "rests_on_gap": self.rests_on_gap,
        }


@dataclass(frozen=True)
class MonitorReport:
    """Verdicts of every item (spec order), and the grid they were computed on."""

    items: dict[str, ItemVerdict]
    period_s: float
    end_s: float
    resampled: bool

    @property
    def satisfied(self) -> bool:
        return all(item.satisfied for item in self.items.values())

    @property
    def verdict(self) -> str:
        """Violated if any item is, satisfied if every item is, else undecided."""
        verdicts = {item.verdict for item in self.items.values()}
        if VIOLATED in verdicts:
            return VIOLATED
        if verdicts <= {SATISFIED}:
            return SATISFIED
        return UNDECIDED

    @property
    def complete(self) -> bool:
        return all(item.complete for item in self.items.values())

    def to_dict(self) -> dict:
        """The `satisfied`/`items` part of report.json."""
        return {
            "satisfied": self.satisfied,
            "verdict": self.verdict,
            "windows_in_log": self.complete,
            "period_s": self.period_s,
            "end_s": self.end_s,
            "resampled": self.resampled,
            "items": {name: item.to_dict() for name, item in self.items.items()},
        }


def evaluate(mission: Mission, trace: Trace, period_s: float | None = None) -> MonitorReport:
    """Robustness and verdict of every item of `mission.spec` on `trace`.

    The trace is resampled onto a uniform grid of `period_s` when given, or of its mean step
    when its samples are not uniform (the report says so).
    """
    if trace.robot_count != len(mission.robots):
        raise MissionError(
            f"the trace has {trace.robot_count} robots, the mission {len(mission.robots)}"
        )
    resampled = False
    if period_s is None and trace.times_s.size > 1 and trace.sample_period_s() is None:
        # The mean step: jitter of single steps averages out over the run.
        period_s = float((trace.times_s[-1] - trace.times_s[0]) / (trace.times_s.size - 1))
    if period_s is not None:
        trace = resample(trace, period_s)
        resampled = True
    compiled = {pred: compile_predicate(pred, mission.robot_names)
                for pred in spec_predicates(mission.spec)}
    observed = (trace.observed(mission.robot_names)
                if any(predicate.reads_battery for predicate in compiled.values()) else None)
    predicate_values = {pred: predicate.values(trace.states if observed is None else observed)
                        for pred, predicate in compiled.items()}
    unknown = {}
    for pred, predicate in compiled.items():
        masks = [trace.unknown[robot] for robot in predicate.robots if robot in trace.unknown]
        if predicate.reads_battery:
            # A charge the robot did not report is unknown, like a gap: both ways must agree.
            masks.append(np.isnan(predicate_values[pred]))
            predicate_values[pred] = np.nan_to_num(predicate_values[pred], nan=0.0)
        if masks and np.any(np.logical_or.reduce(masks)):
            unknown[pred] = np.logical_or.reduce(masks)
    report = evaluate_spec(
        mission.spec, trace.times_s, predicate_values, trace.events, mission.source_path,
        unknown=unknown,
    )
    if resampled:
        report = MonitorReport(report.items, report.period_s, report.end_s, resampled=True)
    return report


def evaluate_spec(
    spec: Spec,
    times_s: np.ndarray,
    predicate_values: Mapping[Predicate, np.ndarray],
    events: Mapping[str, np.ndarray],
    source_path: str = "<spec>",
    unknown: Mapping[Predicate, np.ndarray] | None = None,
) -> MonitorReport:
    """Robustness and verdict of every item given each predicate's h at each sample.

    `times_s` must be a uniform grid starting within one step of mission time 0;
    `predicate_values` maps every predicate of the spec to its (T,) robustness (sign of a
    negation included), `events` every event the spec names to its (T,) bool values;
    `unknown` the (T,) samples of a predicate whose value is only interpolated (a gap).
    """
    times_s = np.asarray(times_s, dtype=float)
    period_s = _grid_period_s(times_s)
    if abs(times_s[0]) > period_s * (1.0 + UNIFORM_TOLERANCE):
        raise MissionError(
            f"the trace starts at t={times_s[0]:.3f} s, not at the mission start t=0"
        )
    for pred in spec_predicates(spec):
        if pred not in predicate_values:
            raise KeyError(f"no values for predicate {pred.text!r}")
    for name in spec_events(spec):
        if name not in events:
            raise MissionError(f"the trace has no values for event {name!r}")
    signals = _Signals(
        times_s=times_s,
        period_s=period_s,
        predicates={p: np.asarray(v, dtype=float) for p, v in predicate_values.items()},
        events={name: np.asarray(v, dtype=bool) for name, v in events.items()},
        source_path=source_path,
        unknown={p: np.asarray(v, dtype=bool) for p, v in (unknown or {}).items()},
    )
    items = {item.name: _judge(item.formula, signals) for item in spec.items}
    return MonitorReport(items, period_s, float(times_s[-1]), resampled=False)


def spec_predicates(spec: Spec) -> tuple[Predicate, ...]:
    """Every predicate of the spec, conditions included, once each, in spec order."""
    found: dict[Predicate, None] = {}
    for item in spec.items:
        for conj in _conjunctions(item.formula):
            found.update(dict.fromkeys(conj.preds))
    return tuple(found)


def spec_events(spec: Spec) -> tuple[str, ...]:
    """Every event the spec's conditions name, once each."""
    found: dict[str, None] = {}
    for item in spec.items:
        found.update(dict.fromkeys(_events_of_formula(item.formula)))
    return tuple(found)


# --- evaluation ---------------------------------------------------------------------------


class _Missing(Enum):
    """How a window treats samples past the end of the trace."""

    IGNORED = "ignored"  # use only the samples that exist: the reported robustness
    WORST = "worst"  # count them as -inf: a lower bound over every completion of the trace
    BEST = "best"  # count them as +inf: an upper bound


@dataclass(frozen=True)
class _Signals:
    times_s: np.ndarray
    period_s: float
    predicates: Mapping[Predicate, np.ndarray]
    events: Mapping[str, np.ndarray]
    source_path: str
    unknown: Mapping[Predicate, np.ndarray]


def _bounds_verdict(formula: Temporal, signals: _Signals, gaps: bool) -> str:
    """The verdict every completion of the trace agrees on (past its end, and in its gaps
    if `gaps`), else UNDECIDED."""
    length = signals.times_s.size
    lower = _Evaluator(signals, length, _Missing.WORST, gaps).temporal(formula)[0]
    if lower >= 0.0:
        return SATISFIED
    upper = _Evaluator(signals, length, _Missing.BEST, gaps).temporal(formula)[0]
    return VIOLATED if upper < 0.0 else UNDECIDED


def _judge(formula: Temporal, signals: _Signals) -> ItemVerdict:
    length = signals.times_s.size
    robustness = _clip(_Evaluator(signals, length, _Missing.IGNORED).temporal(formula)[0])
    verdict = _bounds_verdict(formula, signals, gaps=True)
    rests_on_gap = bool(signals.unknown) and \
        verdict != _bounds_verdict(formula, signals, gaps=False)
    deadline = _tidy(_Evaluator(signals, length, _Missing.IGNORED).deadlines(formula)[0])
    beyond_end = deadline > signals.times_s[-1] + UNIFORM_TOLERANCE * signals.period_s
    first_violation_t = _first_violation_t(formula, signals) if verdict == VIOLATED else None
    return ItemVerdict(
        robustness=robustness,
        satisfied=verdict == SATISFIED,
        verdict=verdict,
        complete=not beyond_end,
        vacuous=robustness >= ROBUSTNESS_CAP,
        first_violation_t=first_violation_t,
        deadline_beyond_end_s=deadline if beyond_end else None,
        rests_on_gap=rests_on_gap,
    )


def _first_violation_t(formula: Temporal, signals: _Signals) -> float:
    """The end time of the shortest prefix whose upper bound is already negative.

    The upper bound can only fall as samples are added, so bisection finds it.
    """
    shortest, longest = 1, signals.times_s.size
    while shortest < longest:
        middle = (shortest + longest) // 2
        if _Evaluator(signals, middle, _Missing.BEST, gaps=True).temporal(formula)[0] < 0.0:
            longest = middle
        else:
            shortest = middle + 1
    return _tidy(signals.times_s[shortest - 1])


def _clip(value: float) -> float:
    return float(np.clip(value, -ROBUSTNESS_CAP, ROBUSTNESS_CAP))


class _Evaluator:
    """Robustness signals of formulas on the first `length` samples (vectorised over t).

    With `gaps`, a predicate's unknown samples take the `missing` bound too (WORST: -inf, or
    +inf inside a condition, whose negation counts; BEST: the other way round).
    """

    def __init__(self, signals: _Signals, length: int, missing: _Missing,
                 gaps: bool = False) -> None:
        self.signals = signals
        self.length = length
        self.missing = missing
        self.gaps = gaps and missing is not _Missing.IGNORED

    def temporal(self, formula: Temporal) -> np.ndarray:
        if isinstance(formula, Eventually):
            first, last = self._offsets(formula)
            return self._window(self.conj(formula.phi), first, last, maximising=True)
        if isinstance(formula, Always):
            first, last = self._offsets(formula)
            return self._window(self.conj(formula.phi), first, last, maximising=False)
        if isinstance(formula, AlwaysEither):
            first, last = self._offsets(formula)
            return self._window(self.either(formula.alternatives), first, last,
                                maximising=False)
        if isinstance(formula, (AlwaysEventually, EventuallyAlways)):
            outer_max = isinstance(formula, EventuallyAlways)
            inner = self._window(self.either(formula.alternatives),
                                 *self._offsets(formula, inner=True), maximising=not outer_max)
            return self._window(inner, *self._offsets(formula), maximising=outer_max)
        if isinstance(formula, Until):
            first, last = self._offsets(formula)
            return self._until(self.either(formula.holds), self.conj(formula.goal), first, last)
        if isinstance(formula, Implies):
            instants = np.maximum(-self.condition(formula.cond), self.temporal(formula.body))
            return _suffix(instants, np.minimum)
        if isinstance(formula, And):
            return np.minimum(self.temporal(formula.left), self.temporal(formula.right))
        if isinstance(formula, Or):
            return np.maximum(self.temporal(formula.left), self.temporal(formula.right))
        raise TypeError(f"not a temporal formula: {formula!r}")

    def deadlines(self, formula: Temporal) -> np.ndarray:
        """The latest time (s) each instant's value needs a sample of (-inf: none)."""
        times = self.signals.times_s[: self.length]
        if isinstance(formula, (Eventually, Always, AlwaysEither, Until)):
            if math.isinf(formula.b):
                return np.full(self.length, -np.inf)
            _, last = self._offsets(formula)
            return times + last * self.signals.period_s
        if isinstance(formula, (AlwaysEventually, EventuallyAlways)):
            # At most one of the two windows is unbounded (G F[c,d], F[a,b] G); an unbounded
            # G ranges over the recorded instants, whose inner windows still look ahead.
            _, last = self._offsets(formula)
            _, inner_last = self._offsets(formula, inner=True)
            period = self.signals.period_s
            if last is None:
                return np.full(self.length, times[-1] + inner_last * period)
            return times + (last + (inner_last or 0)) * period
        if isinstance(formula, Implies):
            triggered = self.condition(formula.cond) >= 0.0
            body = np.where(triggered, self.deadlines(formula.body), -np.inf)
            return _suffix(body, np.maximum)
        if isinstance(formula, (And, Or)):
            return np.maximum(self.deadlines(formula.left), self.deadlines(formula.right))
        raise TypeError(f"not a temporal formula: {formula!r}")

    def conj(self, conj: Conj, in_condition: bool = False) -> np.ndarray:
        return np.minimum.reduce([self._predicate(pred, in_condition) for pred in conj.preds])

    def either(self, alternatives: tuple[Conj, ...]) -> np.ndarray:
        """Alternatives joined by '|': the best of them at each instant."""
        return np.maximum.reduce([self.conj(phi) for phi in alternatives])

    def _predicate(self, pred: Predicate, in_condition: bool) -> np.ndarray:
        values = self.signals.predicates[pred][: self.length]
        unknown = self.signals.unknown.get(pred) if self.gaps else None
        if unknown is None:
            return values
        low = (self.missing is _Missing.WORST) != in_condition
        return np.where(unknown[: self.length], -np.inf if low else np.inf, values)

    def condition(self, cond: EventExpr | Conj) -> np.ndarray:
        if isinstance(cond, Conj):
            return self.conj(cond, in_condition=True)
        return fold_events(
            cond,
            ref=lambda name: np.where(self.signals.events[name][: self.length],
                                      ROBUSTNESS_CAP, -ROBUSTNESS_CAP),
            not_=np.negative,
            and_=np.minimum,
            or_=np.maximum,
        )

    def _offsets(
        self,
        formula: Eventually | Always | AlwaysEither | Until | AlwaysEventually | EventuallyAlways,
        inner: bool = False,
    ) -> tuple[int, int | None]:
        """First and last sample offsets of [a, b], or of a nested form's inner [c, d] (last
        None for an unbounded end)."""
        period = self.signals.period_s
        a, b = (formula.c, formula.d) if inner else (formula.a, formula.b)
        first = math.ceil(a / period - _BOUND_TOLERANCE)
        if math.isinf(b):
            return first, None
        last = math.floor(b / period + _BOUND_TOLERANCE)
        if last < first:
            raise MissionError(
                f"the window [{a:g}, {b:g}] holds no sample at the trace's "
                f"period {period:g} s",
                self.signals.source_path,
                formula.pos.line,
                formula.pos.col,
            )
        return first, last

    def _fill(self, maximising: bool, missing: _Missing | None = None) -> float:
        """The value of a sample past the end in a max (F, U's goal) or min (G, U's hold)."""
        missing = self.missing if missing is None else missing
        if missing is _Missing.WORST:
            return -np.inf
        if missing is _Missing.BEST:
            return np.inf
        return -np.inf if maximising else np.inf

    def _extended(
        self, signal: np.ndarray, extra: int, maximising: bool, missing: _Missing | None = None
    ) -> np.ndarray:
        return np.concatenate([signal, np.full(extra, self._fill(maximising, missing))])

    def _window(
        self, signal: np.ndarray, first: int, last: int | None, maximising: bool
    ) -> np.ndarray:
        if last is None:
            # Unbounded: the window ends with the recorded horizon, whatever the mode.
            accumulated = _suffix(signal, np.maximum if maximising else np.minimum)
            return self._extended(accumulated, first, maximising, _Missing.IGNORED)[first:]
        extended = self._extended(signal, last, maximising)
        windows = np.lib.stride_tricks.sliding_window_view(extended[first:], last - first + 1)
        reduce = np.max if maximising else np.min
        return reduce(windows[: self.length], axis=1)

    def _until(
        self, hold: np.ndarray, goal: np.ndarray, first: int, last: int | None
    ) -> np.ndarray:
        if last is None:
            # Unbounded: u(t) = min(hold(t), max(goal(t), u(t+1))) backwards over the horizon.
            running = np.empty(self.length)
            following = -np.inf
            for index in range(self.length - 1, -1, -1):
                following = min(hold[index], max(goal[index], following))
                running[index] = following
            return self._extended(running, first, True, _Missing.IGNORED)[first:]
        hold_extended = self._extended(hold, last, maximising=False)
        goal_extended = self._extended(goal, last, maximising=True)
        held_so_far = np.full(self.length, np.inf)
        best = np.full(self.length, -np.inf)
        for offset in range(first, last + 1):
            held_so_far = np.minimum(held_so_far, hold_extended[offset : offset + self.length])
            reached = np.minimum(goal_extended[offset : offset + self.length], held_so_far)
            best = np.maximum(best, reached)
        return best


def _suffix(values: np.ndarray, ufunc) -> np.ndarray:
    """ufunc accumulated from each instant to the end (suffix min or max)."""
    return ufunc.accumulate(values[::-1])[::-1]


def _grid_period_s(times_s: np.ndarray) -> float:
    if times_s.ndim != 1 or times_s.size < 2:
        raise MissionError("the monitor needs a trace of at least two samples")
    steps = np.diff(times_s)
    period = float(np.median(steps))
    if period <= 0.0 or np.max(np.abs(steps - period)) > UNIFORM_TOLERANCE * period:
        raise ValueError("times_s is not a uniform grid; resample the trace first")
    return _tidy(period)


def _tidy(seconds: float) -> float:
    """Drop float noise of grid arithmetic (0.1 * 3 = 0.30000000000000004) from times."""
    return float(f"{seconds:.12g}")


def _conjunctions(formula: Temporal) -> Iterator[Conj]:
    if isinstance(formula, (Eventually, Always)):
        yield formula.phi
    elif isinstance(formula, (AlwaysEither, AlwaysEventually, EventuallyAlways)):
        yield from formula.alternatives
    elif isinstance(formula, Until):
        yield from formula.holds
        yield formula.goal
    elif isinstance(formula, Implies):
        if isinstance(formula.cond, Conj):
            yield formula.cond
        yield from _conjunctions(formula.body)
    elif isinstance(formula, (And, Or)):
        yield from _conjunctions(formula.left)
        yield from _conjunctions(formula.right)


def _events_of_formula(formula: Temporal) -> Iterator[str]:
    if isinstance(formula, Implies):
        if not isinstance(formula.cond, Conj):
            yield from event_names(formula.cond)
        yield from _events_of_formula(formula.body)
    elif isinstance(formula, (And, Or)):
        yield from _events_of_formula(formula.left)
        yield from _events_of_formula(formula.right)



"""Offline monitor: per-item robustness and verdict of a recorded or simulated trace.

The semantics are the paper's table (Sec. III-C), per instant, in discrete time on the
trace's samples.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Trace:
    """A run sampled on one time grid.

    `times_s` (T,) is mission time in s, strictly increasing; `states` (T, 3N) stacks
    (x m, y m, theta rad) per robot in mission order; `events` maps each environment event to
    its (T,) bool value at each sample.
    """

    times_s: np.ndarray
    states: np.ndarray
    events: dict[str, np.ndarray]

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
        events = {}
        for name, values in self.events.items():
            values = np.asarray(values, dtype=bool)
            if values.shape != times.shape:
                raise ValueError(
                    f"event {name!r} has shape {values.shape}, expected {times.shape}"
                )
            events[name] = values
        object.__setattr__(self, "times_s", times)
        object.__setattr__(self, "states", states)
        object.__setattr__(self, "events", events)

"""Latency compensation: a pose fix captured a while ago, moved forward to now.

Motion capture delivers each fix some tens of ms after it was taken (and a dropout makes the
newest fix older still); a robot driving at 0.5 m/s has moved 1 cm per 20 ms since. A robot
knows what it commanded meanwhile, so it integrates its model from the fix's capture time to
now under those commands. The span is capped (`MAX_PREDICTION_S`): past that the fix is stale
and the robot should hold instead of guessing.

Wheels do not take a command at once: with a first-order motor lag (time constant tau) each
wheel's speed closes on its command as 1 - exp(-t / tau). Given tau, the prediction integrates
those lagged speeds, worked out from the whole remembered history (a command sent before the
fix still moves the wheels after it), instead of the commands. The lag is linear, so lagging
the model command (v, omega) is lagging each wheel.
"""

from __future__ import annotations

import math
from collections import deque

import numpy as np

from eventstl.onboard.models import RobotModel

MAX_PREDICTION_S = 0.5
"""Longest span a fix is predicted over, s (the onboard agent holds on older fixes)."""
HISTORY_LENGTH = 64
"""Commands remembered (6.4 s at 10 Hz): more than any span predicted over."""
LAG_STEP_S = 0.01
"""With a motor lag the prediction integrates in steps at most this long, s."""


class CommandHistory:
    """The commands a robot sent, each from its mission time (s) until the next one.

    `motor_lag_s`: the wheels' first-order time constant (s); 0 takes every command as
    reached at once."""

    def __init__(self, motor_lag_s: float = 0.0) -> None:
        if not 0.0 <= motor_lag_s < math.inf:
            raise ValueError(f"motor lag must be finite and >= 0 s, got {motor_lag_s:g}")
        self.motor_lag_s = motor_lag_s
        self._commands: deque[tuple[float, np.ndarray]] = deque(maxlen=HISTORY_LENGTH)

    def record(self, t_s: float, u: np.ndarray) -> None:
        self._commands.append((float(t_s), np.asarray(u, dtype=float)))

    def predict(self, model: RobotModel, pose: np.ndarray, captured_s: float, now_s: float
                ) -> np.ndarray:
        """`pose` captured at `captured_s`, moved to `now_s` under the commands sent since
        (over at most MAX_PREDICTION_S)."""
        since_s = max(captured_s, now_s - MAX_PREDICTION_S)
        predicted = np.array(pose, dtype=float)
        history = list(self._commands)
        if not history:
            return predicted
        speed = history[0][1]  # the wheels' speed (lagged command) when the history starts
        for k, (start_s, u) in enumerate(history):
            end_s = min(history[k + 1][0] if k + 1 < len(history) else now_s, now_s)
            if not self.motor_lag_s:
                span_s = end_s - max(start_s, since_s)
                if span_s > 0.0:
                    predicted = model.integrate(predicted, u, span_s)
                continue
            if start_s < since_s:  # before the fix: the wheels' speed changes, not the pose
                speed = self._lagged(speed, u, min(end_s, since_s) - start_s)
                start_s = since_s
            steps = math.ceil((end_s - start_s) / LAG_STEP_S - 1e-9)
            if steps <= 0:
                continue
            step_s = (end_s - start_s) / steps
            # The mean speed over a step of a first-order lag towards u from `speed`.
            mean_fraction = self.motor_lag_s / step_s * -math.expm1(-step_s / self.motor_lag_s)
            for _ in range(steps):
                predicted = model.integrate(predicted, u + (speed - u) * mean_fraction, step_s)
                speed = self._lagged(speed, u, step_s)
        return predicted

    def _lagged(self, speed: np.ndarray, u: np.ndarray, span_s: float) -> np.ndarray:
        """The wheels' speed span_s (s) after `speed`, closing on command u."""
        if span_s <= 0.0:
            return speed
        return u + (speed - u) * math.exp(-span_s / self.motor_lag_s)

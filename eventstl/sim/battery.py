"""The fast simulator's batteries: each robot's charge, drained by its motor current.

The model is the simulated Create 2's (`drivers/sim_create2.py`, `draw_current_ma`): an idle
current plus a current proportional to each wheel's speed, from a BATTERY_CAPACITY_MAH pack.
A holonomic robot draws what a Create 2 would with each wheel at its linear speed plus its
turn (omega times half the Create 2's wheelbase). The drain follows the commanded speeds (what
the controllers sent), not a world profile's lagged wheels: a charge differs from the full
stack's by the lag's share of a control period at most.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from eventstl.drivers.sim_create2 import BATTERY_CAPACITY_MAH, draw_current_ma
from eventstl.geometry import CREATE2_WHEELBASE_M, wheel_speeds_mm_s
from eventstl.onboard.models import Create2Model, RobotModel
from eventstl.spec.ast import Mission

_S_PER_H = 3600.0


class FleetBattery:
    """Every robot's charge (mAh), starting at the mission's `sim: battery:` fractions."""

    def __init__(self, mission: Mission) -> None:
        self._charge_mah = [mission.sim.start_battery(robot.name) * BATTERY_CAPACITY_MAH
                            for robot in mission.robots]

    def fractions(self) -> np.ndarray:
        """(N,) charge fractions 0..1, mission robot order."""
        return np.array(self._charge_mah) / BATTERY_CAPACITY_MAH

    def drain(self, models: Sequence[RobotModel], commands: Sequence[np.ndarray],
              dt_s: float) -> None:
        """Take the current of dt_s seconds under each robot's command (plain floats: this
        runs for every robot at every tick)."""
        hours = dt_s / _S_PER_H
        for index, (model, u) in enumerate(zip(models, commands, strict=True)):
            current_ma = draw_current_ma(*_wheel_speeds_mm_s(model, u.tolist()))
            self._charge_mah[index] = max(0.0, self._charge_mah[index] - current_ma * hours)


def _wheel_speeds_mm_s(model: RobotModel, u: list[float]) -> tuple[float, float]:
    """(right, left) a Create 2 turns its wheels at; a holonomic robot's equivalent."""
    if isinstance(model, Create2Model):
        return wheel_speeds_mm_s(u[0], u[1])
    speed_mm_s = 1000.0 * (math.hypot(u[0], u[1]) + abs(u[2]) * CREATE2_WHEELBASE_M / 2.0)
    return speed_mm_s, speed_mm_s

"""The control points of a whole team for one stacked state, worked out once and shared.

Every robot's CBFs are evaluated at the control points of all robots (see `RobotController`).
In `sim --fast` the N controllers of one process see the same state each tick, so each
computing all N points would be N x N work: controllers given one `TeamPoints` compute them
once per distinct state. On a robot computer its one controller has its own.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property

import numpy as np


@dataclass(frozen=True)
class ControlPoints:
    """Every robot's control point at one stacked state (read-only arrays).

    state: (3N,) the points (x m, y m, theta rad) stacked like the state, for predicates;
    xs, ys: (N,) their coordinates (m), for separations; finite: the state had no NaN or inf.
    The near pairs and their distances are worked out on first use, once for every
    controller that shares the points.
    """

    state: np.ndarray
    xs: np.ndarray
    ys: np.ndarray
    finite: bool
    _within: dict[float, list[dict[int, float]]] = field(default_factory=dict, compare=False,
                                                         repr=False)
    """`neighbours_within` per radius asked for."""

    @cached_property
    def state_list(self) -> list[float]:
        """`state` as plain floats, for the predicates' per-tick evaluation."""
        return self.state.tolist()

    def neighbours_within(self, radius_m: float) -> list[dict[int, float]]:
        """For each robot i, {j: distance m between i's point and j's} for every other robot
        j closer than radius_m, in mission order (a few more may come within float rounding
        of radius_m: the callers test the distance). One array pass per state and radius,
        shared by the controllers that share the points; distances only for the near pairs
        (a 32-robot team has 992 ordered pairs and a handful near each robot)."""
        found = self._within.get(radius_m)
        if found is None:
            xs, ys = self.xs, self.ys
            dx, dy = xs[:, None] - xs[None, :], ys[:, None] - ys[None, :]
            close = dx * dx + dy * dy < radius_m * radius_m
            np.fill_diagonal(close, False)
            rows, columns = close.nonzero()
            gaps = np.hypot(dx[rows, columns], dy[rows, columns])
            found = [{} for _ in range(len(xs))]
            for i, j, gap in zip(rows.tolist(), columns.tolist(), gaps.tolist(), strict=True):
                found[i][j] = gap
            self._within[radius_m] = found
        return found

    @cached_property
    def coordinates_m(self) -> tuple[list[float], list[float]]:
        """`xs` and `ys` as plain floats (m)."""
        return self.xs.tolist(), self.ys.tolist()


class TeamPoints:
    """Control points `leads_m[k]` ahead of each robot k's axle (0: the robot itself, m)."""

    def __init__(self, leads_m: np.ndarray) -> None:
        self.leads_m = np.array(leads_m, dtype=float)
        self.leads_m.flags.writeable = False
        self._has_leads = bool(self.leads_m.any())
        self._key: bytes | None = None
        self._points: ControlPoints | None = None

    def at(self, x: np.ndarray) -> ControlPoints:
        """The points of stacked state x (3N,), float; the same object while x is unchanged."""
        key = x.tobytes()
        if key == self._key and self._points is not None:
            return self._points
        poses = x.reshape(-1, 3)
        state = poses.copy()
        if self._has_leads:
            state[:, 0] += self.leads_m * np.cos(poses[:, 2])
            state[:, 1] += self.leads_m * np.sin(poses[:, 2])
        xs, ys = state[:, 0].copy(), state[:, 1].copy()
        for array in (state, xs, ys):
            array.flags.writeable = False
        points = ControlPoints(state.reshape(-1), xs, ys, bool(np.isfinite(x).all()))
        self._key, self._points = key, points
        return points

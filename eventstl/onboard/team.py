"""The control points of a whole team for one stacked state, worked out once and shared.

Every robot's CBFs are evaluated at the control points of all robots (see `RobotController`).
In `sim --fast` the N controllers of one process see the same state each tick, so each
computing all N points would be N x N work: controllers given one `TeamPoints` compute them
once per distinct state. On a robot computer its one controller has its own.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np


@dataclass(frozen=True)
class ControlPoints:
    """Every robot's control point at one stacked state (read-only arrays).

    state: (3N,) the points (x m, y m, theta rad) stacked like the state, for predicates;
    xs, ys: (N,) their coordinates (m), for separations; finite: the state had no NaN or inf.
    The pairwise offsets and distances are worked out on first use, once for every
    controller that shares the points.
    """

    state: np.ndarray
    xs: np.ndarray
    ys: np.ndarray
    finite: bool

    @cached_property
    def gaps_m(self) -> np.ndarray:
        """(N, N) distance between robot i's point and robot j's (m), read-only."""
        xs, ys = self.xs, self.ys
        gaps = np.hypot(xs[:, None] - xs[None, :], ys[:, None] - ys[None, :])
        gaps.flags.writeable = False
        return gaps

    @cached_property
    def gap_rows_m(self) -> list[list[float]]:
        """`gaps_m` as plain floats: a controller reads its few near neighbours' from here."""
        return self.gaps_m.tolist()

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

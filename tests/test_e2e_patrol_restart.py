"""A triggered patrol survives a SIGKILL of the real base station: `eventstl base` and
`eventstl robot` as processes (test_e2e_fleet's `Fleet`), the alarm long over when the base is
killed, and the restarted base continues the same per-instant obligations, judged by where
the simulated Create 2 drives."""

from __future__ import annotations

import math
import signal
import time

import pytest
from test_e2e_fleet import CONTROLLING, Fleet, Wire

pytestmark = pytest.mark.e2e

STATIONS = {"east": (0.5, 0.0), "west": (-0.5, 0.0)}
RADIUS_M = 0.25
MISSION_TEXT = f"""\
name: e2e-patrol
events: [go]
robots:
  r1: {{model: create2, start: [0.0, 0.0, 0.0]}}
spec: |
  east: G(go -> G[0,150] F[0,10] dist(r1, {list(STATIONS["east"])}) < {RADIUS_M})
  west: G(go -> G[0,150] F[0,10] dist(r1, {list(STATIONS["west"])}) < {RADIUS_M})
sim: {{duration: 300, rate_hz: 10}}
"""
"""After each instant of `go`, r1 visits both stations in every 10 s window for 150 s: it
drives between them as long as the patrols are armed, which only the history of `go` says
once it is cleared."""


def _station(fleet: Fleet) -> str | None:
    x_m, y_m, _ = fleet.fake.pose()
    return next((name for name, (cx, cy) in STATIONS.items()
                 if math.hypot(x_m - cx, y_m - cy) < RADIUS_M - 0.03), None)


def _arrivals(fleet: Fleet, count: int, timeout_s: float) -> list[str]:
    """The stations the Create drives into, in turn (a new one each time), until `count` or
    `timeout_s` (s) pass."""
    seen: list[str] = []
    deadline = time.monotonic() + timeout_s
    while len(seen) < count and time.monotonic() < deadline and fleet.dead() is None:
        station = _station(fleet)
        if station is not None and (not seen or seen[-1] != station):
            seen.append(station)
        time.sleep(0.02)
    return seen


def test_a_restarted_base_continues_a_patrol_whose_alarm_has_ended(tmp_path, wait_until):
    fleet = Fleet(tmp_path, wait_until)
    try:
        fleet.start_base(MISSION_TEXT)
        fleet.start_robot()
        fleet.wire = Wire(fleet.endpoint)
        fleet.wait_for(lambda: fleet.wire.mode() in CONTROLLING, "r1 controlling")
        fleet.cli_ok("event", "set", "go")
        fleet.cli_ok("event", "clear", "go")  # from now on only the history arms the patrols
        before = _arrivals(fleet, 2, timeout_s=30.0)
        assert len(before) == 2, (before, fleet.logs())
        assert fleet.kill_base() == -signal.SIGKILL
        fleet.wait_for(fleet.stopped, "wheels stopped with the base station gone", 10.0)
        fleet.start_base(MISSION_TEXT)
        fleet.wait_for(fleet.moving, "r1 driving on the continued run, nobody set go again")
        assert "continuing the run journaled in" in fleet.log_text(fleet.base)
        # Open obligations alone would bring r1 to the other station and leave it there
        # (two stations seen: where it stood, and that one); the patrols re-armed at every
        # instant send it back and forth.
        after = _arrivals(fleet, 4, timeout_s=60.0)
        assert len(after) == 4, (after, fleet.logs())
    finally:
        fleet.close()

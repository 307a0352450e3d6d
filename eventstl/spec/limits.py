"""Bounds of mission settings that a command-line flag may override, without the parser.

`eventstl base --rate` checks the same bound as a mission's `sim.rate_hz`; importing it from
here, not from spec/mission.py, keeps yaml and lark out of every fleet command's start-up.
"""

from __future__ import annotations

MAX_SIM_RATE_HZ = 1000.0
"""The highest planner and simulation rate a mission may ask for (Hz)."""

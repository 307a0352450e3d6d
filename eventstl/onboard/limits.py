"""The onboard agent's settings that `eventstl robot` offers before anything heavy loads.

Kept apart from `agent` so the CLI can build its parser (choices, defaults, help) without
importing the controller, the QP solver and Zenoh: every command, `eventstl estop` included,
builds the whole parser first.
"""

from __future__ import annotations

DEFAULT_RATE_HZ = 20.0
MIN_RATE_HZ = 5.0
"""Below this the stop on a lost base would come later than 0.5 s after it is detectable."""
MAX_RATE_HZ = 66.0
"""The Create 2 streams sensors every 15 ms; faster ticks would see no new data."""
POSE_SOURCES = ("odometry", "mocap")
"""Wheel-encoder odometry, or motion-capture fixes on `mocap/{id}`."""
DEFAULT_SKEW_LIMIT_S = 0.1
"""Mission-clock skew (s) above which a robot holds its wheels: its deadlines would be off."""
MAX_WHEEL_ACCEL_M_S2 = 100.0
"""Largest `--wheel-accel` taken (m/s^2), as the world profiles' knob: beyond it, a typo."""
MAX_WHEEL_LAG_S = 5.0
"""Largest `--wheel-lag` taken (s), as the world profiles' knob."""

"""Numeric command-line values, checked where argparse reads them.

`nan`, `inf` and out-of-range values of a flag are bad input like any other: argparse prints
`error: argument --timeout: ...` and exits 2, before anything is sent or opened.
"""

from __future__ import annotations

import argparse
import math
from collections.abc import Callable


def number_in(low: float, high: float, unit: str, *, above_low: bool = False
              ) -> Callable[[str], float]:
    """An argparse `type` for a finite number in [low, high] (or (low, high] with
    `above_low`), in `unit`."""
    opening = "(" if above_low else "["

    def parse(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
        in_range = (value > low if above_low else value >= low) and value <= high
        if not (math.isfinite(value) and in_range):
            raise argparse.ArgumentTypeError(
                f"must be a finite number in {opening}{low:g}, {high:g}] {unit}, got {text}")
        return value

    return parse


def integer_in(low: int, high: int) -> Callable[[str], int]:
    """An argparse `type` for a whole number in [low, high]."""

    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r} is not a whole number") from None
        if not low <= value <= high:
            raise argparse.ArgumentTypeError(f"must be in [{low}, {high}], got {text}")
        return value

    return parse


TIMEOUT_S = number_in(0.0, 3600.0, "s", above_low=True)
"""How long a command waits for the network: more than 0, at most an hour."""
POSITION_M = number_in(-1e4, 1e4, "m")
ANGLE_RAD = number_in(-1e3, 1e3, "rad")
SEED = integer_in(0, 2**32 - 1)
"""A seed of the world's random draws (numpy takes any unsigned 32-bit number)."""

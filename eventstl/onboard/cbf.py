"""CBF templates (paper eqn. bfunceq) and their composition into linear QP rows.

A barrier b(x, t) >= 0 is kept by asking, for robot i's command u_i,

    grad_i b . B_i u_i  >=  share * (-db/dt - gain * b)

(the CBF condition with a linear class-K function). `share` is 1/(number of robots b depends
on): in the decentralised scheme of the paper each robot knows the others' positions but not
their commands, so every robot of a shared barrier (a separation, a rendezvous) takes its part
of the budget, and the parts add up to the condition for the pair.

REACH (F[a,b] phi, until-goal): b = h(x) - level(t), where level rises linearly from h0 at
t_int + a to `reach_margin` at t_int + b - finish_early, then stays. The paper's template is
this with margin and finish_early 0; a positive margin at an earlier deadline lets a sampled
monitor see h >= 0 robustly inside the window instead of grazing 0 at its last instant.
HOLD (G[a,b] phi, until-hold): b = h(x) - hold_margin, kept on [t_int + a, t_int + b].
Both add `offset` to their margin: l * |grad_position h| for a Create 2's control point.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from eventstl.geometry import REACH_MARGIN_M


@dataclass(frozen=True)
class TemplateSettings:
    """Margins and gains of the templates; h units are those of the predicate (m, rad)."""

    reach_margin: float = REACH_MARGIN_M
    """How far above 0 a REACH barrier drives h by its deadline."""
    hold_margin: float = 0.02
    """How far above 0 a HOLD barrier keeps h."""
    finish_early_s: float = 0.5
    """A REACH level reaches its margin this long before t_int + b ..."""
    finish_early_fraction: float = 0.1
    """... but at most this fraction of the window b - a."""
    class_k_gain_per_s: float = 2.0
    """Linear class-K gain, 1/s: how fast a barrier may approach 0 (or must recover below it)."""


def reach_deadline(t_int: float, a: float, b: float, settings: TemplateSettings) -> float:
    """Mission time (s) at which a REACH level reaches its margin."""
    window = b - a
    return t_int + b - min(settings.finish_early_s, settings.finish_early_fraction * window)


def reach_barrier(
    h: float,
    t: float,
    t_int: float,
    a: float,
    b: float,
    h0: float,
    offset: float,
    settings: TemplateSettings,
) -> tuple[float, float]:
    """(b(x, t), db/dt) of the REACH template at predicate value h and mission time t (s).

    The level starts at h0 - offset (the activation's h, seen pessimistically from the control
    point) and ends at reach_margin + offset. With an unbounded window it stays at its start:
    the robot must not lose ground, and the nominal controller makes it gain.
    """
    start_time = t_int + a
    start_level = h0 - offset
    target_level = settings.reach_margin + offset
    end_time = reach_deadline(t_int, a, b, settings)
    if math.isinf(end_time) or end_time <= start_time:
        level = start_level if math.isinf(end_time) else target_level
        return h - level, 0.0
    rate = (target_level - start_level) / (end_time - start_time)
    if t >= end_time:
        return h - target_level, 0.0
    level = start_level + rate * max(t - start_time, 0.0)
    return h - level, -rate


def hold_barrier(h: float, offset: float, settings: TemplateSettings) -> tuple[float, float]:
    """(b(x), db/dt = 0) of the HOLD template."""
    return h - settings.hold_margin - offset, 0.0


def compose_rows(
    values: Sequence[float],
    time_derivatives: Sequence[float],
    shares: Sequence[float],
    gain: float,
) -> list[float]:
    """The lower bound of one QP row per barrier, grad_i b_k . B_i u >= lower[k]: the rows
    themselves are the barriers' input gradients. Plain floats: a robot has a handful of rows
    a tick."""
    return [(value * -gain - rate) * share
            for value, rate, share in zip(values, time_derivatives, shares, strict=True)]


def compose_lse(
    values: np.ndarray,
    time_derivatives: np.ndarray,
    input_gradients: np.ndarray,
    shares: np.ndarray,
    gain: float,
    sharpness: float,
    out_rows: np.ndarray,
    out_lower: np.ndarray,
) -> float:
    """One QP row for b = -ln(sum exp(-sharpness * b_k)) / sharpness (paper eqn. combine).

    The smooth minimum lies up to ln(K)/sharpness below the true one, so with sharpness 1 it is
    negative as soon as a REACH barrier (0 at activation) joins. Each barrier's share is weighted
    like its gradient. Returns the composed value.
    """
    smallest = float(values.min())
    weights = np.exp(-sharpness * (values - smallest))
    total = float(weights.sum())
    weights /= total
    composed = smallest - math.log(total) / sharpness
    out_rows[0] = weights @ input_gradients
    out_lower[0] = -(weights * shares) @ time_derivatives - gain * composed * float(
        weights @ shares
    )
    return composed

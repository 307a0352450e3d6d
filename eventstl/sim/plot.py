"""A run as one figure, like the paper's: paths, goal regions, snapshots, timeline, verdicts.

Left, the map: each robot's path (its own colour and marker) from a hollow start marker, its
body at a few numbered snapshot times (later ones darker), over the goal regions of the spec's
`dist(robot, [x, y]) < r` predicates, labelled with their items (keep-out disks hatched).
Right, against mission time: the environment events and each item's windows (from the plans
when given, else from the spec) coloured by verdict, with feedback and first violations; each
robot's distance to its goal regions; the closest pair of robots against the separation the
spec asks for (two robots or more); last, each item's robustness as a bar.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import matplotlib
import numpy as np
from matplotlib.axes import Axes
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.patches import Circle, Rectangle

from eventstl.base_station.scene import HalfPlane, half_plane
from eventstl.geometry import CREATE2_BODY_RADIUS_M, Disk
from eventstl.spec.ast import (
    Always,
    AlwaysEventually,
    And,
    Conj,
    EventExpr,
    Eventually,
    EventuallyAlways,
    Implies,
    Item,
    Mission,
    Or,
    Spec,
    Temporal,
    Until,
    fold_events,
)
from eventstl.spec.monitor import (
    SATISFIED,
    UNDECIDED,
    VIOLATED,
    MonitorReport,
    Trace,
    evaluate,
    spec_predicates,
)
from eventstl.spec.predicates import Separation, compile_predicate
from eventstl.wire.messages import FeedbackPayload, PlanPayload

ROBOT_MARKERS = ("o", "s", "^", "D", "v", "P", "X", "*")
VERDICT_COLOURS = {SATISFIED: "#2e9e44", VIOLATED: "#d1342f"}
UNDECIDED_COLOUR = "#8c8c8c"
EVENT_COLOURS = ("#f39c34", "#5b9bd5", "#a569bd", "#d4ac0d", "#48c9b0")
FEEDBACK_COLOUR = "#e67e22"
SEPARATION_COLOUR = "#a04000"
FIGURE_SUFFIXES = (".png", ".pdf", ".svg")  # the figure formats eventstl offers
FIGURE_HEIGHT_IN = 8.5
ROWS_IN_BASE_HEIGHT = 14
"""Item and event rows the base height holds; each row beyond adds ROW_HEIGHT_IN (a team)."""
ROW_HEIGHT_IN = 0.16
MAX_LEGEND_ENTRIES = 16
"""Robots and goals beyond this many are drawn but not listed in a panel's legend."""
PANELS_WIDTH_IN = 7.5


@dataclass(frozen=True)
class _Region:
    """A goal (or keep-out) disk and the (robot, item) pairs that name it."""

    center: tuple[float, float]
    radius: float
    inside: bool
    goals: tuple[tuple[str, str], ...]

    @property
    def robots(self) -> tuple[str, ...]:
        return tuple(dict.fromkeys(robot for robot, _ in self.goals))

    def items(self, robot: str | None = None) -> tuple[str, ...]:
        names = (item for owner, item in self.goals if robot in (None, owner))
        return tuple(dict.fromkeys(names))

    @property
    def where(self) -> str:
        """The disk, as a label tells it apart from the item's other disks."""
        return f"[{self.center[0]:g}, {self.center[1]:g}]"


@dataclass(frozen=True)
class _Plane:
    """A half-plane of the spec (`r3.y > 2`) and the items that name it."""

    plane: HalfPlane
    items: tuple[str, ...]

    @property
    def where(self) -> str:
        """`y > 2`: the side where the predicate holds, as a label says it."""
        return f"{self.plane.axis} {'>' if self.plane.above else '<'} {self.plane.bound:g}"

    def edge(self, trace: Trace, index: int) -> np.ndarray:
        """The robot's signed distance to the boundary (m), negative on the predicate's side."""
        value = trace.states[:, 3 * index + (0 if self.plane.axis == "x" else 1)]
        return (self.plane.bound - value) if self.plane.above else (value - self.plane.bound)


def _labels(names: tuple[str, ...], where: str, shared: set[str]) -> str:
    """Item names, each told apart by `where` when the item has several shapes (A | B)."""
    return ", ".join(f"{name} {where}" if name in shared else name for name in names)


def plot_run(
    mission: Mission,
    trace: Trace,
    out_path: str | Path,
    plans: Sequence[PlanPayload] | None = None,
    feedback: Sequence[FeedbackPayload] | None = None,
    snapshot_times: Sequence[float] | None = None,
    report: MonitorReport | None = None,
) -> None:
    """Draw the run to `out_path`; its extension picks the format (one of FIGURE_SUFFIXES).

    `plans` and `feedback` are the logged `plan` and `feedback` payloads (docs/architecture.md wire
    table); `snapshot_times` (s) default to the start, every event onset and the end.
    `report` is `evaluate(mission, trace)` when the caller has it already (it is not re-run).
    """
    if report is None:
        report = evaluate(mission, trace)
    times = trace.times_s
    if snapshot_times is None:
        snapshot_times = _default_snapshot_times(trace)
    snapshots = sorted({int(np.argmin(np.abs(times - t))) for t in snapshot_times})
    colours = {
        name: matplotlib.colormaps["tab10"](index % 10)
        for index, name in enumerate(mission.robot_names)
    }
    regions, planes = _regions(mission), _planes(mission)
    several = _several_shapes(regions, planes)

    rows = len(mission.spec.items) + len(trace.events)
    extra_in = ROW_HEIGHT_IN * max(0, rows - ROWS_IN_BASE_HEIGHT)
    height_in = FIGURE_HEIGHT_IN + 2 * extra_in  # the timeline and the robustness panels
    aspect = _map_aspect(trace, regions, planes)
    map_width_in = float(np.clip(0.85 * FIGURE_HEIGHT_IN * aspect, 5.5, 11))
    figure = Figure(figsize=(map_width_in + PANELS_WIDTH_IN, height_in), layout="constrained")
    left, right = figure.subfigures(1, 2, width_ratios=[map_width_in, PANELS_WIDTH_IN])
    panel_names = ["timeline", "goals"]
    if len(mission.robots) > 1:
        panel_names.append("separation")
    panel_names.append("robustness")
    row_share = extra_in / (FIGURE_HEIGHT_IN / 4.2)  # panel height units per extra inch
    heights = {"timeline": 1.4 + row_share, "goals": 1.0, "separation": 0.8,
               "robustness": 1.0 + row_share}
    panels = right.subplots(len(panel_names), 1, height_ratios=[heights[n] for n in panel_names])
    axes = dict(zip(panel_names, panels, strict=True))
    time_panels = panel_names[:-1]
    for name in time_panels[1:]:
        axes[name].sharex(axes["timeline"])

    _draw_map(left.subplots(), mission, trace, regions, planes, several, colours, snapshots)
    _draw_timeline(axes["timeline"], mission, trace, report, plans, feedback, snapshots)
    _draw_goal_distances(axes["goals"], mission, trace, regions, planes, several, colours)
    if "separation" in axes:
        _draw_separation(axes["separation"], mission, trace)
    _draw_robustness(axes["robustness"], report)
    axes["timeline"].set_xlim(times[0], times[-1])
    for name in time_panels[:-1]:
        axes[name].tick_params(labelbottom=False)
    axes[time_panels[-1]].set_xlabel("mission time (s)")

    verdict = report.verdict
    satisfied = sum(item.satisfied for item in report.items.values())
    figure.suptitle(
        f"{mission.name}: {verdict} ({satisfied} of {len(report.items)} items satisfied)",
        fontsize=16,
        fontweight="bold",
        color=VERDICT_COLOURS.get(verdict, UNDECIDED_COLOUR),
    )
    figure.savefig(out_path, dpi=110)


def _default_snapshot_times(trace: Trace) -> list[float]:
    times = trace.times_s
    chosen = [float(times[0]), float(times[-1])]
    for held in trace.events.values():
        chosen.extend(float(times[start]) for start, _ in _runs(held))
    return chosen


def _regions(mission: Mission) -> list[_Region]:
    """Disk predicates of the spec, one region per distinct disk."""
    found: dict[tuple, dict[tuple[str, str], None]] = {}
    for item in mission.spec.items:
        for pred in spec_predicates(Spec((item,))):
            shape = compile_predicate(pred, mission.robot_names).shape
            if isinstance(shape, Disk):
                key = (shape.center, shape.radius, shape.inside)
                found.setdefault(key, {})[(shape.robot, item.name)] = None
    return [
        _Region(center, radius, inside, tuple(goals))
        for (center, radius, inside), goals in found.items()
    ]


def _planes(mission: Mission) -> list[_Plane]:
    """Half-plane predicates of the spec (`r3.y > 2`), one per distinct half-plane."""
    found: dict[HalfPlane, dict[str, None]] = {}
    for item in mission.spec.items:
        for pred in spec_predicates(Spec((item,))):
            plane = half_plane(pred)
            if plane is not None:
                found.setdefault(plane, {})[item.name] = None
    return [_Plane(plane, tuple(items)) for plane, items in found.items()]


def _several_shapes(regions: list[_Region], planes: list[_Plane]) -> set[tuple[str, str]]:
    """(robot, item) pairs with more than one shape (`A | B`): their labels say which is which."""
    counts: dict[tuple[str, str], int] = {}
    pairs = [goal for region in regions for goal in region.goals]
    pairs += [(plane.plane.robot, item) for plane in planes for item in plane.items]
    for pair in pairs:
        counts[pair] = counts.get(pair, 0) + 1
    return {pair for pair, count in counts.items() if count > 1}


def _separations(mission: Mission) -> list[float]:
    """The distances (m) the spec keeps between robots, largest first."""
    distances = set()
    for pred in spec_predicates(mission.spec):
        shape = compile_predicate(pred, mission.robot_names).shape
        if isinstance(shape, Separation):
            distances.add(shape.distance)
    return sorted(distances, reverse=True)


def _map_aspect(trace: Trace, regions: list[_Region], planes: list[_Plane]) -> float:
    """Width over height of everything the map shows."""
    xs = [trace.states[:, 0::3].ravel()]
    ys = [trace.states[:, 1::3].ravel()]
    for region in regions:
        xs.append(np.array([region.center[0] - region.radius, region.center[0] + region.radius]))
        ys.append(np.array([region.center[1] - region.radius, region.center[1] + region.radius]))
    for plane in planes:
        (xs if plane.plane.axis == "x" else ys).append(np.array([plane.plane.bound]))
    x, y = np.concatenate(xs), np.concatenate(ys)
    margin = 4 * CREATE2_BODY_RADIUS_M
    return (np.ptp(x) + margin) / (np.ptp(y) + margin)


def _draw_map(
    axes: Axes,
    mission: Mission,
    trace: Trace,
    regions: list[_Region],
    planes: list[_Plane],
    several: set[tuple[str, str]],
    colours: dict,
    snapshots: list[int],
) -> None:
    told_apart = {item for _, item in several}
    for plane in planes:
        _draw_plane(axes, plane, colours[plane.plane.robot], told_apart)
    for region in regions:
        robots = region.robots
        colour = colours[robots[0]] if len(robots) == 1 else "#666666"
        if region.inside:
            axes.add_patch(Circle(region.center, region.radius, facecolor=colour, alpha=0.16))
        else:
            axes.add_patch(
                Circle(region.center, region.radius, fill=False, hatch="//", edgecolor="#999999")
            )
        axes.add_patch(
            Circle(region.center, region.radius, fill=False, edgecolor=colour, linewidth=1.3)
        )
        axes.annotate(
            _labels(region.items(), region.where, told_apart),
            (region.center[0], region.center[1] + region.radius),
            xytext=(0, 3),
            textcoords="offset points",
            ha="center",
            va="bottom",
            fontsize=9,
            color="#333333",
        )
    for index, robot in enumerate(mission.robot_names):
        xs, ys = trace.states[:, 3 * index], trace.states[:, 3 * index + 1]
        colour = colours[robot]
        marker = ROBOT_MARKERS[index % len(ROBOT_MARKERS)]
        axes.plot(
            xs,
            ys,
            color=colour,
            linewidth=1.8,
            marker=marker,
            markersize=4,
            markevery=max(1, xs.size // 12),
            label=robot,
            zorder=3,
        )
        axes.plot(
            xs[0],
            ys[0],
            marker=marker,
            markersize=12,
            markerfacecolor="white",
            markeredgecolor=colour,
            markeredgewidth=2,
            zorder=4,
        )
    for order, sample in enumerate(snapshots):
        shade = 0.3 + 0.6 * (order + 1) / len(snapshots)
        for index, robot in enumerate(mission.robot_names):
            x, y, theta = trace.states[sample, 3 * index : 3 * index + 3]
            _draw_robot(axes, (x, y, theta), colours[robot], shade, str(order + 1))
    snapshot_list = "\n".join(
        f"{order + 1}: t = {trace.times_s[sample]:.1f} s" for order, sample in enumerate(snapshots)
    )
    axes.text(
        1.01,
        0.0,
        "snapshots\n" + snapshot_list,
        transform=axes.transAxes,
        fontsize=8,
        va="bottom",
    )
    axes.set_aspect("equal", adjustable="datalim")
    axes.margins(0.08)
    axes.grid(True, color="#e5e5e5")
    axes.set_xlabel("x (m)")
    axes.set_ylabel("y (m)")
    axes.legend(
        loc="upper left",
        bbox_to_anchor=(1.0, 1.0),
        fontsize=9,
        frameon=False,
        title="robots\n(hollow: start)",
        title_fontsize=9,
    )
    axes.set_title("paths, goal regions, robots at the snapshot times", fontsize=10)


HALF_PLANE_EXTENT_M = 1e4
"""How far a half-plane's shading reaches (m): past any map; it does not move the limits."""


def _draw_plane(axes: Axes, plane: _Plane, colour, told_apart: set[str]) -> None:
    """The boundary of a half-plane (dashed) and its side where the predicate holds (shaded),
    labelled with its items."""
    bound, far = plane.plane.bound, HALF_PLANE_EXTENT_M
    start = bound if plane.plane.above else bound - far
    if plane.plane.axis == "x":
        axes.axvline(bound, color=colour, linestyle="--", linewidth=1.3)
        side = Rectangle((start, -far), far, 2 * far)
        anchor, transform, rotation = (bound, 0.98), axes.get_xaxis_transform(), 90
    else:
        axes.axhline(bound, color=colour, linestyle="--", linewidth=1.3)
        side = Rectangle((-far, start), 2 * far, far)
        anchor, transform, rotation = (0.02, bound), axes.get_yaxis_transform(), 0
    side.set(facecolor=colour, alpha=0.08, edgecolor="none")
    axes.add_artist(side)  # not add_patch: the shading must not widen the map's limits
    label = f"{_labels(plane.items, plane.where, told_apart)} ({plane.plane.robot}: {plane.where})"
    axes.annotate(label, anchor, xycoords=transform, xytext=(2, 3), textcoords="offset points",
                  ha="left", va="top" if rotation else "bottom", rotation=rotation, fontsize=9,
                  color="#333333")


def _draw_robot(
    axes: Axes, pose: tuple[float, float, float], colour, shade: float, label: str
) -> None:
    x, y, theta = pose
    axes.add_patch(
        Circle(
            (x, y),
            CREATE2_BODY_RADIUS_M,
            facecolor=colour,
            alpha=shade * 0.6,
            edgecolor="black",
            linewidth=0.6,
            zorder=5,
        )
    )
    axes.plot(
        [x, x + CREATE2_BODY_RADIUS_M * math.cos(theta)],
        [y, y + CREATE2_BODY_RADIUS_M * math.sin(theta)],
        color="black",
        linewidth=1.5,
        zorder=6,
    )
    axes.text(x, y, label, ha="center", va="center", fontsize=8, fontweight="bold", zorder=7)


def _planned_windows(plans: Sequence[PlanPayload] | None, end: float
                     ) -> dict[str, set[tuple[float, float]]]:
    """Per item, the windows (s) its activations in the plans asked for, clipped at `end`."""
    planned: dict[str, set[tuple[float, float]]] = {}
    for plan in plans or ():
        for active in plan.active:
            t_int = float(active.t_int)
            last = end if active.b is None else t_int + float(active.b)
            planned.setdefault(active.item, set()).add(
                (t_int + float(active.a), min(last, end)))
    return planned


def _item_windows(
    item: Item, mission: Mission, trace: Trace, planned: dict[str, set[tuple[float, float]]]
) -> list[tuple[float, float]]:
    """The time windows (s) the item asked for: its activations in the plans if it has any,
    else from the spec: a top-level window, or for an implication, each stretch its trigger
    held, widened by the body's window (the obligation re-arms at every instant)."""
    if planned.get(item.name):
        return _union(planned[item.name])
    start = float(trace.times_s[0])
    return _union(_spec_windows(item.formula, mission, trace, (start, start)))


def _union(windows) -> list[tuple[float, float]]:
    """Overlapping windows merged (a plan re-anchors its windows every tick)."""
    merged: list[tuple[float, float]] = []
    for start, stop in sorted(windows):
        if merged and start <= merged[-1][1]:
            merged[-1] = (merged[-1][0], max(merged[-1][1], stop))
        else:
            merged.append((start, stop))
    return merged


def _spec_windows(
    formula: Temporal, mission: Mission, trace: Trace, span: tuple[float, float]
) -> list[tuple[float, float]]:
    """Windows of `formula` evaluated at every instant of `span` (s)."""
    end = float(trace.times_s[-1])
    if isinstance(formula, (Eventually, Always, Until)):
        return [(span[0] + formula.a, min(span[1] + formula.b, end))]
    if isinstance(formula, (AlwaysEventually, EventuallyAlways)):
        return [(span[0] + formula.a + formula.c, min(span[1] + formula.b + formula.d, end))]
    if isinstance(formula, (And, Or)):
        return _spec_windows(formula.left, mission, trace, span) + _spec_windows(
            formula.right, mission, trace, span
        )
    if isinstance(formula, Implies):
        times = trace.times_s
        windows = []
        for first, stop in _runs(_trigger_held(formula.cond, mission, trace)):
            trigger_span = (float(times[first]), float(times[stop - 1]))
            if trigger_span[1] >= span[0]:
                clipped = (max(trigger_span[0], span[0]), trigger_span[1])
                windows.extend(_spec_windows(formula.body, mission, trace, clipped))
        return windows
    return []


def _trigger_held(cond: EventExpr | Conj, mission: Mission, trace: Trace) -> np.ndarray:
    """Where an implication's condition holds, sample by sample."""
    if isinstance(cond, Conj):
        values = [
            compile_predicate(pred, mission.robot_names).values(trace.observed(mission.robot_names))
            for pred in cond.preds
        ]
        return np.minimum.reduce(values) >= 0.0
    return fold_events(cond, ref=lambda name: trace.events[name], not_=np.logical_not,
                       and_=np.logical_and, or_=np.logical_or)


def _runs(held: np.ndarray) -> list[tuple[int, int]]:
    """[start, stop) index ranges where a bool signal is true."""
    padded = np.concatenate([[False], held, [False]])
    changes = np.flatnonzero(padded[1:] != padded[:-1])
    return list(zip(changes[::2].tolist(), changes[1::2].tolist(), strict=True))


def _draw_timeline(
    axes: Axes,
    mission: Mission,
    trace: Trace,
    report: MonitorReport,
    plans: Sequence[PlanPayload] | None,
    feedback: Sequence[FeedbackPayload] | None,
    snapshots: list[int],
) -> None:
    """One row per event (shaded while it holds) above one row per item (its windows)."""
    times = trace.times_s
    period = times[1] - times[0] if times.size > 1 else 0.0
    items = mission.spec.items
    planned = _planned_windows(plans, float(times[-1]))
    labels = [f"event {name}" for name in trace.events] + [item.name for item in items]
    row_y = {label: len(labels) - 1 - row for row, label in enumerate(labels)}
    for number, (name, held) in enumerate(trace.events.items()):
        colour = EVENT_COLOURS[number % len(EVENT_COLOURS)]
        y = row_y[f"event {name}"]
        for start, stop in _runs(held):
            axes.axvspan(times[start], times[stop - 1] + period, color=colour, alpha=0.1)
            axes.fill_between(
                [times[start], times[stop - 1] + period], y - 0.35, y + 0.35, color=colour
            )
    if trace.events:
        axes.axhline(len(items) - 0.5, color="#999999", linewidth=0.8)
    for item in items:
        verdict = report.items[item.name]
        colour = VERDICT_COLOURS.get(verdict.verdict, UNDECIDED_COLOUR)
        y = row_y[item.name]
        windows = _item_windows(item, mission, trace, planned)
        if not windows:
            axes.text(times[0], y, " never active", va="center", fontsize=8, color="#777777")
        for start, stop in windows:
            axes.plot(
                [start, stop],
                [y, y],
                color=colour,
                linewidth=7,
                solid_capstyle="butt",
                alpha=0.85,
            )
        if verdict.first_violation_t is not None:
            axes.plot(verdict.first_violation_t, y, "kx", markersize=9, markeredgewidth=2.2)
    present = {verdict.verdict for verdict in report.items.values()}
    handles = [
        Line2D(
            [], [], color=VERDICT_COLOURS.get(verdict, UNDECIDED_COLOUR), linewidth=6, label=verdict
        )
        for verdict in (SATISFIED, VIOLATED, UNDECIDED)
        if verdict in present
    ]
    if any(verdict.first_violation_t is not None for verdict in report.items.values()):
        handles.append(
            Line2D([], [], color="black", marker="x", linestyle="none", label="first violation")
        )
    feedback_times = [float(entry.t) for entry in feedback or ()]
    feedback_times = [t for t in feedback_times if times[0] <= t <= times[-1]]
    for t in feedback_times:
        axes.axvline(t, color=FEEDBACK_COLOUR, linewidth=1.2, linestyle="--")
    if feedback_times:
        handles.append(Line2D([], [], color=FEEDBACK_COLOUR, linestyle="--", label="feedback"))
    for order, sample in enumerate(snapshots):
        axes.axvline(times[sample], color="#444444", linewidth=0.8, linestyle=":")
        axes.annotate(
            str(order + 1),
            (times[sample], 1.0),
            xycoords=("data", "axes fraction"),
            xytext=(0, 2),
            textcoords="offset points",
            ha="center",
            va="bottom",
            fontsize=7,
            bbox={"boxstyle": "circle,pad=0.15", "facecolor": "white", "edgecolor": "#444444"},
            annotation_clip=False,
        )
    axes.set_yticks([row_y[label] for label in labels], labels, fontsize=9)
    axes.set_ylim(-0.7, len(labels) - 0.3)
    source = "plan activations, else spec windows" if plans else "spec windows"
    axes.set_title(f"events and item windows ({source})", fontsize=10, pad=14)
    axes.legend(
        handles=handles, loc="upper left", bbox_to_anchor=(1.0, 1.0), fontsize=8, frameon=False
    )


def _draw_goal_distances(
    axes: Axes,
    mission: Mission,
    trace: Trace,
    regions: list[_Region],
    planes: list[_Plane],
    several: set[tuple[str, str]],
    colours: dict,
) -> None:
    styles = ("-", "--", ":", "-.")
    drawn: dict[str, int] = {}
    curves = []  # (robot, edge m, label)
    for region in regions:
        if not region.inside:
            continue
        for robot in region.robots:
            index = mission.robot_index(robot)
            offset = trace.states[:, 3 * index : 3 * index + 2] - np.asarray(region.center)
            told_apart = {item for owner, item in several if owner == robot}
            curves.append((robot, np.hypot(offset[:, 0], offset[:, 1]) - region.radius,
                           _labels(region.items(robot), region.where, told_apart)))
    for plane in planes:
        robot = plane.plane.robot
        told_apart = {item for owner, item in several if owner == robot}
        curves.append((robot, plane.edge(trace, mission.robot_index(robot)),
                       _labels(plane.items, plane.where, told_apart)))
    for robot, edge, label in curves:
        axes.plot(
            trace.times_s,
            edge,
            color=colours[robot],
            linestyle=styles[drawn.get(robot, 0) % len(styles)],
            linewidth=1.5,
            label=f"{robot} to {label}",
        )
        drawn[robot] = drawn.get(robot, 0) + 1
    if drawn:
        bottom, top = axes.get_ylim()
        axes.axhspan(-10.0, 0.0, color=VERDICT_COLOURS[SATISFIED], alpha=0.08)
        axes.axhline(0.0, color=VERDICT_COLOURS[SATISFIED], linewidth=1.0)
        axes.set_ylim(max(bottom, -1.0), top)
        handles, labels = axes.get_legend_handles_labels()
        if len(handles) > MAX_LEGEND_ENTRIES:  # a team: the colours say which robot
            more = len(handles) - MAX_LEGEND_ENTRIES + 1
            handles = handles[:MAX_LEGEND_ENTRIES - 1] + [Line2D([], [], linestyle="none")]
            labels = labels[:MAX_LEGEND_ENTRIES - 1] + [f"... and {more} more"]
        axes.legend(handles, labels, loc="upper left", bbox_to_anchor=(1.0, 1.0), fontsize=8,
                    frameon=False)
    else:
        axes.text(
            0.5,
            0.5,
            "no goal regions in the spec",
            transform=axes.transAxes,
            ha="center",
            va="center",
            color="#777777",
        )
    axes.set_ylabel("to edge (m)", fontsize=9)
    axes.set_title("distance of each robot to its goal regions (inside below 0)", fontsize=10)
    axes.grid(True, color="#eeeeee")


def _draw_separation(axes: Axes, mission: Mission, trace: Trace) -> None:
    count = len(mission.robots)
    positions = trace.states.reshape(trace.times_s.size, count, 3)[:, :, :2]
    closest = np.full(trace.times_s.size, np.inf)
    for first in range(count):
        for second in range(first + 1, count):
            gap = np.linalg.norm(positions[:, first] - positions[:, second], axis=1)
            closest = np.minimum(closest, gap)
    axes.plot(trace.times_s, closest, color="#34495e", linewidth=1.6, label="closest pair")
    for distance in _separations(mission):
        axes.axhline(
            distance,
            color=SEPARATION_COLOUR,
            linestyle="--",
            linewidth=1.0,
            label=f"at least {distance:g} m",
        )
        axes.axhspan(0.0, distance, color=SEPARATION_COLOUR, alpha=0.06)
    axes.set_ylim(bottom=0.0)
    axes.set_ylabel("separation (m)", fontsize=9)
    axes.set_title("closest pair of robots", fontsize=10)
    axes.legend(loc="upper left", bbox_to_anchor=(1.0, 1.0), fontsize=8, frameon=False)
    axes.grid(True, color="#eeeeee")


def _draw_robustness(axes: Axes, report: MonitorReport) -> None:
    """One bar per item; the value (and whether a window is still open) in a column beside."""
    names = list(report.items)
    verdicts = [report.items[name] for name in names]
    measured = [abs(verdict.robustness) for verdict in verdicts if not verdict.vacuous]
    scale = max(measured, default=0.0) or 1.0
    rows = np.arange(len(names))[::-1]
    beside = axes.get_yaxis_transform()
    for row, verdict in zip(rows, verdicts, strict=True):
        colour = VERDICT_COLOURS.get(verdict.verdict, UNDECIDED_COLOUR)
        if verdict.vacuous:
            axes.text(
                0.0,
                row,
                "  vacuous: nothing constrained it",
                va="center",
                fontsize=8,
                color="#666666",
            )
        else:
            shown = float(np.clip(verdict.robustness, -scale, scale))
            axes.barh(row, shown, color=colour, height=0.6)
        label = "vacuous" if verdict.vacuous else f"{verdict.robustness:+.3g}"
        if not verdict.complete:
            label += ", open"
        axes.text(1.02, row, label, transform=beside, va="center", fontsize=8, color=colour)
    axes.axvline(0.0, color="black", linewidth=0.8)
    axes.set_yticks(rows, names, fontsize=9)
    axes.set_ylim(-0.6, len(names) - 0.4)
    axes.set_xlim(-1.1 * scale, 1.1 * scale)
    axes.set_title(
        "robustness of each item at t = 0 (open: a window runs past the end)", fontsize=10
    )
    axes.grid(True, axis="x", color="#eeeeee")
    axes.set_axisbelow(True)

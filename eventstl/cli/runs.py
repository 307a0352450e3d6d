"""`eventstl verify RUN.mcap` and `eventstl plot RUN.mcap -o FIG.png`: judge and draw a
recorded run from its log alone (docs/architecture.md, "Log")."""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from eventstl.base_station.recorder import RunLog, read_run
from eventstl.sim.truth import JudgedTrace, judged_trace
from eventstl.spec.ast import Mission
from eventstl.spec.errors import MissionError
from eventstl.spec.mission import load_mission
from eventstl.spec.monitor import SATISFIED, VIOLATED, MonitorReport, Trace, evaluate

if TYPE_CHECKING:  # rich draws the verdicts on a terminal only: `verify --json` skips it
    from rich.table import Table

VERDICT_STYLES = {SATISFIED: "green", VIOLATED: "bold red"}


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    verify = subparsers.add_parser(
        "verify",
        help="per-item verdict and robustness of a recorded run",
        description="Judge every item of the mission against the run recorded in RUN.mcap "
        "(per-instant semantics, on the log's robot states and events; on the true poses when "
        "a simulator logged them, with the estimation error). Exit 0 if every item "
        "is satisfied, 1 if any is violated or undecided (a window runs past the end of the "
        "log), 2 for bad input. A log cut short (the recorder was killed) is judged up to "
        "where it ends, with a warning.",
    )
    verify.add_argument("run_log", metavar="RUN.mcap", help="run log written by sim or base")
    verify.add_argument(
        "--mission",
        metavar="FILE",
        default=None,
        help="judge against this mission file instead of the one recorded in the log (same robots)",
    )
    verify.add_argument("--json", action="store_true", help="print the verdicts as JSON")
    verify.set_defaults(run=run_verify)

    plot = subparsers.add_parser(
        "plot",
        help="draw a recorded run: paths, goal regions, snapshots, timeline, robustness",
        description="Draw the run recorded in RUN.mcap to a figure like the paper's (PNG, PDF "
        "or SVG, by the extension of FIG).",
    )
    plot.add_argument("run_log", metavar="RUN.mcap", help="run log written by sim or base")
    plot.add_argument("-o", "--out", metavar="FIG.png", required=True,
                      help="figure to write: .png, .pdf or .svg")
    plot.set_defaults(run=run_plot)


def run_verify(args: argparse.Namespace) -> int:
    log = read_run(args.run_log)
    _warn_if_cut_short(log, "verdicts cover what was recorded")
    judged = judged_trace(log)
    mission, trace = _mission_and_trace(log, args.mission, judged.trace)
    with _blamed_on(log.path):
        report = evaluate(mission, trace)
    if args.json:
        document = {"run": log.path, "segments": list(log.segments), "mission": mission.name,
                    "truncated": log.truncated,
                    "lost_s": [list(span) for span in log.lost_s],
                    "state_gaps": {robot: [list(gap) for gap in gaps]
                                   for robot, gaps in log.state_gaps().items()},
                    **report.to_dict(), **judged.to_dict()}
        print(json.dumps(document, indent=2))
    else:
        from rich.console import Console

        console = Console()
        console.print(verdict_table(mission, report))
        console.print(judged_note(judged), markup=False, highlight=False)
    return 0 if report.satisfied else 1


def run_plot(args: argparse.Namespace) -> int:
    # matplotlib is imported here, not at the top: it costs every other command ~0.7 s.
    from eventstl.sim.plot import FIGURE_SUFFIXES, plot_run

    if Path(args.out).suffix.lower() not in FIGURE_SUFFIXES:
        raise MissionError(f"-o {args.out}: the figure format is taken from the extension; "
                           "use .png, .pdf or .svg")
    log = read_run(args.run_log)
    _warn_if_cut_short(log, "the figure shows what was recorded")
    trace = log.trace()
    try:
        with _blamed_on(log.path):
            plot_run(log.mission, trace, args.out, plans=log.plans, feedback=log.feedback)
    except OSError as error:
        raise MissionError(f"cannot write the figure: {error.strerror}", args.out) from None
    return 0


def verdict_table(mission: Mission, report: MonitorReport) -> Table:
    """One row per item: verdict, robustness, when it first failed, what is still open."""
    from rich.table import Table

    verdict = report.verdict
    table = Table(
        title=f"{mission.name}: [{VERDICT_STYLES.get(verdict, 'yellow')}]{verdict}[/]",
        caption=f"{report.end_s:g} s of log at {report.period_s:g} s per sample"
        + (" (resampled)" if report.resampled else ""),
    )
    table.add_column("item")
    table.add_column("verdict")
    table.add_column("robustness", justify="right")
    table.add_column("note")
    for name, item in report.items.items():
        notes = []
        if item.first_violation_t is not None:
            notes.append(f"violated by t = {item.first_violation_t:g} s")
        if item.deadline_beyond_end_s is not None:
            notes.append(f"window runs to t = {item.deadline_beyond_end_s:g} s, past the end")
        if item.rests_on_gap:
            notes.append("decided by a gap in a robot's states (see above)")
        robustness = "vacuous (never triggered)" if item.vacuous else f"{item.robustness:+.3f}"
        style = VERDICT_STYLES.get(item.verdict, "yellow")
        table.add_row(name, f"[{style}]{item.verdict}[/]", robustness, "; ".join(notes))
    return table


def judged_note(judged: JudgedTrace) -> str:
    """One line saying what the verdicts are about: the truth (with the estimation error) or
    the robots' own estimates."""
    if judged.error is None:
        return "judged on the robots' reported poses (the log has no true poses)"
    error = judged.error
    return (f"judged on the simulator's true poses; estimation error: position median "
            f"{error.position_median_m:.3f} m, p95 {error.position_p95_m:.3f} m, max "
            f"{error.position_max_m:.3f} m; heading max {error.heading_max_rad:.3f} rad")


def _warn_if_cut_short(log: RunLog, consequence: str) -> None:
    """One stderr line for a salvaged log, so nobody mistakes its end for the mission's."""
    if len(log.segments) > 1:
        sys.stderr.write(f"{log.path}: the run was continued by a restarted base station; "
                         f"read as one from {len(log.segments)} segments: "
                         f"{', '.join(log.segments)}\n")
    for robot, gaps in log.state_gaps().items():
        shown = ", ".join(f"{start:g}-{end:g}" for start, end in gaps[:5])
        more = f" and {len(gaps) - 5} more" if len(gaps) > 5 else ""
        sys.stderr.write(f"{log.path}: warning: robot {robot}'s states have gaps at t = "
                         f"{shown}{more} s: what it did then is not in the log\n")
    for start_s, end_s in log.lost_s:
        span = f"t = {start_s:g}-{end_s:g} s" if end_s is not None else f"after t = {start_s:g} s"
        sys.stderr.write(f"{log.path}: warning: a damaged chunk lost what was logged in "
                         f"{span}; the chunks after it were read; {consequence}\n")
    if log.truncated:
        sys.stderr.write(f"{log.path}: warning: the log was cut short at "
                         f"t = {log.recorded_until_s:g} s; {consequence}\n")


@contextmanager
def _blamed_on(log_path: str) -> Iterator[None]:
    """Name the run log in errors about the trace (the monitor's errors carry no file)."""
    try:
        yield
    except MissionError as error:
        if error.path is not None:
            raise
        raise MissionError(error.message, log_path) from None


def _mission_and_trace(log: RunLog, mission_path: str | None,
                       trace: Trace | None = None) -> tuple[Mission, Trace]:
    """The recorded mission and `trace` (default: the log's), or `mission_path`'s mission on it.

    The trace's state columns follow the log's robot order; an override mission must name the
    same robots (in any order) and is given the columns in its own order.
    """
    trace = log.trace() if trace is None else trace
    if mission_path is None:
        return log.mission, trace
    mission = load_mission(mission_path)
    recorded = log.mission.robot_names
    if sorted(mission.robot_names) != sorted(recorded):
        raise MissionError(
            f"the mission's robots ({', '.join(mission.robot_names)}) are not the robots of "
            f"the run ({', '.join(recorded)})",
            mission_path,
        )
    missing = [name for name in mission.events if name not in trace.events]
    if missing:
        raise MissionError(
            f"the run log has no event {', '.join(missing)} of the mission", mission_path
        )
    columns = [
        3 * recorded.index(name) + offset for name in mission.robot_names for offset in range(3)
    ]
    reordered = Trace(trace.times_s, trace.states[:, np.asarray(columns)], trace.events,
                      trace.unknown, trace.battery)
    return mission, reordered

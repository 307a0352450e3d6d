"""`eventstl sweep`: one mission run `--fast` many times, each with its own seed and event time.

Success over many seeds and event times is what a world profile is for: one run in `realistic`
proves little. Runs go to a process pool (each worker compiles the mission from its file, so
nothing unpicklable crosses processes); every run writes its own run.mcap and report.json, and
the sweep writes summary.json and a figure of success over event time and seed.

A run "has feedback before its violation" when every item it violated was preceded (at or
before the item's first violation) by a feedback record naming that item or by a robot-wide
hold (a stale pose: no items named). A safety item is one with a HOLD over two or more robots
(a separation).
"""

from __future__ import annotations

import json
import math
import multiprocessing
import re
import signal
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.colors import ListedColormap
from matplotlib.figure import Figure

from eventstl.sim.profiles import WorldProfile
from eventstl.spec.abstraction import HOLD, abstract
from eventstl.spec.ast import Mission, ScheduledEvent
from eventstl.spec.errors import MissionError

_EVENT_RANGE = re.compile(
    r"^(?P<name>[A-Za-z_][A-Za-z0-9_]*)@(?P<a>[0-9]+(\.[0-9]*)?):(?P<b>[0-9]+(\.[0-9]*)?)"
    r":(?P<step>[0-9]+(\.[0-9]*)?)$")
MAX_RUNS = 100_000


@dataclass(frozen=True)
class EventSweep:
    """Raise event `name` at each of `times_s` (one set of runs per time)."""

    name: str
    times_s: tuple[float, ...]

    @staticmethod
    def parse(text: str, mission: Mission) -> EventSweep:
        """`NAME@A:B:STEP`: times A, A + STEP, ... up to B (s)."""
        match = _EVENT_RANGE.match(text)
        if match is None:
            raise MissionError(f"--event {text!r}: expected NAME@A:B:STEP, e.g. alarm@0:24:2")
        if match["name"] not in mission.events:
            known = ", ".join(mission.events) or "none"
            raise MissionError(f"--event {text!r}: unknown event {match['name']!r} "
                               f"(events: {known})")
        start, end, step = float(match["a"]), float(match["b"]), float(match["step"])
        if step <= 0.0 or end < start:
            raise MissionError(f"--event {text!r}: needs A <= B and STEP > 0")
        count = math.floor((end - start) / step + 1e-9) + 1
        if count > MAX_RUNS:
            raise MissionError(f"--event {text!r}: {count} event times; at most {MAX_RUNS}")
        if end > mission.sim.duration_s:
            raise MissionError(f"--event {text!r}: B = {end:g} s is past the mission's "
                               f"sim.duration of {mission.sim.duration_s:g} s")
        return EventSweep(match["name"], tuple(round(start + k * step, 9)
                                               for k in range(count)))


@dataclass(frozen=True)
class SweepJob:
    """One run of a sweep: everything a worker process needs (all picklable)."""

    mission_path: str
    world: WorldProfile
    event: str | None
    event_t: float | None
    out_dir: Path

    @property
    def label(self) -> str:
        where = "" if self.event is None else f"{self.event}@{self.event_t:g} "
        return f"{where}seed {self.world.seed}"


@dataclass(frozen=True)
class RunResult:
    """What one run's report says, reduced to what a sweep counts."""

    job: SweepJob
    satisfied: bool
    robustness: dict[str, float | None]
    violated: tuple[str, ...]
    safety_violated: bool
    feedback_before_violation: bool
    seconds: float


def plan_jobs(mission_path: str, world: WorldProfile, seeds: int, event: EventSweep | None,
              out_dir: Path) -> list[SweepJob]:
    """Every (event time, seed) pair; seeds run from the profile's seed upward."""
    times: tuple[float | None, ...] = (None,) if event is None else event.times_s
    jobs = []
    for event_t in times:
        for k in range(seeds):
            run_world = world.with_seed(world.seed + k)
            name = f"seed{run_world.seed}" if event_t is None else \
                f"{event.name}@{event_t:g}-seed{run_world.seed}"  # type: ignore[union-attr]
            jobs.append(SweepJob(mission_path, run_world, None if event is None else event.name,
                                 event_t, out_dir / "runs" / name))
    return jobs


def run_job(job: SweepJob) -> RunResult:
    """One fast run in this process; judged on the truth, feedback checked against verdicts."""
    from eventstl.base_station.core import compile_mission
    from eventstl.sim.fast import run_fast
    from eventstl.spec.mission import load_mission

    started = time.perf_counter()
    mission = load_mission(job.mission_path)
    compiled = compile_mission(mission)
    schedule = None if job.event is None else (
        ScheduledEvent(float(job.event_t), ((job.event, True),)),)  # type: ignore[arg-type]
    report = run_fast(compiled, job.out_dir, schedule, world=job.world, plot=False).report
    safety = safety_items(mission)
    items = report["items"]
    violated = tuple(name for name, item in items.items() if not item["satisfied"])
    explained = all(_feedback_before(report["feedback"], name, items[name]["first_violation_t"])
                    for name in violated)
    return RunResult(
        job=job,
        satisfied=bool(report["satisfied"]),
        robustness={name: None if item["vacuous"] else float(item["robustness"])
                    for name, item in items.items()},
        violated=violated,
        safety_violated=any(name in safety for name in violated),
        feedback_before_violation=bool(violated) and explained,
        seconds=time.perf_counter() - started,
    )


def safety_items(mission: Mission) -> set[str]:
    """Items that keep robots apart: a HOLD over two or more robots."""
    return {prop.item for prop in abstract(mission).propositions
            if prop.kind == HOLD and len(prop.robots) >= 2}


def _feedback_before(feedback: list[dict[str, Any]], item: str, violated_t: float | None) -> bool:
    """Whether a record naming `item`, or a robot-wide hold, came by its first violation."""
    deadline = math.inf if violated_t is None else violated_t + 1e-6
    return any(record["t"] <= deadline and (item in record["items"] or not record["items"])
               for record in feedback)


def run_jobs(jobs: list[SweepJob], processes: int,
             on_result: Callable[[int, RunResult], None]) -> list[RunResult]:
    """Run every job on `processes` worker processes (in this one if 1), in job order."""
    results: list[RunResult | None] = [None] * len(jobs)
    for done, (index, result) in enumerate(_completed(jobs, processes), start=1):
        results[index] = result
        on_result(done, result)
    return [result for result in results if result is not None]


def _completed(jobs: list[SweepJob], processes: int) -> Iterator[tuple[int, RunResult]]:
    if processes <= 1:
        yield from ((index, run_job(job)) for index, job in enumerate(jobs))
        return
    # fork: workers inherit the imported modules (Spot, PIQP) instead of importing them again.
    context = multiprocessing.get_context("fork")
    # Workers ignore Ctrl-C: the parent answers it, keeping the runs that finished, and the
    # pool's exit stops them.
    with context.Pool(processes, signal.signal, (signal.SIGINT, signal.SIG_IGN)) as pool:
        yield from pool.imap_unordered(_run_indexed, enumerate(jobs))


def _run_indexed(indexed: tuple[int, SweepJob]) -> tuple[int, RunResult]:
    index, job = indexed
    return index, run_job(job)


def summarize(results: list[RunResult]) -> dict[str, Any]:
    """The summary.json document."""
    violated = [result for result in results if not result.satisfied]
    robustness: dict[str, list[float]] = {}
    for result in results:
        for name, value in result.robustness.items():
            robustness.setdefault(name, [])
            if value is not None:
                robustness[name].append(value)
    return {
        "runs": len(results),
        "satisfied": len(results) - len(violated),
        "violated": len(violated),
        "success_rate": (len(results) - len(violated)) / len(results) if results else 0.0,
        "safety_violations": sum(result.safety_violated for result in results),
        "feedback_before_violation": sum(result.feedback_before_violation for result in violated),
        "min_robustness": {name: [min(values), float(np.median(values))] if values else None
                           for name, values in robustness.items()},
        "per_run": [{"run": str(result.job.out_dir), "seed": result.job.world.seed,
                     "event_t": result.job.event_t, "satisfied": result.satisfied,
                     "violated": list(result.violated),
                     "feedback_before_violation": result.feedback_before_violation}
                    for result in results],
    }


def write_summary(out_dir: Path, summary: dict[str, Any], world: WorldProfile,
                  mission_name: str) -> Path:
    path = out_dir / "summary.json"
    document = {"mission": mission_name, "world": world.to_dict(), **summary}
    path.write_text(json.dumps(document, indent=2) + "\n")
    return path


def plot_sweep(results: list[RunResult], path: Path, title: str) -> None:
    """Success (green) or violation (red; hatched when not preceded by feedback) per event time
    (x) and seed (y), with the success rate per event time above."""
    times = sorted({-1.0 if result.job.event_t is None else result.job.event_t
                    for result in results})
    seeds = sorted({result.job.world.seed for result in results})
    grid = np.full((len(seeds), len(times)), np.nan)
    for result in results:
        column = times.index(-1.0 if result.job.event_t is None else result.job.event_t)
        row = seeds.index(result.job.world.seed)
        grid[row, column] = 1.0 if result.satisfied else (
            0.5 if result.feedback_before_violation else 0.0)
    figure = Figure(figsize=(max(6.0, 0.35 * len(times) + 2.0), 6.0), layout="constrained")
    rate_axes, grid_axes = figure.subplots(2, 1, height_ratios=(1, 3), sharex=True)
    positions = np.arange(len(times))
    rate_axes.plot(positions, np.nanmean(grid == 1.0, axis=0) * 100.0, marker="o")
    rate_axes.set_ylabel("success, %")
    rate_axes.set_ylim(-5, 105)
    rate_axes.set_title(title)
    colours = ListedColormap(["#c0392b", "#e67e22", "#27ae60"])
    grid_axes.imshow(grid, aspect="auto", cmap=colours, vmin=0.0, vmax=1.0,
                     interpolation="nearest", origin="lower")
    grid_axes.set_xticks(positions, ["none" if t < 0 else f"{t:g}" for t in times],
                         rotation=90 if len(times) > 12 else 0)
    grid_axes.set_xlabel("event time, s")
    grid_axes.set_ylabel("seed")
    grid_axes.set_yticks(np.arange(len(seeds))[:: max(1, len(seeds) // 10)],
                         [str(seed) for seed in seeds][:: max(1, len(seeds) // 10)])
    grid_axes.text(1.0, -0.12 if len(times) <= 12 else -0.2,
                   "green: satisfied  orange: violated after feedback  red: violated, no feedback",
                   transform=grid_axes.transAxes, ha="right", fontsize=8)
    figure.savefig(path, dpi=100)

"""`eventstl sweep MISSION`: many `sim --fast` runs in parallel, each with its own seed and event
time; DIR/summary.json, DIR/sweep.png and every run's log under DIR/runs/."""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

from eventstl.cli.sim import add_world_arguments
from eventstl.signals import EXIT_INTERRUPTED
from eventstl.sim.profiles import resolve_profile
from eventstl.spec.errors import MissionError
from eventstl.spec.mission import load_mission

MAX_SEEDS = 100_000


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "sweep",
        help="many --fast runs over seeds and event times: success rate, summary, figure",
        description="Run MISSION with `sim --fast` once per seed (and per event time with "
        "--event NAME@A:B:STEP), in parallel; write DIR/runs/*/run.mcap and report.json, "
        "DIR/summary.json and DIR/sweep.png. Runs are judged on the true poses. Exit 0 if "
        "every run satisfied every item, 1 if any run violated one, 2 for bad input.",
    )
    parser.add_argument("mission", metavar="MISSION", help="mission file (YAML)")
    parser.add_argument("--seeds", metavar="N", type=int, default=10,
                        help="runs per event time, seeds S..S+N-1 from the profile's seed S "
                        "(or --seed) (default 10)")
    parser.add_argument("--event", metavar="NAME@A:B:STEP", default=None,
                        help="raise event NAME at A, A+STEP, ... up to B s (one set of runs per "
                        "time), replacing the mission's sim.events; default: the mission's own")
    parser.add_argument("--jobs", metavar="J", type=int, default=None,
                        help="worker processes (default: every core)")
    parser.add_argument("--out", metavar="DIR", required=True, help="output folder")
    parser.add_argument("--json", action="store_true", help="print summary.json to stdout")
    add_world_arguments(parser)
    parser.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    from eventstl.sim.sweep import (
        EventSweep,
        RunResult,
        plan_jobs,
        plot_sweep,
        run_jobs,
        summarize,
        write_summary,
    )

    mission = load_mission(args.mission)
    if not 1 <= args.seeds <= MAX_SEEDS:
        raise MissionError(f"--seeds must be in [1, {MAX_SEEDS}], got {args.seeds}")
    cores = os.cpu_count() or 1
    jobs_count = cores if args.jobs is None else args.jobs
    if not 1 <= jobs_count <= 4 * cores:
        raise MissionError(f"--jobs must be in [1, {4 * cores}] on this machine, got {args.jobs}")
    if args.seed is not None and not 0 <= args.seed < 2**32 - args.seeds:
        raise MissionError(f"--seed must be in [0, 2^32 - seeds), got {args.seed}")
    world = resolve_profile(args.world, args.seed)
    event = None if args.event is None else EventSweep.parse(args.event, mission)
    out_dir = Path(args.out)
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
    except OSError as error:
        raise MissionError(f"--out {out_dir}: cannot create the folder: {error.strerror}") from None
    jobs = plan_jobs(args.mission, world, args.seeds, event, out_dir)
    console = Console(stderr=True)
    interactive = sys.stderr.isatty()
    columns = (TextColumn("[bold]sweep"), BarColumn(), MofNCompleteColumn(),
               TextColumn("{task.fields[failed]} violated"), TimeElapsedColumn())
    started = time.perf_counter()
    with Progress(*columns, console=console, transient=True, disable=not interactive) as bar:
        task = bar.add_task("sweep", total=len(jobs), failed=0)
        failed = 0
        finished: list[RunResult] = []

        def on_result(done: int, result: RunResult) -> None:
            nonlocal failed
            finished.append(result)
            failed += not result.satisfied
            bar.update(task, completed=done, failed=failed)
            if not interactive:
                verdict = "satisfied" if result.satisfied else \
                    f"VIOLATED {', '.join(result.violated)}"
                sys.stderr.write(f"sweep {done}/{len(jobs)}: {result.job.label}: {verdict} "
                                 f"({result.seconds:.1f} s)\n")
                sys.stderr.flush()

        try:
            results, interrupted = run_jobs(jobs, min(jobs_count, len(jobs)), on_result), False
        except KeyboardInterrupt:  # Ctrl-C: the summary and figure of the runs that finished
            if not finished:
                raise
            sys.stderr.write(f"interrupted: writing the summary of the {len(finished)} runs "
                             "that finished\n")
            results, interrupted = sorted(finished, key=lambda done: jobs.index(done.job)), True
    elapsed_s = time.perf_counter() - started
    summary = summarize(results)
    summary["elapsed_s"] = elapsed_s
    summary["interrupted"] = interrupted
    summary_path = write_summary(out_dir, summary, world, mission.name)
    figure_path = out_dir / "sweep.png"
    plot_sweep(results, figure_path, f"{mission.name}, world {world.name}: "
               f"{summary['satisfied']}/{summary['runs']} satisfied")
    if args.json:
        print(json.dumps({key: value for key, value in summary.items() if key != "per_run"},
                         indent=2))
    else:
        print(f"{mission.name}, world {world.name}: {summary['satisfied']}/{summary['runs']} "
              f"runs satisfied ({100 * summary['success_rate']:.1f}%), "
              f"{summary['safety_violations']} with a safety violation, "
              f"{summary['feedback_before_violation']}/{summary['violated']} violations "
              f"preceded by feedback; {elapsed_s:.1f} s"
              + (f" (interrupted after {len(results)} of {len(jobs)} runs)" if interrupted
                 else ""))
        print(f"wrote {summary_path}, {figure_path}")
    if interrupted:
        return EXIT_INTERRUPTED
    return 0 if summary["violated"] == 0 else 1

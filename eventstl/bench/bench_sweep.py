"""Sweep benchmark: 100 `--fast` runs of the physical demo (alarm at 0, 1, ..., 24 s, 4 seeds)
on every core, as `eventstl sweep` runs them; target under 60 s on a 2-core machine.

Reported per world profile: wall time, runs per second, success rate. The runs go to a
temporary folder that is removed afterwards.
"""

from __future__ import annotations

import os
import tempfile
import time
from pathlib import Path

from eventstl.sim.profiles import BUILT_IN
from eventstl.sim.sweep import EventSweep, plan_jobs, run_jobs, summarize
from eventstl.spec.mission import load_mission

PHYSICAL = Path(__file__).resolve().parents[1] / "examples" / "paper_physical.yaml"
SEEDS = 4
ALARM_TIMES_S = tuple(float(t) for t in range(25))
TARGET_S = 60.0


def run(json: bool = False) -> dict:
    mission = load_mission(PHYSICAL)
    event = EventSweep("alarm", ALARM_TIMES_S)
    processes = os.cpu_count() or 1
    results = {}
    for world in ("ideal", "realistic"):
        with tempfile.TemporaryDirectory() as folder:
            jobs = plan_jobs(str(PHYSICAL), BUILT_IN[world], SEEDS, event, Path(folder))
            started = time.perf_counter()
            summary = summarize(run_jobs(jobs, min(processes, len(jobs)), lambda *_: None))
            wall_s = time.perf_counter() - started
        results[world] = {"runs": summary["runs"], "wall_s": round(wall_s, 1),
                          "runs_per_s": round(summary["runs"] / wall_s, 2),
                          "success_rate": summary["success_rate"],
                          "under_target": wall_s < TARGET_S, "processes": processes}
        if not json:
            print(f"{mission.name} x{summary['runs']} in {world}: {wall_s:.1f} s on "
                  f"{processes} processes ({summary['runs'] / wall_s:.2f} runs/s, target "
                  f"< {TARGET_S:g} s), success {100 * summary['success_rate']:.0f}%")
    return results

"""Crossing benchmark: 16 Create 2s crossing through the base station's planner.

`crossing_mission(16)` (eventstl.sim.scenarios: 16 Create 2s on a 4 m circle, each bound for
its antipode, every pair 0.3 m apart) compiled and run by `sim --fast`'s code, the real
planner choosing the goals (bench_control's dense study uses a stand-in planner). The outcome
is checked, not only timed: the run must be satisfied, the separation item's robustness
positive and no safety row relaxed (reach rows may give way, safety never); a run that misses
any of these fails the benchmark. Moved here from the test suite, where it cost ~10 s of CPU.
"""

from __future__ import annotations

import tempfile
import time
from pathlib import Path

from eventstl.base_station.core import compile_mission
from eventstl.sim.fast import run_fast
from eventstl.sim.scenarios import crossing_mission

ROBOTS = 16


def run(json: bool = False) -> dict:
    with tempfile.TemporaryDirectory() as folder:
        started, cpu_started = time.perf_counter(), time.process_time()
        compiled = compile_mission(crossing_mission(ROBOTS), cache_dir=str(Path(folder, "cache")))
        report = run_fast(compiled, Path(folder, "run"), plot=False).report
        wall_s, cpu_s = time.perf_counter() - started, time.process_time() - cpu_started
    missed = sorted(name for name, item in report["items"].items() if not item["satisfied"])
    if not report["satisfied"]:
        raise RuntimeError(f"the {ROBOTS}-Create crossing is violated: {', '.join(missed)}")
    if report["items"]["apart"]["robustness"] <= 0.0:
        raise RuntimeError(f"the {ROBOTS}-Create crossing came closer than its separation")
    if report["relaxed_safety_robot_steps"] != 0:
        raise RuntimeError(f"the {ROBOTS}-Create crossing relaxed "
                           f"{report['relaxed_safety_robot_steps']} safety robot-steps")
    results = {
        "robots": ROBOTS,
        "apart_robustness_m": report["items"]["apart"]["robustness"],
        "relaxed_robot_steps": report["relaxed_robot_steps"],
        "compile_and_run_wall_s": round(wall_s, 2),
        "compile_and_run_cpu_s": round(cpu_s, 2),
        "control_step_cpu_us": report["control_step_cpu_us"],
    }
    if not json:
        step = results["control_step_cpu_us"]
        print(f"{ROBOTS} Create 2s crossing through the planner: satisfied, apart robustness "
              f"{results['apart_robustness_m']:.3f} m, no safety row relaxed "
              f"({results['relaxed_robot_steps']} reach robot-steps relaxed); compile + run "
              f"{wall_s:.1f} s wall, {cpu_s:.1f} s CPU; control step of all robots "
              f"{step['median'] / 1e3:.2f}/{step['p95'] / 1e3:.2f} ms CPU (median/p95)")
    return results


if __name__ == "__main__":
    run()

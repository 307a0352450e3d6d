"""Scale benchmark: generated teams of 2-32 robots and tours of 15 and 40 timed stops.

For each mission (eventstl.sim.scenarios, holonomic and Create 2 teams), each in a fresh
process as a user runs it:

- `eventstl check` cold (an empty automaton cache): whole-process wall time;
- `eventstl check --monolithic` cold, the paper's one product automaton, where it finishes
  within MONOLITHIC_BUDGET_S (else "> budget"), so the ratio comes from one run;
- `eventstl sim --fast`: wall time, peak RSS, outcome, and from its report the planner tick and
  the control step of all robots (median / p95), each as wall time and as the CPU time of the
  simulating thread: on a machine loaded by other jobs the wall time also counts the time the
  process waited for a core, the CPU time much less, so it still tells how fast the code is.

`EVENTSTL_SCALE_ROBOTS=2,4,8` narrows the team sizes. A full run writes docs/scale.png (log
scale) when matplotlib is there; a narrowed one leaves it alone.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import tempfile
import time
from dataclasses import asdict, dataclass
from pathlib import Path

from eventstl.sim.scenarios import team_mission_text, tour_mission_text

ROBOTS = (2, 4, 8, 16, 32)
TOUR_STOPS = (15, 40)
MONOLITHIC_BUDGET_S = 60.0
SIM_BUDGET_S = 600.0
FIGURE = Path("docs") / "scale.png"
"""Written under the current folder: run from the checkout's root to update the README's."""


@dataclass
class ScaleRow:
    mission: str
    robots: int
    items: int
    components: int
    check_cold_s: float
    monolithic_check_s: float | None  # None: over MONOLITHIC_BUDGET_S
    monolithic_states: int | None
    sim_wall_s: float
    sim_peak_rss_mb: float
    satisfied: bool
    planner_tick_median_ms: float
    planner_tick_p95_ms: float
    planner_tick_cpu_median_ms: float
    planner_tick_cpu_p95_ms: float
    control_step_median_ms: float
    control_step_p95_ms: float
    control_step_cpu_median_ms: float
    control_step_cpu_p95_ms: float


def _timed(command: list[str], env: dict[str, str], budget_s: float
           ) -> tuple[float, float, int, str] | None:
    """(wall s, peak RSS MB, exit code, stdout) of a command, None if over its budget.

    The command runs in its own process group, killed whole at the budget: `check` runs Spot
    in a forked child (cli/interruptible.py), which would otherwise go on hogging a core."""
    start = time.perf_counter()
    with tempfile.TemporaryFile() as out:
        process = subprocess.Popen(command, stdout=out, stderr=subprocess.DEVNULL, env=env,
                                   start_new_session=True)
        deadline = start + budget_s
        while True:
            pid, status, usage = os.wait4(process.pid, os.WNOHANG)
            if pid:
                break
            if time.perf_counter() > deadline:
                os.killpg(process.pid, signal.SIGKILL)
                os.wait4(process.pid, 0)
                return None
            time.sleep(0.02)
        process.returncode = os.waitstatus_to_exitcode(status)
        wall = time.perf_counter() - start
        out.seek(0)
        return wall, usage.ru_maxrss / 1024.0, process.returncode, out.read().decode()


def _measure(name: str, robots: int, text: str, work: Path) -> ScaleRow:
    path = work / f"{name}.yaml"
    path.write_text(text)
    eventstl = [sys.executable, "-m", "eventstl"]

    def fresh_cache() -> dict[str, str]:
        return {**os.environ, "EVENTSTL_CACHE_DIR": tempfile.mkdtemp(dir=work)}

    check = _timed([*eventstl, "check", str(path), "--json"], fresh_cache(), SIM_BUDGET_S)
    if check is None or check[2] != 0:
        raise RuntimeError(f"eventstl check {name} failed")
    report = json.loads(check[3])
    monolithic = _timed([*eventstl, "check", str(path), "--json", "--monolithic"],
                        fresh_cache(), MONOLITHIC_BUDGET_S)
    monolithic_states = None
    if monolithic is not None and monolithic[2] == 0:
        monolithic_states = json.loads(monolithic[3])["automaton"]["states"]
    out = work / f"{name}-run"
    sim = _timed([*eventstl, "sim", str(path), "--fast", "--out", str(out)], fresh_cache(),
                 SIM_BUDGET_S)
    if sim is None:
        raise RuntimeError(f"eventstl sim --fast {name} did not finish in {SIM_BUDGET_S} s")
    run = json.loads((out / "report.json").read_text())
    return ScaleRow(
        mission=name, robots=robots, items=report["items"],
        components=report["automaton"]["components"], check_cold_s=check[0],
        monolithic_check_s=None if monolithic_states is None else monolithic[0],
        monolithic_states=monolithic_states, sim_wall_s=sim[0], sim_peak_rss_mb=sim[1],
        satisfied=bool(run["satisfied"]),
        planner_tick_median_ms=run["planner_tick_us"]["median"] / 1e3,
        planner_tick_p95_ms=run["planner_tick_us"]["p95"] / 1e3,
        planner_tick_cpu_median_ms=run["planner_tick_cpu_us"]["median"] / 1e3,
        planner_tick_cpu_p95_ms=run["planner_tick_cpu_us"]["p95"] / 1e3,
        control_step_median_ms=run["control_step_us"]["median"] / 1e3,
        control_step_p95_ms=run["control_step_us"]["p95"] / 1e3,
        control_step_cpu_median_ms=run["control_step_cpu_us"]["median"] / 1e3,
        control_step_cpu_p95_ms=run["control_step_cpu_us"]["p95"] / 1e3,
    )


def _plot(rows: list[ScaleRow]) -> None:
    try:
        import matplotlib
        import matplotlib.ticker

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        return
    teams = [row for row in rows if row.mission.startswith("team") and "holonomic" in row.mission]
    if not teams:
        return
    robots = [row.robots for row in teams]
    figure, axes = plt.subplots(1, 2, figsize=(10, 4), constrained_layout=True)
    axes[0].plot(robots, [row.check_cold_s for row in teams], "o-", label="check, components")
    known = [(row.robots, row.monolithic_check_s) for row in teams if row.monolithic_check_s]
    if known:
        axes[0].plot(*zip(*known, strict=True), "s--", label="check, one product automaton")
    unfinished = [row.robots for row in teams if row.monolithic_check_s is None]
    if unfinished:
        axes[0].plot(unfinished, [MONOLITHIC_BUDGET_S] * len(unfinished), "x", color="C1",
                     markersize=9, label=f"one product automaton: not done in "
                     f"{MONOLITHIC_BUDGET_S:g} s")
    axes[0].axhline(MONOLITHIC_BUDGET_S, color="grey", linewidth=0.8, linestyle=":")
    axes[0].set(xscale="log", yscale="log", xlabel="robots", ylabel="cold check, s (whole process)",
                title="automaton preparation")
    axes[1].plot(robots, [row.planner_tick_p95_ms for row in teams], "o-",
                 label="planner tick p95")
    axes[1].plot(robots, [row.control_step_p95_ms for row in teams], "s-",
                 label="control step, all robots, p95")
    axes[1].plot(robots, [row.control_step_cpu_p95_ms for row in teams], "s:",
                 label="control step, all robots, p95 CPU time")
    axes[1].plot(robots, [row.sim_wall_s for row in teams], "^-", label="sim --fast wall, s")
    axes[1].set(xscale="log", yscale="log", xlabel="robots", ylabel="ms (wall: s)",
                title="run time per tick")
    for ax in axes:
        ax.set_xticks(robots, [str(count) for count in robots])
        ax.xaxis.set_minor_locator(matplotlib.ticker.NullLocator())
        ax.legend(fontsize=8)
        ax.grid(True, which="both", linewidth=0.3)
    FIGURE.parent.mkdir(parents=True, exist_ok=True)
    figure.savefig(FIGURE, dpi=110)
    plt.close(figure)


def run(json: bool = False) -> dict:
    selected = os.environ.get("EVENTSTL_SCALE_ROBOTS")
    teams = tuple(int(n) for n in selected.split(",")) if selected else ROBOTS
    missions = [(f"team-{n}-{model}", n, team_mission_text(n, model))
                for model in ("holonomic", "create2") for n in teams]
    if not selected:
        missions += [(f"tour-{k}", 1, tour_mission_text(k)) for k in TOUR_STOPS]
    rows = []
    with tempfile.TemporaryDirectory() as folder:
        for name, robots, text in missions:
            row = _measure(name, robots, text, Path(folder))
            rows.append(row)
            if not json:
                mono = ("> budget" if row.monolithic_check_s is None
                        else f"{row.monolithic_check_s:.2f} s ({row.monolithic_states} states)")
                print(f"{row.mission}: {row.items} items -> {row.components} automata; check "
                      f"cold {row.check_cold_s:.2f} s (one automaton: {mono}); sim --fast "
                      f"{row.sim_wall_s:.1f} s, {row.sim_peak_rss_mb:.0f} MB, "
                      f"{'satisfied' if row.satisfied else 'VIOLATED'}; planner tick "
                      f"{row.planner_tick_median_ms:.2f}/{row.planner_tick_p95_ms:.2f} ms wall, "
                      f"{row.planner_tick_cpu_median_ms:.2f}/{row.planner_tick_cpu_p95_ms:.2f} "
                      f"ms CPU; control step {row.control_step_median_ms:.2f}/"
                      f"{row.control_step_p95_ms:.2f} ms wall, "
                      f"{row.control_step_cpu_median_ms:.2f}/{row.control_step_cpu_p95_ms:.2f} "
                      "ms CPU (median/p95)", flush=True)
    if not selected:
        _plot(rows)
    return {"rows": [asdict(row) for row in rows], "figure": None if selected else str(FIGURE)}


if __name__ == "__main__":
    run()

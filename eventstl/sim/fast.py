"""`eventstl sim --fast`: the whole mission in one process, in virtual time.

It runs the very planner (`BaseStationCore`) and controllers (`RobotController`) that the base
station and the onboard agents run; only the clock (a step counter) and the transport (direct
calls) differ. Every payload goes to the same MCAP topics as a real run, so `verify` and
`plot` read both alike, with the same Foxglove channels beside them (`FoxgloveTee`). A world
profile other than `ideal` puts wheel dynamics, motion capture, network links and clock
offsets between them (`FastWorld`), and the true poses go to `/sim/{id}/truth` beside the
robots' estimates.
"""

from __future__ import annotations

import json
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import msgspec
import numpy as np

from eventstl.base_station.core import BaseStationCore, CompiledMission
from eventstl.base_station.foxglove_out import FoxgloveTee
from eventstl.base_station.recorder import (
    EVENTS_TOPIC,
    FEEDBACK_TOPIC,
    MISSION_TOPIC,
    PLAN_TOPIC,
    RunRecorder,
    read_run,
    robot_state_topic,
    truth_topic,
)
from eventstl.base_station.scene import SceneFeed
from eventstl.onboard.controller import (
    STATUS_IDLE,
    STATUS_OK,
    ControllerSettings,
    RobotController,
    team_points,
)
from eventstl.onboard.margins import template_settings
from eventstl.onboard.safety import Hold
from eventstl.sim.battery import FleetBattery
from eventstl.sim.fast_world import FastWorld
from eventstl.sim.plot import plot_run
from eventstl.sim.profiles import IDEAL, WorldProfile
from eventstl.sim.truth import judged_trace
from eventstl.spec.ast import ScheduledEvent
from eventstl.spec.monitor import evaluate
from eventstl.wire.messages import feedback_from_record, robot_state_payload, truth_payload


@dataclass(frozen=True)
class RunOutputs:
    """Where a run's files went and its report (the report.json contents)."""

    out_dir: Path
    mcap_path: Path
    report_path: Path
    figure_path: Path | None
    report: dict


def write_outputs(out_dir: Path, mcap_path: Path, extra: dict, plot: bool = True) -> RunOutputs:
    """Verify a recorded run, write report.json and trajectory.png; shared by both simulators.

    With true poses in the log the verdicts are on the truth, and the report says so and gives
    the estimation error (`truth`)."""
    run = read_run(mcap_path)
    judged = judged_trace(run)
    trace, verdicts = judged.trace, evaluate(run.mission, judged.trace)
    report = {
        **verdicts.to_dict(),
        **judged.to_dict(),
        "mission": run.mission.name,
        "log_truncated": run.truncated,
        "log_lost_s": [list(span) for span in run.lost_s],
        "feedback": [
            {key: value for key, value in msgspec.to_builtins(record).items() if key != "v"}
            for record in run.feedback
        ],
        **extra,
    }
    report_path = out_dir / "report.json"
    report_path.write_text(json.dumps(report, indent=2) + "\n")
    figure_path = out_dir / "trajectory.png"
    if not plot:
        return RunOutputs(out_dir, mcap_path, report_path, None, report)
    plot_run(run.mission, trace, figure_path, plans=run.plans, feedback=run.feedback,
             report=verdicts)
    return RunOutputs(out_dir, mcap_path, report_path, figure_path, report)


def run_fast(
    compiled: CompiledMission,
    out_dir: str | Path,
    schedule: tuple[ScheduledEvent, ...] | None = None,
    progress: Callable[[float, float], None] | None = None,
    world: WorldProfile = IDEAL,
    plot: bool = True,
    stop: threading.Event | None = None,
) -> RunOutputs:
    """Simulate the mission for its `sim.duration_s` at `sim.rate_hz` and write the outputs.

    `schedule` replaces the mission's scheduled events (an empty tuple: no events at all);
    `progress(t, duration)` is called every tick; `world` is the profile of the simulated world
    (see `FastWorld`); `plot=False` skips the figure (a sweep draws its own). Once `stop` is
    set (Ctrl-C) the run ends after the tick in progress, and the outputs and the report
    (`interrupted`) cover what ran.
    """
    mission = compiled.mission
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    mcap_path = out_dir / "run.mcap"
    schedule = tuple(sorted(mission.sim.events if schedule is None else schedule,
                            key=lambda event: event.t))
    dt = 1.0 / mission.sim.rate_hz
    steps = int(round(mission.sim.duration_s * mission.sim.rate_hz))
    t0_ns = time.time_ns()
    base = BaseStationCore(compiled, t0_ns)
    settings = ControllerSettings(templates=template_settings(world.pose_error_bounds),
                                  wheel_accel_m_s2=world.wheels.accel_limit_m_s2 or None)
    team = team_points(mission, compiled.abstraction)  # computed once per tick in an ideal world
    controllers = [RobotController(mission, compiled.abstraction, robot.name, settings=settings,
                                   team=team) for robot in mission.robots]
    sim = FastWorld(mission, base.poses.copy(), world)
    battery = FleetBattery(mission)
    step_times_us, step_cpu_us = [], []  # wall and this thread's CPU time: a loaded machine
    tick_times_us, tick_cpu_us = [], []  # inflates the first, the second much less
    relaxed_steps = 0
    relaxed_safety_steps = 0  # robot-steps whose QP gave way on a safety (HOLD) row
    next_event = 0
    interrupted = False
    # Control ticks that overrun (`timing`): a robot's loop is busy until the step busy_until
    # (-1: not busy), when its late command takes effect; last: (mode, command) it drives with.
    busy_until = [-1] * len(mission.robots)
    late_u = [np.zeros(model.input_size) for model in sim.models]
    last = [(STATUS_IDLE, np.zeros(model.input_size)) for model in sim.models]

    def log_time(t: float) -> int:
        return t0_ns + int(round(t * 1e9))

    with FoxgloveTee(SceneFeed(compiled), RunRecorder(mcap_path)) as recorder:
        recorder.write(MISSION_TOPIC, base.mission_payload(), t0_ns)
        for step in range(steps + 1):
            t = step * dt
            while next_event < len(schedule) and schedule[next_event].t <= t + 1e-9:
                sim.events.send(t, schedule[next_event].values)
                next_event += 1
            for values in sim.event_arrivals(t):
                for name, value in values:
                    base.set_event(name, value)
            estimates = sim.sense(t)
            charges = battery.fractions()
            for (name, (pose, sent_s)), charge in zip(sim.states_at_base(t).items(), charges,
                                                      strict=True):
                base.robot_state(name, *pose, sent_s, float(charge))
            started, cpu_started = time.perf_counter(), time.thread_time()
            tick = base.tick(t)
            tick_times_us.append((time.perf_counter() - started) * 1e6)
            tick_cpu_us.append((time.thread_time() - cpu_started) * 1e6)
            if tick.plan is not None:
                recorder.write(PLAN_TOPIC, tick.plan, log_time(t))
            if tick.events is not None:
                recorder.write(EVENTS_TOPIC, tick.events, log_time(t))
            for record in tick.feedback:
                recorder.write(FEEDBACK_TOPIC, record, log_time(t))
            sim.send_plan(t, tick.decision.active)
            holds = [sim.hold_reason(index, t) for index in range(len(controllers))]
            inputs = [(sim.robot_time(index, t), sim.view(index, t, estimates[index]),
                       sim.plan_at(index, t)) if hold is None and busy_until[index] < step
                      else None  # held, or still in a tick that overran
                      for index, hold in enumerate(holds)]
            # The controllers' own time, timed as one block: the logging comes after, and a
            # CPU-clock read (a system call) per robot would be counted 32 times over.
            started, cpu_started = time.perf_counter(), time.thread_time()
            results = [None if step_input is None else controller.step(*step_input)
                       for controller, step_input in zip(controllers, inputs, strict=True)]
            control_s = time.perf_counter() - started
            control_cpu_s = time.thread_time() - cpu_started
            commands = []
            for index, (robot, controller, hold, result) in enumerate(
                    zip(mission.robots, controllers, holds, results, strict=True)):
                pose = estimates[index]
                if hold is None and busy_until[index] >= step:
                    # Its loop is still in a tick that overran: the last command goes on until
                    # the late one takes effect; the next tick starts after that.
                    mode, feedback = last[index][0], ()
                    if step == busy_until[index]:
                        last[index], busy_until[index] = (mode, late_u[index]), -1
                    u = last[index][1]
                elif result is not None:
                    mode, feedback, u = result.status, result.feedback, result.u
                    relaxed_steps += result.status not in (STATUS_OK, STATUS_IDLE)
                    relaxed_safety_steps += (result.safety_slack
                                             > controller.settings.slack_tolerance)
                    overrun = sim.overrun_periods(dt)
                    if overrun:  # the command takes effect `overrun` periods late
                        busy_until[index], late_u[index] = step + overrun, u
                        u = last[index][1]
                    last[index] = (mode, u)
                else:
                    mode, feedback = Hold.NO_POSE.value, ()
                    u = np.zeros(sim.models[index].input_size)
                    last[index], busy_until[index] = (mode, u), -1
                for record in sim.hold_feedback(index, t, hold):
                    recorder.write(FEEDBACK_TOPIC, record, log_time(t))
                commands.append(u)
                records = [feedback_from_record(record) for record in feedback]
                recorder.write(robot_state_topic(robot.name),
                               robot_state_payload(t, *pose, mode, float(charges[index]),
                                                   records),
                               log_time(t))
                if not world.is_ideal:
                    recorder.write(truth_topic(robot.name),
                                   truth_payload(t, *sim.truth[index]), log_time(t))
                for record in records:
                    recorder.write(FEEDBACK_TOPIC, record, log_time(t))
            step_times_us.append(control_s * 1e6)
            step_cpu_us.append(control_cpu_s * 1e6)
            if step < steps:
                sim.advance(t, commands, dt)
                battery.drain(sim.models, commands, dt)
            if progress is not None:
                progress(t, mission.sim.duration_s)
            if stop is not None and stop.is_set() and step < steps:
                interrupted = True
                break
    extra = {
        "simulator": "fast",
        "interrupted": interrupted,
        "world": world.name,
        "seed": world.seed,
        "duration_s": mission.sim.duration_s,
        "rate_hz": mission.sim.rate_hz,
        "automaton": {"components": len(compiled.automaton.components),
                      "states": compiled.automaton.num_states,
                      "edges": compiled.automaton.num_edges},
        "relaxed_robot_steps": relaxed_steps,
        "relaxed_safety_robot_steps": relaxed_safety_steps,
        "control_step_us": _spread(step_times_us),
        "control_step_cpu_us": _spread(step_cpu_us),
        "planner_tick_us": _spread(tick_times_us),
        "planner_tick_cpu_us": _spread(tick_cpu_us),
        "events": [{"t": event.t, **dict(event.values)} for event in schedule],
    }
    return write_outputs(out_dir, mcap_path, extra, plot=plot)


def _spread(samples_us: list[float]) -> dict[str, float]:
    """Median and p95 of a list of durations (us): what the bench and the report print."""
    return {"median": float(np.median(samples_us)), "p95": float(np.percentile(samples_us, 95))}

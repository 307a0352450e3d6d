"""World profiles: each knob measurably changes the simulated robot, the same seed gives the
same run, and bad profile files are clear errors at their file:line:col."""

from __future__ import annotations

import dataclasses
import json
import math
import time
from pathlib import Path

import numpy as np
import pytest

from eventstl.base_station.core import compile_mission
from eventstl.base_station.recorder import read_run
from eventstl.cli import main
from eventstl.onboard.models import Create2Model
from eventstl.sim.disturbances import (
    DelayStage,
    Link,
    MocapStream,
    WheelPlant,
    delayed_schedule,
    simulated_agent_link,
)
from eventstl.sim.fast import run_fast
from eventstl.sim.profiles import (
    IDEAL,
    REALISTIC,
    ClockProfile,
    MocapProfile,
    NetworkProfile,
    TimingProfile,
    WheelProfile,
    WorldProfile,
    parse_profile_text,
    resolve_profile,
)
from eventstl.spec.ast import ScheduledEvent
from eventstl.spec.errors import MissionError
from eventstl.spec.mission import load_mission

EXAMPLES = Path(__file__).resolve().parent.parent / "examples"
DRIVE = np.array([0.4, 0.0])  # straight ahead at 0.4 m/s


def drive(profile: WorldProfile, seconds: float, u: np.ndarray = DRIVE, seed: int = 1
          ) -> np.ndarray:
    plant = WheelPlant(Create2Model(), profile, np.random.default_rng(seed))
    state = np.zeros(3)
    for k in range(int(round(seconds / 0.005))):
        state = plant.step(k * 0.005, state, u, 0.005)
    return state


def with_wheels(**knobs: float) -> WorldProfile:
    return dataclasses.replace(IDEAL, wheels=WheelProfile(**knobs))


def test_ideal_wheels_move_exactly_as_commanded() -> None:
    assert drive(IDEAL, 1.0)[0] == pytest.approx(0.4)


def test_motor_lag_and_acceleration_limit_delay_the_start() -> None:
    lagged = drive(with_wheels(motor_lag_s=0.2), 0.2)[0]
    assert lagged < 0.5 * 0.08  # under half of the 0.08 m an instant start covers in 0.2 s
    limited = drive(with_wheels(accel_limit_m_s2=1.0), 0.4)[0]
    assert limited == pytest.approx(0.5 * 1.0 * 0.4**2, abs=2e-3)  # ramping all the way


def test_slip_and_speed_scale_shorten_the_path() -> None:
    assert drive(with_wheels(slip_fraction=0.1), 1.0)[0] == pytest.approx(0.36)
    scaled = dataclasses.replace(IDEAL, create=dataclasses.replace(IDEAL.create,
                                                                   speed_scale=0.7))
    assert drive(scaled, 1.0)[0] == pytest.approx(0.28)


def test_turn_overcount_turns_less_than_the_wheels_say() -> None:
    over = dataclasses.replace(IDEAL, create=dataclasses.replace(IDEAL.create,
                                                                 turn_overcount=420 / 360))
    turned = drive(over, 1.0, u=np.array([0.0, 1.0]))[2]
    assert turned == pytest.approx(360 / 420)


def test_speed_noise_is_seeded() -> None:
    noisy = with_wheels(speed_noise_mm_s=20.0)
    first, again, other = drive(noisy, 2.0, seed=4), drive(noisy, 2.0, seed=4), drive(noisy, 2.0,
                                                                                  seed=5)
    assert np.array_equal(first, again)
    assert not np.allclose(first, other)
    assert abs(first[1]) > 1e-4  # noise between the wheels bends the path


def test_mocap_latency_delivers_each_frame_late() -> None:
    stream = MocapStream(MocapProfile(rate_hz=100.0, latency_s=0.05), np.random.default_rng(0))
    stream.capture(0.0, np.array([1.0, 2.0, 0.0]))
    assert stream.deliver(0.04) is None
    frame = stream.deliver(0.05)
    assert frame is not None and frame.t_s == 0.0 and frame.pose[0] == 1.0


def test_mocap_dropouts_lose_frames_in_bursts() -> None:
    profile = MocapProfile(rate_hz=100.0, dropout_probability=0.05, dropout_burst_frames=10.0)
    stream = MocapStream(profile, np.random.default_rng(2))
    delivered = []
    for k in range(20_000):
        stream.capture(k * 0.01, np.zeros(3))
        frame = stream.deliver(k * 0.01)
        delivered.append(frame is not None and frame.t_s == pytest.approx(k * 0.01))
    lost = 1.0 - np.mean(delivered)
    # Each frame outside a burst starts one of 10 frames with p = 0.05: 0.5 / 1.5 of frames lost.
    assert 0.25 < lost < 0.42
    gaps = np.diff(np.flatnonzero(delivered))
    assert gaps.max() > 20  # bursts, not single frames


def test_network_latency_jitter_and_loss() -> None:
    link: Link[int] = Link(NetworkProfile(latency_s=0.1, jitter_s=0.05, loss=0.2),
                           np.random.default_rng(7))
    for k in range(1000):
        link.send(k * 0.01, k)
    assert list(link.arrivals(0.099)) == []
    arrived = list(link.arrivals(100.0))
    assert 0.75 < len(arrived) / 1000 < 0.85


def run(tmp_path: Path, world: WorldProfile, name: str) -> tuple[dict, np.ndarray]:
    compiled = compile_mission(load_mission(EXAMPLES / "paper_physical.yaml"))
    outputs = run_fast(compiled, tmp_path / name, world=world, plot=False)
    return outputs.report, read_run(outputs.mcap_path).trace(truth=True).states


def test_the_same_seed_gives_the_same_run_and_another_seed_another(tmp_path) -> None:
    report, first = run(tmp_path, REALISTIC.with_seed(3), "a")
    _, again = run(tmp_path, REALISTIC.with_seed(3), "b")
    _, other = run(tmp_path, REALISTIC.with_seed(4), "c")
    assert np.array_equal(first, again)
    assert not np.array_equal(first, other)
    assert report["judged_on"] == "truth" and report["world"] == "realistic"
    assert 0.0 < report["estimation_error"]["position_median_m"] < 0.02


def test_control_ticks_that_overrun_apply_their_commands_late(tmp_path) -> None:
    """A fifth of the ticks overrun by 1 s (a loaded robot computer): each robot drives on
    with its last command meanwhile, so r2 reaches psi2 later than in the ideal world; the
    overruns are drawn from the seed."""
    def reached_psi2_s(states: np.ndarray) -> float:
        inside = np.hypot(states[:, 3] - 2.0, states[:, 4] - 1.0) < 0.5
        return 0.1 * int(np.argmax(inside))

    compiled = compile_mission(load_mission(EXAMPLES / "paper_physical.yaml"))
    ideal = run_fast(compiled, tmp_path / "ideal", world=IDEAL, plot=False)
    on_time_s = reached_psi2_s(read_run(ideal.mcap_path).trace().states)
    loaded = dataclasses.replace(IDEAL, name="loaded", timing=TimingProfile(
        overrun_probability=0.2, overrun_s=1.0))
    _, late = run(tmp_path, loaded, "late")
    _, again = run(tmp_path, loaded, "again")
    assert reached_psi2_s(late) > on_time_s + 0.5
    assert np.array_equal(late, again)
    assert parse_profile_text("timing: {overrun_probability: 0.1, overrun_s: 0.25}\n"
                              ).timing == TimingProfile(0.1, 0.25)


def test_a_long_mocap_outage_holds_the_robot_with_feedback(tmp_path) -> None:
    blind = dataclasses.replace(IDEAL, name="blind", mocap=MocapProfile(
        rate_hz=50.0, dropout_probability=0.5, dropout_burst_frames=100.0))
    report, truth = run(tmp_path, blind, "blind")
    records = report["feedback"]
    stops = [record for record in records if record["kind"] == "no_pose"]
    backs = [record["t"] for record in records if record["kind"] == "pose_back"]
    assert stops and backs
    # The robot that reported the stop stands still until its poses are back.
    start_s = stops[0]["t"]
    end_s = min(t for t in backs if t > start_s)
    robot = 0 if stops[0]["message"].startswith("r1 ") else 1
    held = truth[int(round(start_s * 10)) + 1:int(round(end_s * 10)), 3 * robot:3 * robot + 3]
    assert len(held) > 0 and np.ptp(held, axis=0).max() < 1e-9


def test_profile_files_start_from_a_base_and_override_knobs() -> None:
    profile = parse_profile_text("base: realistic\nseed: 9\nmocap: {latency_s: 0.05}\n",
                                 "lab.yaml")
    assert profile.name == "lab" and profile.seed == 9
    assert profile.mocap.latency_s == 0.05
    assert profile.mocap.rate_hz == REALISTIC.mocap.rate_hz
    assert profile.wheels == REALISTIC.wheels


@pytest.mark.parametrize(("text", "where", "says"), [
    ("wheels: {lag: 0.1}\n", "lab.yaml:1:10", "unknown key 'lag' in wheels"),
    ("mocap:\n  latency_s: -1\n", "lab.yaml:2:14", "mocap.latency_s must be in [0, 2]"),
    ("network: {loss: lots}\n", "lab.yaml:1:17", "network.loss must be a number"),
    ("base: moon\n", "lab.yaml:1:7", "base must be one of ideal, realistic, harsh"),
    ("seed: -3\n", "lab.yaml:1:7", "seed must be an integer"),
    ("mocap: [1, 2\n", "lab.yaml:", "invalid YAML"),
])
def test_bad_profiles_are_errors_at_their_place(text, where, says) -> None:
    with pytest.raises(MissionError) as caught:
        parse_profile_text(text, "lab.yaml")
    assert str(caught.value).startswith(where) and says in str(caught.value)


def test_sim_refuses_a_bad_world_with_exit_2(tmp_path, capsys) -> None:
    bad = tmp_path / "lab.yaml"
    bad.write_text("clocks:\n  offset_s: 99\n")
    mission = str(EXAMPLES / "paper_physical.yaml")
    assert main(["sim", mission, "--fast", "--out", str(tmp_path), "--world", str(bad)]) == 2
    assert f"{bad}:2:13: error: clocks.offset_s must be in [0, 5]" in capsys.readouterr().err
    assert main(["sim", mission, "--fast", "--out", str(tmp_path), "--world", "moon"]) == 2
    with pytest.raises(MissionError):
        resolve_profile("moon")


def test_sim_fast_with_a_world_writes_truth_and_judges_it(tmp_path) -> None:
    out = tmp_path / "out"
    code = main(["sim", str(EXAMPLES / "paper_physical.yaml"), "--fast", "--out", str(out),
                 "--world", "realistic", "--seed", "2"])
    report = json.loads((out / "report.json").read_text())
    assert (code == 0) == report["satisfied"]
    assert report["judged_on"] == "truth" and report["seed"] == 2


# --- the full stack's network stage -------------------------------------------------------

def test_a_delay_stage_delivers_after_the_latency_loses_its_share_and_repeats_by_seed():
    network = NetworkProfile(latency_s=0.05, jitter_s=0.02, loss=0.3)

    def run(seed: int) -> list[tuple[int, float]]:
        stage = DelayStage(network, np.random.default_rng(seed))
        arrived: list[tuple[int, float]] = []
        sent = {}
        deliver = stage.delayed(lambda k: arrived.append((k, time.monotonic() - sent[k])))
        for k in range(200):
            sent[k] = time.monotonic()
            deliver(k)
        deadline = time.monotonic() + 10.0
        while time.monotonic() < deadline and len(arrived) < 120:
            time.sleep(0.05)
        time.sleep(0.2)
        stage.close()
        return arrived

    first = run(5)
    assert 100 <= len(first) <= 180, "about 30 % lost"
    assert min(delay for _, delay in first) >= 0.05
    assert {k for k, _ in first} == {k for k, _ in run(5)}, "the same seed loses the same"
    ideal = DelayStage(NetworkProfile(), np.random.default_rng(0))
    assert ideal.delayed(print) is print, "an ideal network is no stage at all"


def test_scheduled_events_reach_the_base_late_or_never_as_the_network_says():
    schedule = tuple(ScheduledEvent(float(t), (("alarm", t % 2 == 0),)) for t in range(100))
    network = NetworkProfile(latency_s=0.1, jitter_s=0.05, loss=0.2)
    arrived = delayed_schedule(schedule, network, np.random.default_rng(1))
    assert 65 <= len(arrived) <= 95
    # Each event was scheduled at a whole second and is at most 0.15 s late.
    delays = [event.t - math.floor(event.t) for event in arrived]
    assert all(0.1 - 1e-9 <= delay <= 0.15 + 1e-9 for delay in delays)
    assert all(event.values == (("alarm", math.floor(event.t) % 2 == 0),) for event in arrived)
    assert arrived == delayed_schedule(schedule, network, np.random.default_rng(1))
    assert delayed_schedule(schedule, NetworkProfile(), np.random.default_rng(1)) == schedule


def test_an_agent_link_draws_its_clock_offset_within_the_profile_and_by_seed():
    world = dataclasses.replace(REALISTIC, clocks=ClockProfile(offset_s=0.05))
    offsets = [simulated_agent_link(world, name)[1] for name in ("r1", "r2", "r3", "r4")]
    assert all(abs(offset) <= 0.05 for offset in offsets)
    assert len(set(offsets)) == 4, "each robot its own draw"
    assert offsets[0] == simulated_agent_link(world, "r1")[1]
    assert simulated_agent_link(IDEAL, "r1")[1] == 0.0


def test_a_bad_wheel_acceleration_or_simulated_world_is_bad_input(capsys, tmp_path):
    assert main(["robot", "r1", "--wheel-accel", "0"]) == 2
    assert "--wheel-accel must be in (0, 100] m/s^2" in capsys.readouterr().err
    assert main(["robot", "r1", "--wheel-lag", "nan"]) == 2
    assert "--wheel-lag must be in [0, 5] s" in capsys.readouterr().err
    bad = tmp_path / "bad.yaml"
    bad.write_text("network: {latency_s: -1}\n")
    assert main(["robot", "r1", "--sim-world", str(bad)]) == 2
    assert f"{bad}:1:" in capsys.readouterr().err

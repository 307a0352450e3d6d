"""`eventstl sim` without `--fast`: the full stack as separate processes, and the deploy files.

The end-to-end tests (marked e2e) run the real commands as the user does: `python -m eventstl
sim` starts the base station, the world and one onboard agent per robot, over Zenoh on a free
port, with simulated Create 2s on ptys. The paper's physical demo runs once (40 s of mission
time, on the secure lab network) and is shared by several assertions, the secure ones too.
The other tests check the launcher's process handling (refusals, a child that fails, orphans)
and that the deploy configs work with the actual commands.
"""

from __future__ import annotations

import json
import math
import os
import re
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
import zenoh
from conftest import free_tcp_port

from eventstl.base_station.core import compile_mission
from eventstl.base_station.recorder import read_run
from eventstl.cli import fleet
from eventstl.drivers.fake_create import FakeCreate2
from eventstl.sim import stack as stack_module
from eventstl.sim.fast import run_fast
from eventstl.sim.stack import (
    Stack,
    StackFailed,
    StackRun,
    check_stack_mission,
    connect_endpoint,
    run_stack,
)
from eventstl.spec.ast import ScheduledEvent
from eventstl.spec.errors import MissionError
from eventstl.spec.mission import load_mission, parse_mission_text
from eventstl.wire.keys import FleetKeys
from eventstl.wire.messages import PlanPayload, decode
from eventstl.wire.session import ZenohUnavailable, open_session, session_config

ROOT = Path(__file__).resolve().parent.parent
EXAMPLES = ROOT / "examples"
DEPLOY = ROOT / "deploy"
PHYSICAL = EXAMPLES / "paper_physical.yaml"
RUN_TIMEOUT_S = 240

ROBUSTNESS_TOLERANCE_M = 0.1
"""How far a full-stack item robustness may be from `--fast`'s, in m (all items here are
distances). The full stack controls at 20 Hz on the wall clock; the base station plans at
10 Hz from robot states that are up to one control period plus transport old, so a reach
CBF is released up to ~0.2 s later or earlier than in virtual time, and a Create 2 moves at
most 0.5 m/s: 0.1 m. Measured over six runs of the physical demo: at most 0.047 m (psi1),
0.025 m (psi2), 0.001 m (psi3), 0 (psi4)."""

CLI_EVENT_MISSION = """\
name: cli-event
events: [go]
robots:
  r1: {model: create2, start: [0.0, 0.0, 0.0]}
spec: |
  answer: G(go -> F[0,8] dist(r1, [1, 0]) < 0.3)
sim: {duration: 10, rate_hz: 10}
"""


def _eventstl(*argv: str, **options) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "eventstl", *argv], capture_output=True,
                          text=True, timeout=RUN_TIMEOUT_S, **options)


# --- refusals, without starting anything ----------------------------------------------------


def test_a_mission_with_holonomic_robots_is_refused_pointing_to_fast(tmp_path):
    mission = load_mission(EXAMPLES / "paper_multi.yaml")
    with pytest.raises(MissionError, match=r"r1 \(holonomic\).*eventstl sim --fast"):
        run_stack(EXAMPLES / "paper_multi.yaml", mission, tmp_path / "out", None,
                  listen=f"tcp/127.0.0.1:{free_tcp_port()}")
    assert not (tmp_path / "out").exists()


def test_speed_other_than_real_time_is_refused_pointing_to_fast():
    mission = load_mission(PHYSICAL)
    check_stack_mission(mission, 1.0)
    with pytest.raises(MissionError, match=r"--speed 2: .*real time only.*--fast"):
        check_stack_mission(mission, 2.0)


def test_the_cli_refuses_speed_for_the_full_stack_with_exit_2(tmp_path):
    result = _eventstl("sim", str(PHYSICAL), "--speed", "3", "--out", str(tmp_path / "out"),
                       "--listen", f"tcp/127.0.0.1:{free_tcp_port()}")
    assert result.returncode == 2
    assert "error: --speed 3" in result.stderr and "Traceback" not in result.stderr


def test_local_clients_reach_a_wildcard_listener_on_loopback():
    assert connect_endpoint("tcp/0.0.0.0:7447") == "tcp/127.0.0.1:7447"
    assert connect_endpoint("tcp/[::]:9000") == "tcp/[::1]:9000"
    assert connect_endpoint("tcp/192.168.50.1:7447") == "tcp/192.168.50.1:7447"


# --- the launcher's process handling ----------------------------------------------------------


def test_a_child_that_exits_is_named_with_the_end_of_its_log(tmp_path, wait_until):
    stack = Stack(tmp_path)
    child = stack.start("robot-r9", "robot", [
        "-c", "import sys; print('opening the port'); print('no such port /dev/x'); sys.exit(1)"])
    assert wait_until(lambda: child.process.poll() is not None, timeout_s=30)
    with pytest.raises(StackFailed) as failure:
        stack.check()
    assert failure.value.code != 0
    message = str(failure.value)
    assert message.startswith("eventstl sim: robot-r9 exited with code 1")
    assert "  | opening the port\n  | no such port /dev/x" in message
    assert str(tmp_path / "robot-r9.log") in message
    stack.stop_all(mission_done=False)


def test_a_child_that_refuses_its_input_makes_sim_exit_2(tmp_path, wait_until):
    stack = Stack(tmp_path)
    child = stack.start("base", "base", [
        "-c", "import sys; sys.stderr.write('mission.yaml:3:5: error: bad\\n'); sys.exit(2)"])
    assert wait_until(lambda: child.process.poll() is not None, timeout_s=30)
    with pytest.raises(MissionError, match=r"(?s)base exited with code 2.*mission.yaml:3:5: error"):
        stack.check()
    stack.stop_all(mission_done=False)


def test_stop_order_and_sigkill_for_a_child_ignoring_sigterm(tmp_path, monkeypatch):
    monkeypatch.setattr(stack_module, "STOP_TIMEOUT_S", 1.0)
    order_file = tmp_path / "order"
    on_term = ("import signal, sys, time\n"
               "def bye(*_):\n"
               "    open(sys.argv[1], 'a').write(sys.argv[2] + '\\n'); sys.exit(0)\n"
               "signal.signal(signal.SIGTERM, bye)\n"
               "print('ready', flush=True)\n"
               "time.sleep(60)\n")
    stubborn = ("import signal, time\nsignal.signal(signal.SIGTERM, signal.SIG_IGN)\n"
                "print('ready', flush=True)\ntime.sleep(60)\n")
    stack = Stack(tmp_path)
    for name, role in (("base", "base"), ("world", "world"), ("robot-r1", "robot")):
        stack.start(name, role, ["-c", on_term, str(order_file), name])
    stack.start("robot-r2", "robot", ["-c", stubborn])
    deadline = time.monotonic() + 30
    while not all("ready" in child.log_path.read_text() for child in stack.children):
        assert time.monotonic() < deadline
        time.sleep(0.05)
    codes = stack.stop_all(mission_done=False)
    assert order_file.read_text().split() == ["robot-r1", "world", "base"]
    assert codes == {"robot-r1": 0, "robot-r2": -signal.SIGKILL, "world": 0, "base": 0}


def test_after_a_complete_run_the_base_stops_first_and_the_world_last(tmp_path):
    order_file = tmp_path / "order"
    on_term = ("import signal, sys, time\n"
               "def bye(*_):\n"
               "    open(sys.argv[1], 'a').write(sys.argv[2] + '\\n'); sys.exit(0)\n"
               "signal.signal(signal.SIGTERM, bye)\n"
               "print('ready', flush=True)\n"
               "time.sleep(60)\n")
    stack = Stack(tmp_path)
    for name, role in (("base", "base"), ("world", "world"), ("robot-r1", "robot")):
        stack.start(name, role, ["-c", on_term, str(order_file), name])
    deadline = time.monotonic() + 30
    while not all("ready" in child.log_path.read_text() for child in stack.children):
        assert time.monotonic() < deadline
        time.sleep(0.05)
    stack.stop_all(mission_done=True)
    assert order_file.read_text().split() == ["base", "robot-r1", "world"]


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    return True


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="the guard is Linux's")
def test_children_do_not_outlive_a_killed_launcher(tmp_path, wait_until):
    launcher = subprocess.Popen(
        [sys.executable, "-c",
         "import sys, time\n"
         "from pathlib import Path\n"
         "from eventstl.sim.stack import Stack\n"
         "child = Stack(Path(sys.argv[1])).start('world', 'world', "
         "['-c', 'import time; time.sleep(120)'])\n"
         "print(child.process.pid, flush=True)\n"
         "time.sleep(120)\n",
         str(tmp_path)],
        stdout=subprocess.PIPE, text=True)
    child_pid = int(launcher.stdout.readline())
    assert wait_until(lambda: _alive(child_pid), timeout_s=10)
    launcher.kill()  # SIGKILL: no finally block runs in the launcher
    launcher.wait()
    launcher.stdout.close()
    assert wait_until(lambda: not _alive(child_pid), timeout_s=15)


def test_a_run_refuses_an_endpoint_where_a_router_already_answers(tmp_path, zenoh_router):
    mission = load_mission(PHYSICAL)
    with pytest.raises(MissionError, match="a Zenoh router already answers at .*--listen"):
        run_stack(PHYSICAL, mission, tmp_path / "out", (), listen=zenoh_router.endpoint)
    assert not (tmp_path / "out" / "logs" / "base.log").exists()


def test_a_base_that_cannot_listen_fails_the_run_with_its_log(tmp_path):
    mission = load_mission(PHYSICAL)
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as squatter:
        squatter.bind(("127.0.0.1", 0))
        squatter.listen()
        endpoint = f"tcp/127.0.0.1:{squatter.getsockname()[1]}"
        with pytest.raises(StackFailed) as failure:
            run_stack(PHYSICAL, mission, tmp_path / "out", (), listen=endpoint)
    message = str(failure.value)
    assert "base exited with code 1" in message
    assert f"cannot listen on {endpoint}" in message
    assert (tmp_path / "out" / "logs" / "base.log").exists()
    assert not (tmp_path / "out" / "report.json").exists()


def test_scheduled_events_are_put_like_the_cli_puts_them_at_their_mission_times(
        tmp_path, zenoh_router, zenoh_client, wait_until):
    """Changes due at t = 0 go out before the mission starts (the base holds them); later
    ones at their mission time. The puts are what `eventstl event set|clear` puts."""
    received: list[tuple[int, str, dict]] = []
    zenoh_router.session.declare_subscriber(
        FleetKeys().any_event,
        lambda sample: received.append((time.time_ns(), str(sample.key_expr),
                                        json.loads(sample.payload.to_bytes()))))
    mission = parse_mission_text(CLI_EVENT_MISSION.replace("duration: 10", "duration: 0.2"))
    run = StackRun("cli-event.yaml", mission, tmp_path / "run.mcap",
                            tmp_path / "ports.json", zenoh_router.endpoint, FleetKeys(),
                            Stack(tmp_path), time.monotonic() + 30)
    schedule = (ScheduledEvent(0.0, (("go", True),)), ScheduledEvent(0.3, (("go", False),)))
    t0_ns = time.time_ns() + 1_000_000_000
    seen: list[float] = []
    run.follow_mission(zenoh_client(), t0_ns, schedule, seen.append)
    assert wait_until(lambda: len(received) == 2, timeout_s=5)
    (on_ns, on_key, on), (off_ns, off_key, off) = received
    assert on_key == off_key == "eventstl/default/event/go"
    assert (on, off) == ({"v": 1, "value": True}, {"v": 1, "value": False})
    assert on_ns < t0_ns <= t0_ns + 300_000_000 <= off_ns
    assert seen[0] < 0.0 and seen[-1] >= 0.7


# --- the deploy folder ------------------------------------------------------------------------


def test_deploy_zenoh_configs_have_the_documented_settings():
    base = session_config(config_file=DEPLOY / "zenoh-base.json5")
    robot = session_config(config_file=DEPLOY / "zenoh-robot.json5")
    assert json.loads(base.get_json("mode")) == "router"
    assert json.loads(base.get_json("listen/endpoints")) == ["tcp/0.0.0.0:7447"]
    assert json.loads(robot.get_json("mode")) == "client"
    assert json.loads(robot.get_json("connect/endpoints")) == ["tcp/192.168.50.1:7447"]
    for config in (base, robot):
        assert json.loads(config.get_json("scouting/multicast/enabled")) is False
        assert json.loads(config.get_json("transport/link/tx/lease")) == fleet.LEASE_MS


def _retargeted(source: Path, old: str, new: str, target: Path) -> Path:
    text = source.read_text()
    assert old in text
    target.write_text(text.replace(old, new))
    return target


def test_base_and_robot_commands_run_with_the_deploy_configs(tmp_path):
    """The configs as shipped, only the address changed to a free port: the robot reaches the
    base through them, fetches the mission, joins and ends cleanly on SIGTERM."""
    port = free_tcp_port()
    base_config = _retargeted(DEPLOY / "zenoh-base.json5", "tcp/0.0.0.0:7447",
                              f"tcp/127.0.0.1:{port}", tmp_path / "base.json5")
    robot_config = _retargeted(DEPLOY / "zenoh-robot.json5", "tcp/192.168.50.1:7447",
                               f"tcp/127.0.0.1:{port}", tmp_path / "robot.json5")
    base = subprocess.Popen(
        [sys.executable, "-m", "eventstl", "base", str(PHYSICAL), "--config", str(base_config)],
        stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    try:
        with FakeCreate2((0.0, 0.0, 0.0)) as fake:
            robot = subprocess.Popen(
                [sys.executable, "-m", "eventstl", "robot", "r1", "--config", str(robot_config),
                 "--port", fake.port_path, "--state-dir", str(tmp_path / "state")],
                stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
            give_up = threading.Timer(RUN_TIMEOUT_S, robot.kill)  # a robot that never joins
            give_up.start()
            try:
                controlling = next((line for line in robot.stderr
                                    if "of mission 'paper-physical'" in line), None)
            finally:
                give_up.cancel()
                robot.send_signal(signal.SIGTERM)
                _, robot_log = robot.communicate(timeout=60)
    finally:
        base.send_signal(signal.SIGTERM)
        _, base_log = base.communicate(timeout=60)
    assert controlling is not None and "controlling at 20 Hz" in controlling, robot_log
    assert robot.returncode == 0, robot_log
    assert base.returncode == 0, base_log
    assert "robot r1 joined" in base_log


def test_udev_rule_names_the_create2_cable():
    rules = [line for line in (DEPLOY / "99-create2.rules").read_text().splitlines()
             if line and not line.startswith("#")]
    ftdi = [line for line in rules if 'ATTRS{idVendor}=="0403"' in line]
    assert {re.search(r'ATTRS\{idProduct\}=="(\w+)"', line)[1] for line in ftdi} == {
        "6015", "6001"}
    assert all('SYMLINK+="create2"' in line for line in ftdi)
    assert any('ATTR{latency_timer}="1"' in line for line in rules)


def test_systemd_units_run_the_commands_with_their_real_flags():
    """Every command the units (and the --open drop-ins) run exists, and every --flag they
    pass is in its --help; the robot's unit stops the wheels after its processes are gone
    (ExecStopPost=)."""
    units = [("base", DEPLOY / "eventstl-base.service"),
             ("robot", DEPLOY / "eventstl-robot@.service"),
             ("base", DEPLOY / "open-network-base.conf"),
             ("robot", DEPLOY / "open-network-robot.conf")]
    help_texts: dict[str, str] = {}  # one `--help` per command (each is a process to start)
    for command, unit in units:
        text = unit.read_text().replace("\\\n", " ")
        exec_lines = [line for line in text.splitlines()
                      if line.startswith(("ExecStart=", "ExecStopPost="))
                      and line not in ("ExecStart=", "ExecStopPost=")]
        assert f"/opt/eventstl/venv/bin/eventstl {command} " in exec_lines[0]
        for exec_line in exec_lines:
            run = re.search(r"/opt/eventstl/venv/bin/eventstl ([a-z-]+) ", exec_line)[1]
            if run not in help_texts:
                help_texts[run] = _eventstl(run, "--help").stdout
            help_text = help_texts[run]
            for flag in re.findall(r"(--[a-z-]+)", exec_line):
                assert f"{flag} " in help_text, (unit.name, flag)
    assert "robot-stop" in help_texts


def test_fleet_file_entries_become_robot_settings(tmp_path):
    made = subprocess.run([sys.executable, str(DEPLOY / "fleet_env.py"),
                           str(DEPLOY / "fleet.example.yaml"), "r2"],
                          capture_output=True, text=True)
    assert made.returncode == 0, made.stderr
    settings = dict(line.split("=", 1) for line in made.stdout.splitlines()
                    if not line.startswith("#"))
    assert settings == {"EVENTSTL_FLEET": "default", "EVENTSTL_CONNECT": "tls/192.168.50.1:7447",
                        "EVENTSTL_PORT": "/dev/create2", "EVENTSTL_POSE": "mocap",
                        "EVENTSTL_WHEEL_CALIBRATION": "1 1 0.235", "EVENTSTL_BRC": "none",
                        "EVENTSTL_WHEEL_ACCEL_ARGS": ""}
    (tmp_path / "calibrated.yaml").write_text(
        "base: {endpoint: tls/192.168.50.1:7447}\n"
        "robots:\n  r1:\n    calibration: {right_scale: 1.02, left_scale: 0.97, "
        "wheelbase_m: 0.251}\n    brc: rts\n    wheel_accel_m_s2: 0.8\n")
    calibrated = subprocess.run([sys.executable, str(DEPLOY / "fleet_env.py"),
                                 str(tmp_path / "calibrated.yaml"), "r1"],
                                capture_output=True, text=True)
    assert "EVENTSTL_WHEEL_CALIBRATION=1.02 0.97 0.251\n" in calibrated.stdout
    assert "EVENTSTL_BRC=rts\n" in calibrated.stdout
    assert "EVENTSTL_WHEEL_ACCEL_ARGS=--wheel-accel 0.8\n" in calibrated.stdout
    (tmp_path / "fleet.yaml").write_text("robots:\n  r1: {pose: gps}\n  r2: {brc: cts}\n"
                                         "  r3: {wheel_accel_m_s2: fast}\n")
    for robot, complaint in (("r7", "no robot 'r7' (robots: r1, r2, r3)"),
                             ("r1", "pose must be one of odometry, mocap, got 'gps'"),
                             ("r2", "brc must be one of none, rts, dtr, got 'cts'"),
                             ("r3", "wheel_accel_m_s2 must be a positive number")):
        refused = subprocess.run([sys.executable, str(DEPLOY / "fleet_env.py"),
                                  str(tmp_path / "fleet.yaml"), robot],
                                 capture_output=True, text=True)
        assert refused.returncode == 2 and complaint in refused.stderr
        assert refused.stdout == ""


def test_every_setting_the_robot_unit_uses_comes_from_the_fleet_file():
    """A variable the unit reads that the env file lacks would expand to nothing (an argument
    the agent refuses, or a silent default)."""
    made = subprocess.run([sys.executable, str(DEPLOY / "fleet_env.py"),
                           str(DEPLOY / "fleet.example.yaml"), "r1"],
                          capture_output=True, text=True, check=True)
    written = {line.split("=", 1)[0] for line in made.stdout.splitlines()
               if not line.startswith("#")}
    for unit in ("eventstl-robot@.service", "open-network-robot.conf"):
        used = set(re.findall(r"\$\{?(EVENTSTL_[A-Z_]+)", (DEPLOY / unit).read_text()))
        assert used and used <= written, (unit, used - written)


def test_install_sh_is_valid_bash_and_refuses_32_bit_arm():
    assert subprocess.run(["bash", "-n", str(DEPLOY / "install.sh")]).returncode == 0
    text = (DEPLOY / "install.sh").read_text()
    assert re.search(r"armv7l.*\)\s*\n\s*die .*32-bit", text)


# --- end to end ---------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def physical_runs(tmp_path_factory):
    """The paper's physical demo (alarm at 17 s) on the full stack and with --fast.

    The full stack runs once, on the secure lab network (TLS, certificates, access control):
    the plain checks below hold on it as they would on plain TCP, and a second 40 s run of
    four processes only for plain TCP cost ~20 s of CPU. Plain TCP full-stack runs are the
    event and interrupt tests below and tests/test_cli_interrupt.py."""
    out = tmp_path_factory.mktemp("physical")
    full = _eventstl("sim", str(PHYSICAL), "--secure", str(out / "pki"), "--out", str(out / "full"),
                     "--listen", f"tls/127.0.0.1:{free_tcp_port()}")
    # The fast run's verdicts only (the `sim --fast` command is tested in test_sim_fast.py).
    fast = run_fast(compile_mission(load_mission(PHYSICAL)), out / "fast", plot=False)
    return {"full": full, "out": out, "fast_report": fast.report,
            "full_report": json.loads((out / "full" / "report.json").read_text())}


PHYSICAL_RUNS = pytest.mark.xdist_group("physical-demo")
"""The tests of `physical_runs` share one xdist worker (`--dist loadgroup`), so the demo runs
once, not once per worker that gets one of them."""


@pytest.mark.e2e
@PHYSICAL_RUNS
def test_full_stack_satisfies_the_physical_demo(physical_runs):
    assert physical_runs["full"].returncode == 0, physical_runs["full"].stderr
    report = physical_runs["full_report"]
    assert report["simulator"] == "stack"
    assert report["satisfied"], report["items"]
    for name, item in report["items"].items():
        assert item["satisfied"] and item["robustness"] > 0.0, (name, item)
    assert report["items"]["psi3"]["vacuous"] is False  # the alarm did happen
    assert report["events"] == [{"t": 17.0, "alarm": True}]
    assert set(report["exit_codes"].values()) == {0}
    assert sorted(report["exit_codes"]) == ["base", "robot-r1", "robot-r2", "world"]
    assert report["robots_ready_t_s"] < report["duration_s"]


@pytest.mark.e2e
@PHYSICAL_RUNS
def test_the_physical_demo_is_satisfied_on_the_secure_simulated_stack(physical_runs):
    out = physical_runs["out"]
    assert physical_runs["full"].returncode == 0, physical_runs["full"].stderr
    report = physical_runs["full_report"]
    assert report["satisfied"] and report["secure"]
    assert {path.stem for path in (out / "pki").glob("*.key")} == {
        "ca", "base", "r1", "r2", "operator", "mocap"}
    base_log = (out / "full" / "logs" / "base.log").read_text()
    assert "on tls/127.0.0.1:" in base_log and "no rights" not in base_log


@pytest.mark.e2e
@PHYSICAL_RUNS
def test_full_stack_matches_fast_within_tolerance(physical_runs):
    full, fast = physical_runs["full_report"], physical_runs["fast_report"]
    assert full["items"].keys() == fast["items"].keys()
    for name in fast["items"]:
        assert full["items"][name]["verdict"] == fast["items"][name]["verdict"], name
        assert full["items"][name]["robustness"] == pytest.approx(
            fast["items"][name]["robustness"], abs=ROBUSTNESS_TOLERANCE_M), name


@pytest.mark.e2e
@PHYSICAL_RUNS
def test_full_stack_log_covers_the_mission_and_shows_the_alarm(physical_runs):
    out = physical_runs["out"] / "full"
    run = read_run(out / "run.mcap")
    # The robots report from t = 0, or, on a machine too loaded to start three processes in
    # the 8 s before t = 0, from when the launcher saw them up (it warns and reports when);
    # then they wait for their first plan (the base plans at 10 Hz) before they are controlled.
    ready_t_s = physical_runs["full_report"]["robots_ready_t_s"]
    first_t_s = max(ready_t_s, 0.0) + 0.1
    controlled_t_s = 0.2 if ready_t_s <= 0.0 else ready_t_s + 0.5
    for robot in ("r1", "r2"):
        times = [state.t for state in run.states[robot]]
        assert min(times) <= first_t_s and max(times) >= 40.0, (robot, min(times), max(times))
        # From just after the first plan (the base plans from t = 0) to the end, the robots
        # are controlled: no safety stop (base_lost, no_pose, ...), no "waiting", no "stopped".
        running = [state for state in run.states[robot] if controlled_t_s <= state.t <= 40.0]
        odd = [(state.t, state.mode) for state in running
               if state.mode not in ("ok", "idle", "relaxed")]
        assert not odd, (robot, odd[:5])
    alarm_on = [message.t for message in run.events if message.values["alarm"]]
    assert 17.0 <= min(alarm_on) <= 17.5, min(alarm_on)
    assert all(not message.values["alarm"] for message in run.events
               if message.t < 17.0)
    assert {path.name for path in (out / "logs").iterdir()} >= {
        "base.log", "world.log", "robot-r1.log", "robot-r2.log"}
    assert (out / "trajectory.png").stat().st_size > 10_000
    assert not [record for record in run.feedback if record.kind == "robot_lost"]
    # The world's true poses are in the log, the run is judged on them, and the robots'
    # mocap estimates were within a few cm of them.
    assert run.has_truth
    report = physical_runs["full_report"]
    assert report["judged_on"] == "truth"
    assert report["estimation_error"]["position_p95_m"] < 0.05


class _Plans:
    """Every plan the base station broadcasts (Zenoh thread)."""

    def __init__(self) -> None:
        self.lock = threading.Lock()
        self.plans: list[PlanPayload] = []

    def __call__(self, sample: zenoh.Sample) -> None:
        with self.lock:
            self.plans.append(decode("plan", sample.payload.to_bytes()))

    def copy(self) -> list[PlanPayload]:
        with self.lock:
            return list(self.plans)


def _client_when_up(endpoint: str, deadline_s: float) -> zenoh.Session:
    while True:
        try:
            return open_session("client", connect=endpoint, connect_timeout_s=0.5)
        except ZenohUnavailable:
            assert time.monotonic() < deadline_s, f"no router at {endpoint}"


@pytest.mark.e2e
def test_an_event_set_from_the_cli_during_a_run_reaches_the_robot(tmp_path, wait_until):
    mission_path = tmp_path / "cli-event.yaml"
    mission_path.write_text(CLI_EVENT_MISSION)
    endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"
    out = tmp_path / "out"
    sim = subprocess.Popen(
        [sys.executable, "-m", "eventstl", "sim", str(mission_path), "--no-events",
         "--out", str(out), "--listen", endpoint],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        session = _client_when_up(endpoint, time.monotonic() + 60)
        plans = _Plans()
        with session:
            session.declare_subscriber(FleetKeys().plan, plans)
            assert wait_until(lambda: any(plan.t >= 1.0 for plan in plans.copy()),
                              timeout_s=60), sim.stderr
            event = _eventstl("event", "set", "go", "--connect", endpoint)
            assert event.returncode == 0, event.stderr
            confirmed_t = float(re.search(r"mission time ([0-9.]+) s", event.stdout)[1])
            assert wait_until(lambda: any(active.item == "answer"
                                          for plan in plans.copy()
                                          for active in plan.active), timeout_s=10)
        stdout, stderr = sim.communicate(timeout=RUN_TIMEOUT_S)
    finally:
        if sim.poll() is None:
            sim.send_signal(signal.SIGINT)
            sim.communicate(timeout=60)
    assert sim.returncode == 0, stderr
    answering = [active for plan in plans.copy() for active in plan.active
                 if active.item == "answer"]
    assert all(active.robot == "r1" for active in answering)
    assert min(active.t_int for active in answering) == pytest.approx(confirmed_t, abs=0.3)
    before = [plan for plan in plans.copy() if plan.t < confirmed_t - 0.2]
    assert before and all(plan.active == [] for plan in before)
    report = json.loads((out / "report.json").read_text())
    assert report["satisfied"] and report["items"]["answer"]["vacuous"] is False
    run = read_run(out / "run.mcap")
    still = [state for state in run.states["r1"] if state.t < confirmed_t - 0.2]
    assert still and all(math.hypot(state.x, state.y) < 0.01 for state in still)
    assert min(math.hypot(state.x - 1.0, state.y) for state in run.states["r1"]) < 0.3


def _children_of(pid: int) -> set[int]:
    """Pids whose parent is `pid` (from /proc)."""
    children = set()
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        if int(fields[1]) == pid:
            children.add(int(stat.parent.name))
    return children


@pytest.mark.e2e
@pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="needs /proc")
@pytest.mark.parametrize("signum", [signal.SIGINT, signal.SIGTERM], ids=["ctrl-c", "sigterm"])
def test_interrupting_a_run_stops_every_process(tmp_path, wait_until, signum):
    out = tmp_path / "out"
    sim = subprocess.Popen(
        [sys.executable, "-m", "eventstl", "sim", str(PHYSICAL), "--out", str(out),
         "--listen", f"tcp/127.0.0.1:{free_tcp_port()}"],
        stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    try:
        robot_logs = [out / "logs" / f"robot-{robot}.log" for robot in ("r1", "r2")]
        assert wait_until(lambda: all(log.exists() and "controlling at" in log.read_text()
                                      for log in robot_logs), timeout_s=90)
        children = _children_of(sim.pid)
        assert len(children) == 4  # base, world, two robots
        sim.send_signal(signum)
        _, stderr = sim.communicate(timeout=60)
    finally:
        if sim.poll() is None:
            sim.kill()
            sim.communicate()
    assert sim.returncode == 130, stderr
    assert "Traceback" not in stderr
    assert not any(_alive(pid) for pid in children)
    assert not (out / "report.json").exists()
    base_log = (out / "logs" / "base.log").read_text()
    assert "robot r1 is lost" in base_log  # the robots stopped before the base

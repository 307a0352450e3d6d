"""`eventstl event|estop|resume|status` against a real Zenoh router on a free port.

Where a command needs a base station, a small stand-in on the router session answers like it
does (events broadcast on change and as a heartbeat); `estop` and `resume`, confirmed by the
base's estop broadcast, run against a real BaseStation on the router session.
"""

from __future__ import annotations

import argparse
import getpass
import json
import os
import signal
import socket
import subprocess
import sys
import threading
from collections.abc import Iterator
from pathlib import Path

import pytest

from eventstl.activation import Activation
from eventstl.base_station.core import compile_mission
from eventstl.base_station.station import BaseStation
from eventstl.cli import fleet, main
from eventstl.spec.errors import MissionError
from eventstl.spec.mission import parse_mission_text
from eventstl.wire.keys import FleetKeys
from eventstl.wire.messages import (
    estop_state_payload,
    events_payload,
    plan_payload,
    robot_state_payload,
)
from eventstl.wire.session import put_json

FLEET = "test"
KEYS = FleetKeys(FLEET)
PHYSICAL_MISSION = Path(__file__).resolve().parent.parent / "examples" / "paper_physical.yaml"


STOP_MISSION = parse_mission_text(
    "name: stop\nrobots:\n  r1: {model: create2, start: [0, 0, 0]}\n"
    "spec: |\n  F[0,5] dist(r1, [1, 0]) < 0.5\n", "stop.yaml")


@pytest.fixture
def base_station(zenoh_router) -> Iterator[BaseStation]:
    """A real base station of a one-robot mission on the router's session, its loop running."""
    station = BaseStation(zenoh_router.session, compile_mission(STOP_MISSION), keys=KEYS)
    thread = threading.Thread(target=station.run, daemon=True)
    thread.start()
    try:
        yield station
    finally:
        station.stop()
        thread.join(timeout=10)
        station.close()


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="eventstl")
    fleet.add_parser(parser.add_subparsers(dest="command"))
    return parser


def _run(*argv: str) -> int:
    args = _parser().parse_args(list(argv))
    return args.run(args)


class _Received:
    """Payloads a router-side subscriber got, in order."""

    def __init__(self) -> None:
        self.lock = threading.Lock()
        self.payloads: list[tuple[str, dict]] = []

    def __call__(self, sample) -> None:
        with self.lock:
            self.payloads.append((str(sample.key_expr), json.loads(sample.payload.to_bytes())))

    def copy(self) -> list[tuple[str, dict]]:
        with self.lock:
            return list(self.payloads)


@pytest.fixture
def stand_in_base(zenoh_router) -> Iterator[dict[str, bool]]:
    """Answers event puts on `event/*` with `events` broadcasts, like the base station."""
    values = {"alarm": False, "door": False}
    stop = threading.Event()
    session = zenoh_router.session

    def broadcast() -> None:
        put_json(session, KEYS.events, "events", events_payload(1.0, values))

    def on_event(sample) -> None:
        name = KEYS.chunk_after(str(sample.key_expr), "event")
        if name in values:
            values[name] = json.loads(sample.payload.to_bytes())["value"]
        broadcast()

    def heartbeat() -> None:
        while not stop.wait(0.2):
            broadcast()

    subscriber = session.declare_subscriber(KEYS.any_event, on_event)
    thread = threading.Thread(target=heartbeat, daemon=True)
    thread.start()
    try:
        yield values
    finally:
        stop.set()
        thread.join()
        subscriber.undeclare()


def test_event_set_reaches_a_subscriber_but_without_a_base_exits_1(zenoh_router, capsys):
    received = _Received()
    zenoh_router.session.declare_subscriber(KEYS.any_event, received)
    code = _run("event", "set", "alarm", "--connect", zenoh_router.endpoint, "--fleet", FLEET,
                "--timeout", "0.5")
    assert code == 1
    assert f"no base station answered at {zenoh_router.endpoint}" in capsys.readouterr().err
    assert received.copy() == [(KEYS.event("alarm"), {"v": 1, "value": True})]


def test_event_set_and_clear_are_confirmed_by_the_base(zenoh_router, stand_in_base, capsys):
    common = ("--connect", zenoh_router.endpoint, "--fleet", FLEET)
    assert _run("event", "set", "alarm", *common) == 0
    assert stand_in_base["alarm"] is True
    assert "alarm=true (confirmed by the base station" in capsys.readouterr().out
    assert _run("event", "clear", "alarm", *common) == 0
    assert stand_in_base["alarm"] is False
    assert "alarm=false (confirmed" in capsys.readouterr().out


def test_event_unknown_to_the_base_is_bad_input_naming_its_events(zenoh_router, stand_in_base):
    with pytest.raises(MissionError, match=r"has no event 'fire' \(its events: alarm, door\)"):
        _run("event", "set", "fire", "--connect", zenoh_router.endpoint, "--fleet", FLEET)


def test_status_refuses_a_negative_window(zenoh_router, capsys):
    with pytest.raises(SystemExit) as stopped:
        _run("status", "--once", "--window", "-1", "--connect", zenoh_router.endpoint)
    assert stopped.value.code == 2
    assert "argument --window: must be a finite number in (0, 3600] s" in capsys.readouterr().err


def test_event_of_another_fleet_is_not_confirmed(zenoh_router, stand_in_base, capsys):
    code = _run("event", "set", "alarm", "--connect", zenoh_router.endpoint, "--fleet", "other",
                "--timeout", "0.5")
    assert code == 1
    assert "no base station answered" in capsys.readouterr().err
    assert stand_in_base["alarm"] is False


def test_no_router_means_nothing_sent_and_exit_1(free_port, capsys):
    endpoint = f"tcp/127.0.0.1:{free_port}"
    assert _run("event", "set", "alarm", "--connect", endpoint, "--timeout", "0.3") == 1
    assert f"no Zenoh router answered at {endpoint} within 0.3 s: alarm=true not sent" in \
        capsys.readouterr().err


def test_estop_and_resume_are_confirmed_by_the_base_stations_broadcast(
        zenoh_router, base_station, wait_until, capsys):
    received = _Received()
    zenoh_router.session.declare_subscriber(KEYS.estop, received)
    common = ("--connect", zenoh_router.endpoint, "--fleet", FLEET)
    assert _run("estop", *common) == 0
    assert _run("resume", *common) == 0
    assert wait_until(lambda: len(received.copy()) == 2)
    operator = f"{getpass.getuser()}@{socket.gethostname()}"
    assert received.copy() == [(KEYS.estop, {"v": 1, "stop": True, "by": operator}),
                               (KEYS.estop, {"v": 1, "stop": False, "by": operator})]
    out = capsys.readouterr().out
    assert "estop sent to fleet 'test'" in out and "resume sent" in out
    assert out.count("confirmed by the base station") == 2


def test_an_estop_no_base_station_confirms_is_sent_and_exits_1(zenoh_router, capsys):
    received = _Received()
    zenoh_router.session.declare_subscriber(KEYS.estop, received)
    assert _run("estop", "--connect", zenoh_router.endpoint, "--fleet", FLEET,
                "--timeout", "0.5") == 1
    assert [payload["stop"] for _, payload in received.copy()] == [True]
    assert "no base station confirmed it within 0.5 s" in capsys.readouterr().err


def test_status_once_shows_a_robot_the_plan_and_the_events(zenoh_router, zenoh_client, capsys):
    robot_session = zenoh_client()
    token = robot_session.liveliness().declare_token(KEYS.alive("robot", "r7"))
    stop = threading.Event()
    plan = plan_payload(2.0, 4, (1, 0), (3, 0),
                        [Activation("reach1", "reach1", "r7", 0.0, 0.0, 10.0, -2.0)])

    def publish() -> None:
        while not stop.wait(0.05):
            put_json(robot_session, KEYS.robot_state("r7"), "robot_state",
                     robot_state_payload(2.0, 1.25, -0.5, 0.75, "run", 0.8))
            put_json(robot_session, KEYS.plan, "plan", plan)
            put_json(robot_session, KEYS.events, "events", events_payload(2.0, {"alarm": True}))
            put_json(robot_session, KEYS.estop_state, "estop_state",
                     estop_state_payload(True, 1, None, "alice"))
            robot_session.put(KEYS.robot_state("r8"), b"not json")

    thread = threading.Thread(target=publish, daemon=True)
    thread.start()
    try:
        code = _run("status", "--once", "--window", "1.0", "--connect", zenoh_router.endpoint,
                    "--fleet", FLEET)
    finally:
        stop.set()
        thread.join()
        token.undeclare()
    out = capsys.readouterr().out
    assert code == 0
    row = next(line for line in out.splitlines() if "r7" in line and "run" in line)
    for cell in ("yes", "1.25", "-0.50", "0.75", "80%"):
        assert cell in row
    assert "automaton state 1 0 -> 3 0" in out
    assert "reach1" in out and "[0.00, 10.00]" in out
    assert "alarm=on" in out
    assert "ESTOP by alice (latched until resume)" in out
    assert "malformed payload(s) on eventstl/test/robot/r8/state" in out


def test_status_once_shows_a_robot_known_only_by_liveliness(zenoh_router, zenoh_client,
                                                            capsys):
    token = zenoh_client().liveliness().declare_token(KEYS.alive("robot", "r2"))
    code = _run("status", "--once", "--window", "0.5", "--connect", zenoh_router.endpoint,
                "--fleet", FLEET)
    token.undeclare()
    out = capsys.readouterr().out
    assert code == 0
    row = next(line for line in out.splitlines() if "r2" in line)
    assert "yes" in row and "never" in row
    assert "plan: none received" in out


def test_status_once_says_when_nothing_answers(zenoh_router, capsys):
    code = _run("status", "--once", "--window", "0.3", "--connect", zenoh_router.endpoint,
                "--fleet", FLEET)
    assert code == 1
    assert f"nothing answered at {zenoh_router.endpoint} (fleet 'test') within 0.3 s" in \
        capsys.readouterr().err


@pytest.mark.parametrize("argv", [
    ("event", "set", "a/b"),
    ("event", "clear", "*"),
    ("estop", "--fleet", "x#y"),
    ("status", "--fleet", ""),
])
def test_names_that_cannot_be_keys_are_bad_input(argv):
    with pytest.raises(MissionError):
        _run(*argv)


@pytest.mark.parametrize("argv", [("event",), ("event", "set"), ("event", "toggle", "x"),
                                  ("status", "--window", "soon")])
def test_malformed_command_lines_exit_2(argv, capsys):
    with pytest.raises(SystemExit) as caught:
        _parser().parse_args(list(argv))
    assert caught.value.code == 2


@pytest.mark.parametrize(("argv", "phrase"), [
    (("event", "set", "--help"), "wait for the base station to confirm"),
    (("estop", "--help"), "stop every robot"),
    (("resume", "--help"), "release an estop"),
    (("status", "--help"), "refreshing until ctrl-c"),
])
def test_help_describes_each_command_and_its_options(argv, phrase, capsys):
    with pytest.raises(SystemExit) as caught:
        _parser().parse_args(list(argv))
    assert caught.value.code == 0
    out = " ".join(capsys.readouterr().out.split())
    assert phrase in out.lower() and "--connect EP" in out and "--fleet NAME" in out
    assert "tcp/127.0.0.1:7447" in out


def test_building_the_fleet_parser_loads_neither_the_agent_nor_the_base_station():
    """Every command builds the whole parser first: `eventstl estop` must not wait for the
    controller, the QP solver and the serial driver to import."""
    probe = ("import argparse, sys\n"
             "from eventstl.cli import fleet\n"
             "fleet.add_parser(argparse.ArgumentParser().add_subparsers())\n"
             "heavy = ('eventstl.onboard.agent', 'eventstl.base_station.station', 'piqp',\n"
             "         'eventstl.drivers.create2')\n"
             "print(sorted(name for name in heavy if name in sys.modules))\n")
    result = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True,
                            timeout=60)
    assert result.returncode == 0, result.stderr
    assert result.stdout.strip() == "[]"


_LIVE_STATUS = """
import argparse, sys
from eventstl.cli import fleet
parser = argparse.ArgumentParser()
fleet.add_parser(parser.add_subparsers())
args = parser.parse_args(sys.argv[1:])
sys.exit(args.run(args))
"""


def test_live_status_refreshes_until_ctrl_c(zenoh_router, zenoh_client, wait_until):
    robot_session = zenoh_client()
    token = robot_session.liveliness().declare_token(KEYS.alive("robot", "r5"))
    # On a terminal (a pty here) the table redraws in place; elsewhere rich prints it at exit.
    controller, terminal = os.openpty()
    process = subprocess.Popen(
        [sys.executable, "-c", _LIVE_STATUS, "status", "--connect", zenoh_router.endpoint,
         "--fleet", FLEET],
        stdout=terminal, stderr=subprocess.PIPE, env={**os.environ, "COLUMNS": "100"},
    )
    os.close(terminal)
    shown: list[bytes] = []

    def read_terminal() -> None:
        while True:
            try:
                chunk = os.read(controller, 4096)
            except OSError:
                return
            if not chunk:
                return
            shown.append(chunk)

    reader = threading.Thread(target=read_terminal, daemon=True)
    reader.start()
    try:
        drawn = wait_until(lambda: b"r5" in b"".join(list(shown)), timeout_s=30)
        process.send_signal(signal.SIGINT)
        process.wait(timeout=30)
    finally:
        if process.poll() is None:
            process.kill()
        token.undeclare()
    reader.join(timeout=10)
    os.close(controller)
    assert drawn, process.stderr.read()
    assert process.returncode == 0


@pytest.mark.parametrize(("spec", "expected"), [
    ("late: F[0,0.5] dist(r1, [10, 0]) < 0.5", 1),
    ("home: G[0,1] dist(r1, [0, 0]) < 0.5", 0),
])
def test_base_exits_1_when_the_run_violates_its_mission(tmp_path, free_port, capsys, spec,
                                                        expected):
    mission = tmp_path / "m.yaml"
    mission.write_text("name: m\nrobots:\n  r1: {model: create2, start: [0, 0, 0]}\n"
                       f"spec: |\n  {spec}\n")
    code = _run("base", str(mission), "--listen", f"tcp/127.0.0.1:{free_port}",
                "--duration", "1.5")
    assert code == expected
    if expected:
        assert "the run violated late" in capsys.readouterr().err


def _one_robot_mission(tmp_path) -> str:
    mission = tmp_path / "m.yaml"
    mission.write_text("name: m\nrobots:\n  r1: {model: create2, start: [0, 0, 0]}\n"
                       "spec: |\n  home: G[0,1] dist(r1, [0, 0]) < 0.5\n")
    return str(mission)


@pytest.mark.parametrize("journal", [b"{\"v\": 1, \"t0_ns\": 5, \"co", b'{"v": 7}',
                                     b'{"v": 1, "mission_sha256": "other", "t0_ns": 5, '
                                     b'"core": {}}'])
def test_base_reports_a_damaged_or_foreign_journal_and_starts_a_new_run(tmp_path, free_port,
                                                                         capsys, journal):
    state = tmp_path / "state"
    state.mkdir()
    (state / "run.json").write_bytes(journal)
    code = _run("base", _one_robot_mission(tmp_path), "--listen", f"tcp/127.0.0.1:{free_port}",
                "--duration", "0.3", "--state-dir", str(state), "--record",
                str(tmp_path / "run.mcap"))
    err = capsys.readouterr().err
    assert code == 0 and "starting a new run" in err and "Traceback" not in err
    assert not (state / "run.json").exists()  # the run ended: nothing left to continue
    assert (tmp_path / "run.mcap").exists() and not (tmp_path / "run.seg1.mcap").exists()


def test_base_with_an_unusable_state_dir_is_bad_input(tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("")
    with pytest.raises(MissionError, match="cannot use the state directory"):
        _run("base", _one_robot_mission(tmp_path), "--state-dir", str(blocker / "state"))


@pytest.mark.parametrize("argv", [
    ["estop", "--timeout", "nan"], ["resume", "--timeout", "inf"], ["estop", "--timeout", "-1"],
    ["event", "set", "alarm", "--timeout", "0"], ["status", "--once", "--window", "nan"],
    ["pose", "r1", "nan", "0", "0"], ["fake-create", "--start", "1e308", "0", "0"],
])
def test_numeric_flags_out_of_range_are_bad_input_before_anything_is_sent(argv, capsys):
    with pytest.raises(SystemExit) as stopped:
        main(argv)
    assert stopped.value.code == 2
    assert "must be a finite number in" in capsys.readouterr().err


def test_a_base_rate_beyond_the_missions_limit_is_bad_input(capsys):
    with pytest.raises(SystemExit) as stopped:
        main(["base", str(PHYSICAL_MISSION), "--rate", "100000"])
    assert stopped.value.code == 2
    assert "argument --rate: must be a finite number in (0, 1000] Hz" in capsys.readouterr().err

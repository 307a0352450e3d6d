"""`eventstl doctor` against real parts: `eventstl fake-create` on a pty, a real `eventstl base`
over Zenoh, a pty nobody answers on, a port that is not there, a base that is not running."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from collections.abc import Iterator

import pytest

from eventstl.cli import main
from eventstl.cli.doctor import Level, check_create2, chrony_offset_s
from eventstl.wire.pki import init_lab

MISSION = """\
name: doctor-test
events: [alarm]
robots:
  r1: {model: create2, start: [0.0, 0.0, 0.0]}
spec: |
  goal: F[0,30] dist(r1, [1, 0]) < 0.3
"""


def _start(argv: list[str], ready: str, **kwargs) -> subprocess.Popen:
    """Start `python -m eventstl ARGV` and wait for a line of its output containing `ready`."""
    process = subprocess.Popen([sys.executable, "-m", "eventstl", *argv], text=True, **kwargs)
    stream = process.stdout if kwargs.get("stdout") else process.stderr
    for line in stream:
        if ready in line:
            return process
    process.wait(timeout=10)
    raise AssertionError(f"eventstl {' '.join(argv)} exited {process.returncode} before "
                         f"saying {ready!r}")


def _stop(process: subprocess.Popen) -> None:
    process.send_signal(signal.SIGINT)
    try:
        process.communicate(timeout=30)
    except subprocess.TimeoutExpired:
        process.kill()
        process.communicate()


@pytest.fixture
def fake_create(tmp_path) -> Iterator[str]:
    link = tmp_path / "create0"
    process = _start(["fake-create", "--link", str(link)], "simulated Create 2",
                     stdout=subprocess.PIPE)
    try:
        yield str(link)
    finally:
        _stop(process)


@pytest.fixture
def base(tmp_path, free_port) -> Iterator[str]:
    mission = tmp_path / "m.yaml"
    mission.write_text(MISSION)
    endpoint = f"tcp/127.0.0.1:{free_port}"
    process = _start(["base", str(mission), "--listen", endpoint], "base station of fleet",
                     stderr=subprocess.PIPE)
    # Keep reading: a full stderr pipe would block the base.
    drain = subprocess.Popen(["cat"], stdin=process.stderr, stdout=subprocess.DEVNULL)
    try:
        yield endpoint
    finally:
        _stop(process)
        drain.wait(timeout=10)


def _lines(output: str) -> dict[str, str]:
    """check name -> its line, for the checks printed (advice lines start with spaces)."""
    found = {}
    for line in output.splitlines():
        if line and not line.startswith(" "):
            level, name = line[:5].strip(), line[6:19].strip()
            found[name] = f"{level} {line[20:]}"
    return found


def test_doctor_passes_against_a_simulated_create_and_a_real_base(fake_create, base,
                                                                  capsys) -> None:
    code = main(["doctor", "--port", fake_create, "--connect", base])
    lines = _lines(capsys.readouterr().out)
    assert code == 0, lines
    assert lines["serial port"].startswith("ok ") and "read/write" in lines["serial port"]
    # fake-create starts Off, like a robot just switched on
    assert lines["Create 2"] == "ok was Off (OI not started), answers after Start, now Passive"
    assert lines["battery"].startswith("ok ") and "% charged" in lines["battery"]
    assert lines["base station"].startswith("ok ")
    assert "mission 'doctor-test' (robots r1; events alarm)" in lines["base station"]
    assert lines["clock offset"].startswith("ok ")
    # asked again, the robot is already started: its mode is reported as found
    main(["doctor", "--port", fake_create, "--no-base"])
    assert _lines(capsys.readouterr().out)["Create 2"] == "ok answers, OI mode Passive"


def test_doctor_fails_with_advice_on_a_missing_port(tmp_path, capsys) -> None:
    missing = tmp_path / "ttyUSB9"
    assert main(["doctor", "--port", str(missing), "--no-base"]) == 1
    output = capsys.readouterr().out
    assert _lines(output)["serial port"] == f"fail {missing} does not exist"
    assert "-> plug the Create 2 cable in" in output
    assert "Create 2" not in _lines(output), "no robot check without a port"


def test_doctor_fails_with_advice_on_an_unreachable_base(free_port, capsys) -> None:
    assert main(["doctor", "--connect", f"tcp/127.0.0.1:{free_port}"]) == 1
    output = capsys.readouterr().out
    assert _lines(output)["base station"].startswith("fail no Zenoh router answers")
    assert "-> is `eventstl base` running there?" in output


def test_a_port_where_nothing_answers_fails_the_robot_check() -> None:
    controller, device = os.openpty()
    try:
        started = time.monotonic()
        (check,) = check_create2(os.ttyname(device))
        assert check.level is Level.FAIL
        assert "answered no sensor query" in check.detail
        assert "switched on" in check.advice
        assert time.monotonic() - started < 30, "the probe gives up"
    finally:
        os.close(controller)
        os.close(device)


@pytest.mark.parametrize(("tracking", "offset_s"), [
    ("Reference ID    : C0A80001 (base)\nSystem time     : 0.000123456 seconds fast of NTP "
     "time\nLast offset     : +0.000001 seconds\n", 0.000123456),
    ("System time     : 0.25 seconds slow of NTP time\n", -0.25),
    ("506 Cannot talk to daemon\n", None),
])
def test_chrony_offsets(tracking, offset_s) -> None:
    assert chrony_offset_s(tracking) == (pytest.approx(offset_s) if offset_s else None)


def test_doctor_is_listed_in_help(capsys) -> None:
    with pytest.raises(SystemExit):
        main(["doctor", "--help"])
    assert "--port DEV" in capsys.readouterr().out


def test_doctor_reaches_a_secure_base_with_a_certificate_and_fails_without(tmp_path, free_port,
                                                                          capsys) -> None:
    pki = tmp_path / "pki"
    init_lab(pki, robots=["r1"], operators=["operator"])
    mission = tmp_path / "m.yaml"
    mission.write_text(MISSION)
    endpoint = f"tls/127.0.0.1:{free_port}"
    process = _start(["base", str(mission), "--listen", endpoint, "--secure", str(pki)],
                     "base station of fleet", stderr=subprocess.PIPE)
    drain = subprocess.Popen(["cat"], stdin=process.stderr, stdout=subprocess.DEVNULL)
    try:
        # a robot computer checks as its own identity
        code = main(["doctor", "--connect", endpoint, "--secure", str(pki), "--identity", "r1"])
        lines = _lines(capsys.readouterr().out)
        assert code == 0, lines
        assert lines["base station"].startswith("ok ") and "mission 'doctor-test'" in lines[
            "base station"]
        assert lines["clock offset"].startswith("ok "), lines
        # without a certificate the TLS router does not answer a plain client
        assert main(["doctor", "--connect", f"tcp/127.0.0.1:{free_port}"]) == 1
        assert _lines(capsys.readouterr().out)["base station"].startswith("fail ")
    finally:
        _stop(process)
        drain.wait(timeout=10)

"""Bad command-line input, as a user types it: the real `eventstl` command in a subprocess must
say what is wrong with the flag and exit 2, never a traceback or Zenoh's Rust debug text."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from eventstl.cli.endpoints import CONNECT_ENDPOINT, LISTEN_ENDPOINT

PHYSICAL = str(Path(__file__).resolve().parent.parent / "examples" / "paper_physical.yaml")


def eventstl(*args: str, timeout_s: float = 60.0) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "eventstl", *args], capture_output=True,
                          text=True, timeout=timeout_s, check=False)


@pytest.mark.parametrize(("argv", "expected"), [
    (["base", PHYSICAL, "--listen", "tcp/127.0.0.1:99999"],
     "the port must be a number in 0-65535, got '99999'"),
    (["base", PHYSICAL, "--listen", "garbage"], "expected PROTOCOL/HOST:PORT"),
    (["sim", PHYSICAL, "--listen", "udpx/127.0.0.1:7447"], "unknown protocol 'udpx'"),
    (["estop", "--connect", "tcp/127.0.0.1"], "expected tcp/HOST:PORT"),
    (["status", "--connect", "tcp/::1:7447"], "an IPv6 address goes in brackets"),
    (["event", "set", "alarm", "--connect", "tcp/1.2.3:7447"], "1.2.3 is not an IPv4 address"),
    (["robot", "r1", "--connect", "tcp/127.0.0.1:0"], "a number in 1-65535, got '0'"),
    (["doctor", "--no-base", "--connect", "tcp/bad_host:7447"],
     "'bad_host' is not a host name or IP address"),
    (["world", "--ports", "ports.json", "--connect", "tcp/127.0.0.1:99999"],
     "the port must be a number in 1-65535, got '99999'"),
    (["calibrate", "r1", "--connect", "garbage"], "expected PROTOCOL/HOST:PORT"),
    (["console", "--connect", "ws/host:"], "the port must be a number"),
])
def test_a_malformed_endpoint_is_bad_input_saying_what_is_wrong(argv, expected):
    result = eventstl(*argv)
    assert result.returncode == 2, result.stderr
    flag = "--listen" if "--listen" in argv else "--connect"
    assert f"error: argument {flag}:" in result.stderr and expected in result.stderr
    assert "Traceback" not in result.stderr and "Json5Err" not in result.stderr


@pytest.mark.parametrize("text", [
    "tcp/127.0.0.1:7447", "tls/base.lab.local:7447", "tcp/[::1]:7447", "udp/10.0.0.2:7447",
    "tcp/0.0.0.0:7447?iface=eth0", "unixsock-stream//tmp/zenoh.sock",
])
def test_well_formed_endpoints_pass_unchanged(text):
    assert CONNECT_ENDPOINT(text) == text and LISTEN_ENDPOINT(text) == text


def test_a_router_may_listen_on_port_0_to_pick_one():
    assert LISTEN_ENDPOINT("tcp/127.0.0.1:0") == "tcp/127.0.0.1:0"


@pytest.mark.parametrize("argv", [
    ["robot", "r1", "--port", "/dev/null"], ["robot-stop", "--port", "/dev/null"],
])
def test_a_port_that_is_no_serial_device_says_so(argv):
    result = eventstl(*argv)
    assert result.returncode == 2, result.stderr
    assert result.stderr.startswith("/dev/null: error: not a serial device")
    assert "ioctl" not in result.stderr


def test_a_folder_as_port_says_so(tmp_path):
    result = eventstl("robot-stop", "--port", str(tmp_path))
    assert result.returncode == 2
    assert "not a serial device (a folder)" in result.stderr


def test_doctor_fails_a_port_that_is_no_serial_device():
    result = eventstl("doctor", "--no-base", "--port", "/dev/null")
    assert result.returncode == 1
    assert "/dev/null: not a serial device" in result.stdout + result.stderr


def test_fake_create_names_only_the_link_it_could_not_make(tmp_path):
    blocked = tmp_path / "missing-folder" / "create0"
    result = eventstl("fake-create", "--link", str(blocked))
    assert result.returncode == 2
    assert result.stderr.strip() == (f"{blocked}: error: cannot make the link to the pty: "
                                     "No such file or directory")


FLEET_OPTIONS = ("--connect", "--fleet", "--secure", "--identity")
"""Told once for every fleet command, below the README's command table."""


def test_the_readme_command_table_lists_every_flag_of_every_command():
    import argparse

    from eventstl.cli import build_parser

    readme = (Path(__file__).resolve().parent.parent / "README.md").read_text()
    table = readme[readme.index("| command | what it does |"):readme.index("Shell completion")]
    after = readme[readme.index("Shell completion"):]
    assert all(f"`{option}" in after for option in FLEET_OPTIONS)

    def commands(prefix: str, parser: argparse.ArgumentParser):
        groups = [a for a in parser._actions if isinstance(a, argparse._SubParsersAction)]
        if not groups:
            yield prefix, parser
        for group in groups:
            for name, child in group.choices.items():
                yield from commands(f"{prefix} {name}".strip(), child)

    missing = []
    for name, parser in commands("", build_parser()):
        row = " ".join(line for line in table.splitlines() if f"`eventstl {name}" in line)
        assert row, f"no row for `eventstl {name}`"
        for action in parser._actions:
            names = [option for option in action.option_strings if option not in ("-h", "--help")]
            if names and not any(option in row for option in names) and \
                    not set(names) & set(FLEET_OPTIONS):
                missing.append(f"{name} {'/'.join(names)}")
    assert not missing, f"flags missing from the README command table: {missing}"


def _main_exit(argv: list[str]) -> int:
    """`eventstl ARGV` in this process: its exit code, whether argparse or the command said it."""
    from eventstl.cli import main

    try:
        return main(argv)
    except SystemExit as stopped:
        return int(stopped.code)


@pytest.mark.parametrize(("argv", "expected"), [
    (["base", PHYSICAL, "--start-delay", "1e308"],
     "argument --start-delay: must be a finite number in [0, 3600] s, got 1e308"),
    (["base", PHYSICAL, "--rate", "100000"], "argument --rate: must be a finite number in (0,"),
    (["base", PHYSICAL, "--duration", "inf"], "argument --duration: must be a finite number"),
    (["robot", "r1", "--sim-world", "ideal", "--sim-seed", "-5"],
     "argument --sim-seed: must be in [0, 4294967295], got -5"),
    (["world", "--ports", "p.json", "--seed", "x"], "argument --seed: invalid int value"),
    (["pki", "init", "lab", "--robots", ""], "a lab needs at least one robot id"),
    (["pki", "init", "lab", "--robots", "r1,r 2"], "'r 2' is not a robot id a mission can have"),
    (["pki", "issue", "lab", "r-1", "--role", "robot"], "'r-1' is not a robot id"),
])
def test_out_of_range_numbers_and_bad_names_are_bad_input(argv, expected, tmp_path, capsys,
                                                         monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert _main_exit(argv) == 2
    err = capsys.readouterr().err
    assert expected in err and "Traceback" not in err
    assert not (tmp_path / "lab").exists()  # nothing made


def test_a_fleet_file_that_is_not_yaml_is_reported_at_its_line(tmp_path, capsys):
    fleet_file = tmp_path / "fleet.yaml"
    fleet_file.write_text("robots:\n  r1: [\n")
    assert _main_exit(["calibrate", "r1", "--fleet-file", str(fleet_file)]) == 2
    assert f"{fleet_file}:3:1: error: the fleet file is not valid YAML: expected the node " \
        "content" in capsys.readouterr().err


def test_the_world_without_a_router_says_where_it_looked(tmp_path, free_port, capsys):
    endpoint = f"tcp/127.0.0.1:{free_port}"
    assert _main_exit(["world", "--ports", str(tmp_path / "p.json"), "--connect", endpoint,
                       "--timeout", "0.5"]) == 2
    assert capsys.readouterr().err.strip() == \
        f"error: no Zenoh router answered at {endpoint} within 0.5 s"
    assert not (tmp_path / "p.json").exists()

"""The simulated Create 2 over real ptys: plain pyserial clients, unmodified pycreate2, the
fault injections at the byte level, and the `eventstl fake-create` command."""

from __future__ import annotations

import contextlib
import gc
import io
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pycreate2
import pytest
import serial

from eventstl.cli import fake_create as fake_create_cli
from eventstl.drivers import oi
from eventstl.drivers.fake_create import FakeCreate2, FakeCreateFleet
from eventstl.drivers.oi import OIMode, Opcode
from eventstl.geometry import CREATE2_MM_PER_COUNT
from eventstl.spec.errors import MissionError

TIMEOUT_S = 10.0


@pytest.fixture
def fake():
    robot = FakeCreate2()
    yield robot
    robot.close()


@pytest.fixture
def client(fake):
    port = serial.Serial(fake.port_path, 115200, timeout=2.0)
    yield port
    port.close()


def read_exactly(port: serial.Serial, count: int) -> bytes:
    data = b""
    deadline = time.monotonic() + TIMEOUT_S
    while len(data) < count and time.monotonic() < deadline:
        data += port.read(count - len(data))
    return data


def sensor(port: serial.Serial, packet_id: int) -> dict[int, int]:
    port.write(oi.encode_command(Opcode.SENSORS, packet_id))
    return oi.decode_packets([packet_id], read_exactly(port, oi.packet_size(packet_id)))


def drive_direct(right: int, left: int) -> bytes:
    return oi.encode_command(Opcode.DRIVE_DIRECT, *oi.int16_bytes(right), *oi.int16_bytes(left))


class Create2WithoutDestructor(pycreate2.Create2):
    """pycreate2 as shipped except __del__, which would sleep 2 s and send Stop after each test
    (test_pycreate2_destructor_turns_the_robot_off shows it)."""

    def __del__(self) -> None:
        pass


def quiet_create2(port: str) -> pycreate2.Create2:
    with contextlib.redirect_stdout(io.StringIO()):
        return Create2WithoutDestructor(port)


def close(robot: pycreate2.Create2) -> None:
    robot.SCI.ser.close()


def nothing_more(port: serial.Serial) -> bool:
    """True if no further byte arrives within 0.3 s."""
    port.timeout, saved = 0.3, port.timeout
    try:
        return port.read(1) == b""
    finally:
        port.timeout = saved


# ---- plain pyserial ------------------------------------------------------------------------

def test_pyserial_client_changes_modes_and_reads_sensors(fake, client):
    assert fake.mode == OIMode.OFF
    client.write(bytes([Opcode.START]))
    assert sensor(client, 35) == {35: OIMode.PASSIVE}
    client.write(bytes([Opcode.SAFE]))
    assert sensor(client, 35) == {35: OIMode.SAFE}
    client.write(bytes([Opcode.FULL]))
    assert sensor(client, 35) == {35: OIMode.FULL}
    assert len(sensor(client, 100)) == 52  # all single packets of group 100, 80 bytes
    client.write(bytes([Opcode.STOP]))
    client.write(oi.encode_command(Opcode.SENSORS, 35))
    assert nothing_more(client)  # Off: no answer
    assert fake.mode == OIMode.OFF


def test_commands_split_across_writes_and_concatenated(fake, client, wait_until):
    command = bytes([Opcode.START, Opcode.SAFE]) + drive_direct(150, -150)
    for byte in command:
        client.write(bytes([byte]))
        client.flush()
        time.sleep(0.002)
    assert wait_until(lambda: fake.wheel_speeds_mm_s() == (150.0, -150.0), TIMEOUT_S)
    client.write(drive_direct(0, 0) + bytes([Opcode.FULL]) + drive_direct(-20, 40))
    assert wait_until(lambda: fake.wheel_speeds_mm_s() == (-20.0, 40.0), TIMEOUT_S)
    assert fake.mode == OIMode.FULL


def test_stream_frames_arrive_with_valid_checksums(fake, client):
    ids = [7, 35, 43, 44, 22]
    client.write(bytes([Opcode.START, Opcode.SAFE]))
    client.write(oi.encode_command(Opcode.STREAM, len(ids), *ids))
    decoder = oi.StreamDecoder(ids)
    frames = []
    raw = b""
    deadline = time.monotonic() + TIMEOUT_S
    while len(frames) < 30 and time.monotonic() < deadline:
        chunk = client.read(max(1, client.in_waiting))
        raw += chunk
        frames += decoder.feed(chunk)
    assert len(frames) >= 30
    assert decoder.checksum_errors == decoder.malformed_frames == decoder.skipped_bytes == 0
    frame_size = oi.stream_frame_body_size(ids) + 3
    first = raw[:frame_size]
    assert first[0] == oi.STREAM_HEADER and sum(first) & 0xFF == 0
    assert all(frame[35] == OIMode.SAFE for frame in frames)
    client.write(oi.encode_command(Opcode.PAUSE_RESUME_STREAM, 0))


def test_two_robots_in_one_fleet_answer_independently(wait_until):
    with FakeCreateFleet() as fleet:
        first = fleet.add((0.0, 0.0, 0.0))
        second = fleet.add((1.0, 2.0, 0.5))
        assert first.port_path != second.port_path
        with serial.Serial(first.port_path, timeout=2.0) as a, serial.Serial(
            second.port_path, timeout=2.0
        ) as b:
            a.write(bytes([Opcode.START, Opcode.SAFE]) + drive_direct(100, 100))
            b.write(bytes([Opcode.START]))
            assert sensor(a, 35) == {35: OIMode.SAFE}
            assert sensor(b, 35) == {35: OIMode.PASSIVE}
            assert wait_until(lambda: first.pose()[0] > 0.01, TIMEOUT_S)
            assert second.pose() == pytest.approx((1.0, 2.0, 0.5))
        paths = [first.port_path, second.port_path]
    assert not any(os.path.exists(path) for path in paths)


# ---- unmodified pycreate2 ------------------------------------------------------------------

def test_pycreate2_mode_changes(fake, wait_until):
    robot = quiet_create2(fake.port_path)
    try:
        robot.start()
        assert fake.mode == OIMode.PASSIVE
        robot.safe()
        assert robot.get_sensors().open_interface_mode == OIMode.SAFE
        robot.full()
        assert robot.get_sensors().open_interface_mode == OIMode.FULL
        robot.digit_led_ascii("go 1")
        assert wait_until(lambda: fake.digits == "GO 1", TIMEOUT_S)
        robot.power()
        assert robot.get_sensors().open_interface_mode == OIMode.PASSIVE
        stats = fake.stats  # every byte pycreate2 sent (songs included) was a valid command
        assert stats.unknown_opcodes == stats.malformed_commands == stats.ignored_commands == 0
    finally:
        close(robot)


def test_pycreate2_one_second_at_100_mm_s_counts_about_225(fake):
    robot = quiet_create2(fake.port_path)
    try:
        robot.start()
        robot.full()
        before = robot.get_sensors()
        robot.drive_direct(100, 100)
        time.sleep(1.0)
        robot.drive_direct(0, 0)
        after = robot.get_sensors()
        drives = [c for c in fake.command_log() if c.opcode == Opcode.DRIVE_DIRECT]
        driven_s = drives[-1].t - drives[-2].t  # the fake's own clock
        expected_counts = 100.0 * driven_s / CREATE2_MM_PER_COUNT
        for wheel in ("encoder_counts_left", "encoder_counts_right"):
            counts = getattr(after, wheel) - getattr(before, wheel)
            assert abs(counts - expected_counts) <= 1.0
            assert 180 <= counts <= 300
        assert fake.pose()[0] == pytest.approx(0.1 * driven_s, abs=1e-6)
        assert (after.velocity_right, after.velocity_left) == (0, 0)
    finally:
        close(robot)


def test_pycreate2_decodes_bumps_on_the_wrong_sides(fake):
    """The defect the adapter works around: the OI's left bump lands in pycreate2's bump_right."""
    robot = quiet_create2(fake.port_path)
    try:
        robot.start()
        fake.set_bump(left=True)
        bumps = robot.get_sensors().bumps_wheeldrops
        assert (bumps.bump_left, bumps.bump_right) == (False, True)
    finally:
        close(robot)


def test_pycreate2_destructor_turns_the_robot_off(fake, wait_until):
    """Why the adapter neutralises Create2.__del__: garbage collection sends Stop (robot Off)."""
    with contextlib.redirect_stdout(io.StringIO()):
        robot = pycreate2.Create2(fake.port_path)
        robot.start()
        del robot
        gc.collect()
    assert wait_until(lambda: fake.mode == OIMode.OFF, TIMEOUT_S)
    assert any(c.opcode == Opcode.STOP for c in fake.command_log())


# ---- fault injection, seen by a plain client -----------------------------------------------

def test_injected_text_appears_between_replies(fake, client):
    client.write(bytes([Opcode.START]))
    fake.inject_text("Charging\r\n")
    assert read_exactly(client, 10) == b"Charging\r\n"
    assert sensor(client, 35) == {35: OIMode.PASSIVE}


def test_injected_text_inside_a_stream_frame_is_skipped_by_the_decoder(fake, client):
    client.write(bytes([Opcode.START]) + oi.encode_command(Opcode.STREAM, 1, 35))
    fake.inject_text(b"bat low\r\n", inside_next_frame=True)
    decoder = oi.StreamDecoder([35])
    deadline = time.monotonic() + TIMEOUT_S
    while decoder.frames < 10 and time.monotonic() < deadline:
        decoder.feed(client.read(max(1, client.in_waiting)))
    assert decoder.frames >= 10
    assert decoder.skipped_bytes > 0


def test_dropped_and_corrupted_bytes(fake, client):
    client.write(bytes([Opcode.START]))
    assert sensor(client, 35) == {35: 1}
    fake.drop_output_bytes(1)
    client.write(oi.encode_command(Opcode.SENSORS, 22) + oi.encode_command(Opcode.SENSORS, 35))
    received = read_exactly(client, 2)  # of 3 bytes, the first is lost
    assert len(received) == 2 and received[-1] == 1
    assert nothing_more(client)
    assert fake.link_stats.bytes_lost == 1
    fake.corrupt_output_bytes(1)
    assert sensor(client, 35) == {35: 1 ^ 0xA5}
    assert sensor(client, 35) == {35: 1}


def test_a_robot_that_stops_answering_and_comes_back(fake, client):
    client.write(bytes([Opcode.START]))
    assert sensor(client, 35) == {35: 1}
    fake.stop_answering()
    client.write(oi.encode_command(Opcode.SENSORS, 35))
    assert nothing_more(client)
    fake.resume_answering()
    assert sensor(client, 35) == {35: 1}


def test_disconnect_and_reconnect_through_the_link(tmp_path):
    link = tmp_path / "create0"
    with FakeCreate2(link=link) as robot:
        port = serial.Serial(str(link), timeout=2.0)
        port.write(bytes([Opcode.START]))
        assert sensor(port, 35) == {35: 1}
        robot.disconnect()
        assert not os.path.lexists(link)
        with pytest.raises(serial.SerialException):
            port.write(oi.encode_command(Opcode.SENSORS, 35))
            port.read(1)
        port.close()
        robot.reconnect()
        assert Path(os.readlink(link)) == Path(robot.port_path)
        with serial.Serial(str(link), timeout=2.0) as again:
            assert sensor(again, 35) == {35: 1}  # the robot kept its mode
    assert not os.path.lexists(link)


def test_link_replaces_a_stale_symlink_but_not_a_file(tmp_path):
    stale = tmp_path / "stale"
    stale.symlink_to("/dev/pts/nonexistent")
    with FakeCreate2(link=stale) as robot:
        assert os.readlink(stale) == robot.port_path
    regular = tmp_path / "regular"
    regular.write_text("keep me")
    with pytest.raises(FileExistsError):
        FakeCreate2(link=regular)
    assert regular.read_text() == "keep me"


# ---- the command -----------------------------------------------------------------------------

_RUN_CLI = (
    "import sys, eventstl.cli as cli; cli.COMMAND_MODULES = ('eventstl.cli.fake_create',); "
    "sys.exit(cli.main(sys.argv[1:]))"
)


def start_cli(*args: str) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, "-c", _RUN_CLI, "fake-create", *args],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )


@pytest.mark.parametrize("stop_signal", [signal.SIGTERM, signal.SIGINT])
def test_cli_serves_a_pyserial_client_and_exits_0_on_signal(tmp_path, stop_signal):
    link = tmp_path / "create0"
    process = start_cli("--link", str(link), "--start", "1", "2", "0.5")
    try:
        line = process.stdout.readline()
        assert line.startswith("simulated Create 2 on /dev/") and str(link) in line
        with serial.Serial(str(link), 115200, timeout=2.0) as port:
            port.write(bytes([Opcode.START, Opcode.SAFE]))
            assert sensor(port, 35) == {35: OIMode.SAFE}
        process.send_signal(stop_signal)
        assert process.wait(TIMEOUT_S) == 0
    finally:
        if process.poll() is None:
            process.kill()
    assert not os.path.lexists(link)


def test_cli_serves_pycreate2(tmp_path):
    link = tmp_path / "create1"
    process = start_cli("--link", str(link))
    try:
        process.stdout.readline()
        robot = quiet_create2(str(link))
        try:
            robot.start()
            robot.full()
            assert robot.get_sensors().open_interface_mode == OIMode.FULL
        finally:
            close(robot)
        process.terminate()
        assert process.wait(TIMEOUT_S) == 0
    finally:
        if process.poll() is None:
            process.kill()


def test_cli_refuses_to_replace_a_file(tmp_path):
    target = tmp_path / "not-a-link"
    target.write_text("data")
    process = start_cli("--link", str(target))
    assert process.wait(TIMEOUT_S) == 2
    assert "error:" in process.stderr.read()
    assert target.read_text() == "data"


def test_cli_help_explains_the_command():
    process = subprocess.run(
        [sys.executable, "-c", _RUN_CLI, "fake-create", "--help"],
        capture_output=True, text=True, timeout=TIMEOUT_S,
    )
    assert process.returncode == 0
    assert "--link PATH" in process.stdout and "--start X Y THETA" in process.stdout


def test_cli_run_rejects_a_non_finite_start():
    class Args:
        start = (0.0, float("nan"), 0.0)
        link = None

    with pytest.raises(MissionError):
        fake_create_cli.run(Args())

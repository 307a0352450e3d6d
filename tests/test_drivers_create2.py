"""The Create 2 adapter driving real pycreate2 and pyserial against the simulated Create 2 over
a real pty: modes, odometry, wheel order and limits, sensors, safety trips, every fault
injection, shutdown and signals."""

from __future__ import annotations

import gc
import math
import os
import signal
import subprocess
import sys
import textwrap
import time

import pytest

from eventstl.cli import main
from eventstl.drivers import oi
from eventstl.drivers.create2 import (
    STREAM_FRAME_BYTES,
    STREAM_PACKETS,
    BrcLine,
    BrcUnavailable,
    Create2Driver,
    RobotAsleep,
    RobotDisconnected,
    RobotNotAnswering,
    RobotTripped,
)
from eventstl.drivers.fake_create import FakeCreate2
from eventstl.drivers.oi import OIMode, Opcode, Packet
from eventstl.drivers.sim_create2 import RESET_BANNER
from eventstl.geometry import CREATE2_WHEELBASE_M, wheel_speeds_mm_s, wrap_angle

TIMEOUT_S = 10.0
ODOMETRY_TOLERANCE_M = 0.003  # a few encoder counts (0.44 mm each)


@pytest.fixture
def fake():
    robot = FakeCreate2()
    yield robot
    robot.close()


@pytest.fixture
def driver(fake):
    create = Create2Driver(fake.port_path)
    create.connect()
    yield create
    create.shutdown()


def read_until(driver: Create2Driver, condition, timeout_s: float = TIMEOUT_S):
    """read_state() until condition(state) holds; returns that state."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        state = driver.read_state()
        if condition(state):
            return state
    raise AssertionError("condition not reached")


def settle(driver: Create2Driver, fake: FakeCreate2):
    """Read until the driver has seen the stopped robot's final encoder counts."""
    return read_until(
        driver, lambda state: (state.encoder_left, state.encoder_right) == fake.encoder_counts()
    )


def drive_for(driver, fake, seconds: float, v_m_s: float, omega_rad_s: float):
    """Drive for seconds of the fake robot's clock, reading state every frame, then stop."""
    driver.drive(v_m_s, omega_rad_s)
    start = fake.now()
    while fake.now() - start < seconds:
        driver.read_state()
    driver.stop()
    return settle(driver, fake)


def drive_durations(fake: FakeCreate2) -> list[float]:
    """Seconds between consecutive Drive Direct commands, by the fake's clock."""
    times = [c.t for c in fake.command_log() if c.opcode == Opcode.DRIVE_DIRECT]
    return [later - earlier for earlier, later in zip(times, times[1:], strict=False)]


def assert_odometry_matches(state, fake):
    x, y, theta = fake.pose()
    assert state.x_m == pytest.approx(x, abs=ODOMETRY_TOLERANCE_M)
    assert state.y_m == pytest.approx(y, abs=ODOMETRY_TOLERANCE_M)
    assert abs(wrap_angle(state.theta_rad - theta)) < 0.02


# ---- connecting and modes ------------------------------------------------------------------

def test_connect_enters_safe_without_songs_or_sleeps(fake, driver):
    state = driver.read_state()
    assert state.oi_mode == OIMode.SAFE and fake.mode == OIMode.SAFE
    opcodes = {c.opcode for c in fake.command_log()}
    assert opcodes == {Opcode.START, Opcode.SAFE, Opcode.STREAM}


def test_full_mode_is_not_tripped_by_a_cliff(fake):
    with Create2Driver(fake.port_path, mode="full") as create:
        assert create.read_state().oi_mode == OIMode.FULL
        create.drive(0.1, 0.0)
        fake.set_cliff(left=True)
        state = read_until(create, lambda s: s.cliff_left)
        assert state.oi_mode == OIMode.FULL
        assert fake.wheel_speeds_mm_s() == (100.0, 100.0)


def test_unknown_mode_is_refused():
    with pytest.raises(ValueError):
        Create2Driver("/dev/null", mode="turbo")


def test_a_missing_port_is_a_disconnect(tmp_path):
    with pytest.raises(RobotDisconnected):
        Create2Driver(str(tmp_path / "no-such-port")).connect()


def test_a_silent_robot_fails_to_connect(fake):
    fake.stop_answering()
    create = Create2Driver(fake.port_path, connect_timeout_s=0.5)
    with pytest.raises(RobotNotAnswering):
        create.connect()
    create.shutdown()


# ---- odometry and driving -----------------------------------------------------------------

def test_one_second_straight_at_100_mm_s(fake, driver):
    before = driver.read_state()
    state = drive_for(driver, fake, 1.0, 0.1, 0.0)
    driven_s = drive_durations(fake)[-1]
    for wheel in ("encoder_left", "encoder_right"):
        counts = (getattr(state, wheel) - getattr(before, wheel)) % 65536
        assert 180 <= counts <= 300
        assert counts == pytest.approx(100.0 * driven_s / (math.pi * 72 / 508.8), abs=1.0)
    assert state.x_m == pytest.approx(0.1 * driven_s, abs=ODOMETRY_TOLERANCE_M)
    assert 0.08 < state.x_m < 0.13
    assert abs(state.y_m) < 1e-3 and abs(state.theta_rad) < 1e-3
    assert_odometry_matches(state, fake)


def test_turn_in_place_gives_the_right_angle(fake, driver):
    state = drive_for(driver, fake, 1.5, 0.0, 1.0)
    wheel_m_s = round(0.5 * CREATE2_WHEELBASE_M * 1.0 * 1000) / 1000  # what Drive Direct can carry
    expected = wrap_angle(2 * wheel_m_s / CREATE2_WHEELBASE_M * drive_durations(fake)[-1])
    assert abs(wrap_angle(state.theta_rad - expected)) < 0.01
    assert math.hypot(state.x_m, state.y_m) < 1e-3
    assert_odometry_matches(state, fake)


def test_odometry_starts_at_the_given_pose_and_follows_arcs(fake):
    fake.set_pose(1.0, 2.0, 0.5 * math.pi)
    with Create2Driver(fake.port_path, start_pose=(1.0, 2.0, 0.5 * math.pi)) as create:
        drive_for(create, fake, 0.6, 0.2, 0.0)
        state = drive_for(create, fake, 1.0, 0.15, -0.8)
        assert_odometry_matches(state, fake)
        assert state.y_m > 2.1


def test_wheel_order_and_limits(fake, driver, wait_until):
    assert driver.drive(0.0, 1.0) == (118, -118)  # counter-clockwise: right wheel forward
    assert wait_until(lambda: fake.wheel_speeds_mm_s() == (118.0, -118.0), TIMEOUT_S)
    assert driver.drive(1.0, 0.0) == (500, 500)
    right, left = driver.drive(0.5, 4.0)  # beyond the wheels: scaled, curvature kept
    assert right == 500 and left == round(500 * (0.5 - 0.47) / (0.5 + 0.47))
    assert driver.drive_wheels(100.7, -50.2) == (101, -50)  # floats are fine
    assert wait_until(lambda: fake.wheel_speeds_mm_s() == (101.0, -50.0), TIMEOUT_S)
    assert driver.drive_wheels(-900, 900) == (-500, 500)
    with pytest.raises(ValueError):
        driver.drive(float("nan"), 0.0)


def test_wheel_speeds_keep_the_turn_radius_when_scaled():
    right, left = wheel_speeds_mm_s(0.6, 3.0)
    assert max(abs(right), abs(left)) == pytest.approx(500.0)
    radius = 0.5 * (right + left) / ((right - left) / (CREATE2_WHEELBASE_M * 1000))
    assert radius == pytest.approx(0.6 / 3.0 * 1000)


# ---- sensors -------------------------------------------------------------------------------

@pytest.mark.parametrize(("left", "right"), [(True, False), (False, True), (True, True)])
def test_bumps_are_on_the_correct_sides(fake, driver, left, right):
    fake.set_bump(left=left, right=right)
    state = read_until(driver, lambda s: s.bump_left or s.bump_right)
    assert (state.bump_left, state.bump_right) == (left, right)
    assert state.oi_mode == OIMode.SAFE


def test_wheel_drops_and_cliffs_are_reported_per_side(fake):
    with Create2Driver(fake.port_path, mode="full") as create:
        fake.set_wheel_drop(right=True)
        fake.set_cliff(front_right=True, right=True)
        state = read_until(create, lambda s: s.any_wheel_drop and s.any_cliff)
        assert (state.wheel_drop_left, state.wheel_drop_right) == (False, True)
        cliffs = (state.cliff_left, state.cliff_front_left, state.cliff_front_right,
                  state.cliff_right)
        assert cliffs == (False, False, True, True)


def test_battery_state(fake, driver):
    state = driver.read_state()
    assert 13000 < state.voltage_mv < 16800
    assert state.current_ma < 0  # discharging
    assert state.capacity_mah == 2696
    assert state.battery_fraction == pytest.approx(fake.battery_fraction(), abs=0.01)
    assert 0.0 < state.battery_fraction <= 1.0


# ---- safety trips --------------------------------------------------------------------------

def test_cliff_in_safe_mode_stops_the_motors_and_reports_passive(fake, driver):
    driver.drive(0.2, 0.0)
    read_until(driver, lambda s: fake.wheel_speeds_mm_s() == (200.0, 200.0))
    fake.set_cliff(front_left=True)
    with pytest.raises(RobotTripped) as tripped:
        read_until(driver, lambda s: False)
    assert tripped.value.reason == "cliff"
    assert tripped.value.state.oi_mode == OIMode.PASSIVE
    assert tripped.value.state.cliff_front_left
    assert fake.wheel_speeds_mm_s() == (0.0, 0.0) and fake.mode == OIMode.PASSIVE
    driver.drive(0.2, 0.0)  # ignored in Passive
    with pytest.raises(RobotTripped):
        driver.read_state()
    assert fake.wheel_speeds_mm_s() == (0.0, 0.0)
    fake.set_cliff()
    assert driver.recover().oi_mode == OIMode.SAFE
    driver.drive(0.1, 0.0)
    read_until(driver, lambda s: fake.wheel_speeds_mm_s() == (100.0, 100.0))


def test_recover_refuses_while_a_wheel_still_hangs(fake):
    with Create2Driver(fake.port_path, connect_timeout_s=0.6) as create:
        fake.set_wheel_drop(left=True)
        with pytest.raises(RobotTripped) as tripped:
            read_until(create, lambda s: False)
        assert tripped.value.reason == "wheel drop"
        with pytest.raises(RobotTripped):
            create.recover()
        fake.set_wheel_drop()
        assert create.recover().oi_mode == OIMode.SAFE


# ---- fault injection -----------------------------------------------------------------------

def test_unsolicited_text_and_a_reset_banner_are_skipped(fake, driver):
    driver.drive(0.1, 0.1)
    for round_number in range(10):
        fake.inject_text(b"Charging: battery 85%\r\n", inside_next_frame=round_number % 2 == 1)
        fake.inject_text(RESET_BANNER)
        driver.read_state()
        driver.read_state()
    driver.stop()
    state = settle(driver, fake)
    assert driver.stats.skipped_bytes > 0
    assert_odometry_matches(state, fake)


def test_dropped_and_corrupted_bytes_are_survived(fake, driver):
    driver.drive(0.15, -0.3)
    for round_number in range(30):
        where = round_number * 7 % 40  # headers, lengths, ids, data and checksums alike
        if round_number % 2:
            fake.drop_output_bytes(1 + round_number % 5, after=where)
        else:
            fake.corrupt_output_bytes(1 + round_number % 3, after=where)
        driver.read_state()
        driver.read_state()
    driver.stop()
    state = settle(driver, fake)
    stats = driver.stats
    assert stats.checksum_errors > 0 and stats.skipped_bytes > 0
    assert stats.frames > 30
    assert_odometry_matches(state, fake)  # encoders are absolute: lost frames lose no motion


def test_a_robot_that_stops_answering_is_reported_and_picked_up_again(fake, driver):
    fake.stop_answering()
    with pytest.raises(RobotNotAnswering) as silent:
        read_until(driver, lambda s: False)
    assert silent.value.silent_s >= 1.0
    requests_while_silent = driver.stats.stream_requests
    assert requests_while_silent > 1  # it re-requested the stream before giving up
    fake.resume_answering()
    state = read_until(driver, lambda s: s.age_s < 0.1)
    assert state.oi_mode == OIMode.SAFE


def test_a_disconnect_is_reported_and_reconnect_keeps_the_pose(tmp_path):
    link = tmp_path / "create0"
    with FakeCreate2(link=link) as fake, Create2Driver(str(link)) as create:
        moved = drive_for(create, fake, 0.4, 0.2, 0.0)
        fake.disconnect()
        with pytest.raises(RobotDisconnected):
            read_until(create, lambda s: False)
        with pytest.raises(RobotDisconnected):
            create.reconnect()  # the device is gone
        fake.reconnect()
        state = create.reconnect()
        assert state.oi_mode == OIMode.SAFE
        assert state.x_m == pytest.approx(moved.x_m)
        again = drive_for(create, fake, 0.4, 0.2, 0.0)
        assert again.x_m > moved.x_m + 0.05
        assert_odometry_matches(again, fake)


def test_frames_lost_in_a_row_at_full_speed_lose_no_motion(fake, driver):
    """A loop that reads late (a loaded computer) finds frames before and after a run of lost
    ones in one read: the step across the gap is real encoder motion, as long as the wheels
    could roll it since the last accepted frame; forward and backward (the encoders wrap
    below 0)."""
    driver.read_state()
    for right_mm_s, left_mm_s in ((500, 500), (-500, -500), (500, -500), (-500, 480)):
        driver.drive_wheels(right_mm_s, left_mm_s)
        for _ in range(3):
            driver.read_state()
            fake.drop_output_bytes(8 * STREAM_FRAME_BYTES, after=3 * STREAM_FRAME_BYTES)
            time.sleep(0.4)  # the loop is late: 3 frames, 8 lost, then more, in one read
            driver.read_state()
    driver.stop()
    state = settle(driver, fake)
    assert driver.stats.odometry_rejects == 0
    assert_odometry_matches(state, fake)


def forged_frame(state, left_counts: int, right_counts: int) -> bytes:
    """A stream frame with a valid checksum that claims these encoder counts (a damaged frame
    whose checksum still adds up), everything else as in `state`."""
    values = dict.fromkeys(STREAM_PACKETS, 0)
    values[Packet.OI_MODE] = int(state.oi_mode)
    values[Packet.BATTERY_CHARGE_MAH] = state.charge_mah
    values[Packet.BATTERY_CAPACITY_MAH] = state.capacity_mah
    values[Packet.LEFT_ENCODER_COUNTS] = left_counts % 65536
    values[Packet.RIGHT_ENCODER_COUNTS] = right_counts % 65536
    return oi.encode_stream_frame(STREAM_PACKETS, values)


def test_a_damaged_frame_that_passes_the_checksum_is_still_rejected(fake, driver):
    driver.drive_wheels(500, 500)
    forged = 0
    # 0.45 to 1.3 m: more than the wheels roll while the loop sleeps (a jump they could roll
    # in that time cannot be told from motion by any bound)
    for jump in (1000, -1000, 2000, -3000):
        for late in (False, True):
            state = driver.read_state()
            if late:  # after frames lost in a row, where the bound is widest
                fake.drop_output_bytes(8 * STREAM_FRAME_BYTES, after=STREAM_FRAME_BYTES)
                time.sleep(0.2)
            left, right = fake.encoder_counts()
            fake.inject_text(forged_frame(state, left + jump, right))
            forged += 1
            driver.read_state()
    driver.stop()
    state = settle(driver, fake)
    assert driver.stats.odometry_rejects == forged
    assert_odometry_matches(state, fake)


# ---- shutdown and signals ------------------------------------------------------------------

def test_shutdown_stops_and_leaves_passive_not_off(fake, wait_until):
    create = Create2Driver(fake.port_path)
    create.connect()
    create.drive(0.2, 0.0)
    create.shutdown()
    assert wait_until(lambda: fake.mode == OIMode.PASSIVE, TIMEOUT_S)
    assert fake.wheel_speeds_mm_s() == (0.0, 0.0)
    assert not create.connected
    create.shutdown()  # twice is fine
    with pytest.raises(RobotDisconnected):
        create.read_state()
    logged = len(fake.command_log())
    del create
    gc.collect()
    time.sleep(0.1)
    assert len(fake.command_log()) == logged  # no destructor traffic
    assert Opcode.STOP not in {c.opcode for c in fake.command_log()}


def test_shutdown_on_a_dead_link_still_closes(fake):
    create = Create2Driver(fake.port_path)
    create.connect()
    fake.disconnect()
    create.shutdown()
    assert not create.connected


_AGENT = textwrap.dedent(
    """
    import sys
    from eventstl.drivers.create2 import Create2Driver
    from eventstl.signals import Termination
    with Termination() as stop, Create2Driver(sys.argv[1]) as robot:
        robot.drive(0.1, 0.0)
        print("driving", flush=True)
        while not stop.requested.is_set():
            robot.read_state()
            robot.drive(0.1, 0.0)
    """
)


@pytest.mark.parametrize("stop_signal", [signal.SIGTERM, signal.SIGINT])
def test_a_signal_stops_the_wheels_and_leaves_passive(fake, wait_until, stop_signal):
    agent = subprocess.Popen(
        [sys.executable, "-c", _AGENT, fake.port_path],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )
    try:
        assert agent.stdout.readline().strip() == "driving"
        assert wait_until(lambda: fake.wheel_speeds_mm_s() == (100.0, 100.0), TIMEOUT_S)
        agent.send_signal(stop_signal)
        assert agent.wait(TIMEOUT_S) == 0  # the loop ended at a tick and the driver closed
    finally:
        if agent.poll() is None:
            agent.kill()
    assert "Traceback" not in agent.stderr.read()
    assert wait_until(lambda: fake.mode == OIMode.PASSIVE, TIMEOUT_S)
    assert fake.wheel_speeds_mm_s() == (0.0, 0.0)
    assert os.path.exists(fake.port_path)


def test_a_robot_left_in_passive_falls_asleep_is_reported_asleep_and_wakes_on_brc():
    with FakeCreate2(sleep_after_s=1.0) as fake:
        create = Create2Driver(fake.port_path, not_answering_after_s=0.3, connect_timeout_s=0.6,
                               sleep_after_s=1.0)
        create.connect()
        try:
            fake.set_wheel_drop(left=True)  # lifted: Safe mode drops to Passive
            deadline = time.monotonic() + TIMEOUT_S
            asleep = None
            while asleep is None and time.monotonic() < deadline:
                try:
                    create.read_state()
                except RobotTripped:
                    continue
                except RobotAsleep as error:
                    asleep = error
            assert asleep is not None and fake.asleep
            assert "it is asleep (in Passive mode for" in str(asleep)
            assert "press its Clean button, or pulse its BRC pin" in str(asleep)
            fake.set_wheel_drop()
            with pytest.raises(RobotAsleep):
                create.reconnect()  # it still ignores the port
            fake.pulse_brc()
            assert create.reconnect().oi_mode == OIMode.SAFE
        finally:
            create.shutdown()


def test_brc_pulses_keep_a_tripped_robot_in_passive_awake_past_its_sleep_time():
    sleep_s = 1.5
    with FakeCreate2(sleep_after_s=sleep_s) as fake:
        create = Create2Driver(fake.port_path, not_answering_after_s=0.3, connect_timeout_s=1.0,
                               sleep_after_s=sleep_s, brc=fake.set_brc)
        create.connect()
        try:
            fake.set_wheel_drop(left=True)  # lifted: Safe mode drops to Passive, for 3 sleeps
            until = time.monotonic() + 3 * sleep_s
            while time.monotonic() < until:
                with pytest.raises(RobotTripped):
                    create.read_state()  # never RobotNotAnswering: it keeps answering
                assert not fake.asleep
                time.sleep(0.02)
            assert create.brc_pulses >= 3
            fake.set_wheel_drop()
            assert create.recover().oi_mode == OIMode.SAFE
        finally:
            create.shutdown()


def test_brc_wakes_a_robot_that_fell_asleep_before_the_driver_connected(wait_until):
    with FakeCreate2(sleep_after_s=0.5) as fake:
        with Create2Driver(fake.port_path):
            pass  # leaves it in Passive, where it falls asleep
        assert wait_until(lambda: fake.asleep, TIMEOUT_S)
        create = Create2Driver(fake.port_path, connect_timeout_s=3.0, sleep_after_s=0.5,
                               brc=fake.set_brc)
        try:
            assert create.connect().oi_mode == OIMode.SAFE
            assert create.brc_pulses == 1 and not fake.asleep
        finally:
            create.shutdown()


@pytest.mark.parametrize("line", [BrcLine.RTS, BrcLine.DTR])
def test_a_brc_line_the_port_cannot_drive_is_a_clear_error(line):
    with FakeCreate2() as fake:
        create = Create2Driver(fake.port_path, brc=line)
        try:
            with pytest.raises(BrcUnavailable, match=f"cannot drive BRC through "
                                                     f"{line.value.upper()} on {fake.port_path}"):
                create.connect()
        finally:
            create.shutdown()


def test_robot_with_a_brc_line_its_port_lacks_exits_2(capsys):
    with FakeCreate2() as fake:
        assert main(["robot", "r1", "--port", fake.port_path, "--brc", "dtr"]) == 2
        assert fake.wheel_speeds_mm_s() == (0.0, 0.0)
    err = capsys.readouterr().err
    assert f"{fake.port_path}: error: --brc dtr: cannot drive BRC through DTR" in err
    assert "Traceback" not in err

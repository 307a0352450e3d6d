"""The simulated Create 2's robot model, in virtual time (no pty, no clock)."""

from __future__ import annotations

import math

import pytest

from eventstl.drivers import oi
from eventstl.drivers.oi import OIMode, Opcode
from eventstl.drivers.sim_create2 import RESET_BANNER, SimulatedCreate2
from eventstl.geometry import CREATE2_MM_PER_COUNT, CREATE2_WHEELBASE_M


def command(opcode: int, *data: int) -> bytes:
    return oi.encode_command(opcode, *data)


def drive_direct(right: int, left: int) -> bytes:
    return command(Opcode.DRIVE_DIRECT, *oi.int16_bytes(right), *oi.int16_bytes(left))


def drive(velocity: int, radius: int) -> bytes:
    radius_bytes = (radius & 0xFFFF).to_bytes(2, "big")
    return command(Opcode.DRIVE, *oi.int16_bytes(velocity), *radius_bytes)


def sensor(robot: SimulatedCreate2, packet_id: int, now: float) -> dict[int, int]:
    reply = robot.receive(command(Opcode.SENSORS, packet_id), now)
    return oi.decode_packets([packet_id], reply)


def in_mode(mode: OIMode, now: float = 0.0, **options) -> SimulatedCreate2:
    robot = SimulatedCreate2(now=now, **options)
    robot.receive(command(Opcode.START), now)
    if mode == OIMode.SAFE:
        robot.receive(command(Opcode.SAFE), now)
    elif mode == OIMode.FULL:
        robot.receive(command(Opcode.FULL), now)
    return robot


# ---- modes ---------------------------------------------------------------------------------

def test_starts_off_and_ignores_everything_but_start():
    robot = SimulatedCreate2()
    assert robot.mode == OIMode.OFF
    assert robot.receive(command(Opcode.SAFE) + command(Opcode.SENSORS, 35), 0.0) == b""
    assert robot.mode == OIMode.OFF
    robot.receive(command(Opcode.START), 0.0)
    assert robot.mode == OIMode.PASSIVE
    assert robot.stats.ignored_commands == 2


@pytest.mark.parametrize(
    ("opcode", "mode_after"),
    [
        (Opcode.SAFE, OIMode.SAFE),
        (Opcode.FULL, OIMode.FULL),
        (Opcode.START, OIMode.PASSIVE),
        (Opcode.POWER, OIMode.PASSIVE),
        (Opcode.SEEK_DOCK, OIMode.PASSIVE),
        (Opcode.STOP, OIMode.OFF),
        (Opcode.RESET, OIMode.OFF),
    ],
)
def test_mode_transitions_from_full(opcode, mode_after):
    robot = in_mode(OIMode.FULL)
    robot.receive(drive_direct(100, 100), 0.0)
    robot.receive(command(opcode), 0.1)
    assert robot.mode == mode_after
    driving = robot.wheel_speeds_mm_s() != (0.0, 0.0)
    assert driving == (mode_after in (OIMode.SAFE, OIMode.FULL))


def test_oi_mode_packet_reports_the_mode():
    robot = in_mode(OIMode.PASSIVE)
    assert sensor(robot, 35, 0.0) == {35: 1}
    robot.receive(command(Opcode.SAFE), 0.0)
    assert sensor(robot, 35, 0.0) == {35: 2}
    robot.receive(command(Opcode.FULL), 0.0)
    assert sensor(robot, 35, 0.0) == {35: 3}


def test_actuator_commands_need_safe_or_full():
    robot = in_mode(OIMode.PASSIVE)
    robot.receive(drive_direct(200, 200) + command(Opcode.DIGIT_LEDS_ASCII, 72, 73, 33, 32), 0.0)
    assert robot.wheel_speeds_mm_s() == (0.0, 0.0)
    assert robot.digits == "    "
    robot.receive(command(Opcode.SAFE) + command(Opcode.DIGIT_LEDS_ASCII, 72, 73, 33, 32), 0.0)
    assert robot.digits == "HI! "


def test_reset_prints_its_banner_and_zeroes_the_encoders():
    robot = in_mode(OIMode.FULL)
    robot.receive(drive_direct(100, 100), 0.0)
    robot.receive(drive_direct(0, 0), 1.0)
    assert robot.encoder_counts() != (0, 0)
    assert robot.receive(command(Opcode.RESET), 1.0) == RESET_BANNER
    assert robot.mode == OIMode.OFF and robot.encoder_counts() == (0, 0)


def test_songs_store_in_passive_and_play_only_in_safe():
    robot = in_mode(OIMode.PASSIVE)
    robot.receive(command(Opcode.SONG, 1, 2, 60, 32, 64, 32), 0.0)  # 1 s long
    robot.receive(command(Opcode.PLAY, 1), 0.0)
    assert sensor(robot, 37, 0.1) == {37: 0}
    robot.receive(command(Opcode.SAFE) + command(Opcode.PLAY, 1), 0.2)
    assert sensor(robot, 5, 0.5)[37] == 1
    assert sensor(robot, 37, 1.3) == {37: 0}


# ---- driving -------------------------------------------------------------------------------

def test_drive_direct_is_right_wheel_first_and_clamped():
    robot = in_mode(OIMode.SAFE)
    robot.receive(drive_direct(120, -80), 0.0)
    assert robot.wheel_speeds_mm_s() == (120.0, -80.0)
    assert sensor(robot, 41, 0.0) == {41: 120} and sensor(robot, 42, 0.0) == {42: -80}
    robot.receive(drive_direct(900, -700), 0.0)
    assert robot.wheel_speeds_mm_s() == (500.0, -500.0)


@pytest.mark.parametrize(
    ("velocity", "radius", "right", "left"),
    [
        (200, -32768, 200.0, 200.0),  # 0x8000 straight
        (200, 32767, 200.0, 200.0),  # 0x7FFF straight
        (150, 1, 150.0, -150.0),  # counter-clockwise in place
        (150, -1, -150.0, 150.0),  # clockwise in place
        (700, -32768, 500.0, 500.0),  # velocity clamped
    ],
)
def test_drive_radius_specials(velocity, radius, right, left):
    robot = in_mode(OIMode.SAFE)
    robot.receive(drive(velocity, radius), 0.0)
    assert robot.wheel_speeds_mm_s() == pytest.approx((right, left))


def test_drive_on_a_radius_turns_about_that_radius():
    robot = in_mode(OIMode.FULL)
    robot.receive(drive(200, 500), 0.0)
    right, left = robot.wheel_speeds_mm_s()
    assert 0.5 * (right + left) == pytest.approx(200.0)
    turn_rate = (right - left) / (CREATE2_WHEELBASE_M * 1000)
    assert 0.5 * (right + left) / turn_rate == pytest.approx(500.0)
    robot.receive(drive(500, 20), 0.0)  # tighter than the wheels allow: scaled to 500 mm/s max
    right, left = robot.wheel_speeds_mm_s()
    assert max(abs(right), abs(left)) == pytest.approx(500.0)
    assert (right + left) / (right - left) * CREATE2_WHEELBASE_M * 500 == pytest.approx(20.0)


def test_one_second_at_100_mm_s_rolls_225_counts_and_10_cm():
    robot = in_mode(OIMode.SAFE, now=5.0)
    robot.receive(drive_direct(100, 100), 5.0)
    robot.receive(drive_direct(0, 0), 6.0)
    left, right = robot.encoder_counts()
    assert left == right == math.floor(100.0 / CREATE2_MM_PER_COUNT)  # 224.9 counts
    x, y, theta = robot.pose()
    assert (x, y, theta) == pytest.approx((0.1, 0.0, 0.0), abs=1e-9)


def test_turn_in_place_turns_the_right_angle():
    robot = in_mode(OIMode.SAFE)
    speed = 100.0
    robot.receive(drive_direct(100, -100), 0.0)
    robot.advance(1.5)
    expected = 2 * speed / 1000 * 1.5 / CREATE2_WHEELBASE_M  # rad, counter-clockwise
    x, y, theta = robot.pose()
    assert theta == pytest.approx(expected - 2 * math.pi if expected > math.pi else expected)
    assert math.hypot(x, y) < 1e-9


def test_arc_ends_where_geometry_says():
    robot = in_mode(OIMode.FULL)
    robot.receive(drive(200, 500), 0.0)
    duration = 0.5 * math.pi * 0.5 / 0.2  # a quarter circle of radius 0.5 m at 0.2 m/s
    robot.advance(duration)
    assert robot.pose() == pytest.approx((0.5, 0.5, 0.5 * math.pi), abs=1e-6)


def test_encoders_wrap_at_16_bits_and_count_backwards():
    robot = in_mode(OIMode.FULL)
    robot.receive(drive_direct(-500, -500), 0.0)
    robot.advance(0.1)
    left, right = robot.encoder_counts()
    assert left == right == 65536 + math.floor(-50.0 / CREATE2_MM_PER_COUNT)
    robot.receive(drive_direct(500, 500), 0.1)
    robot.advance(0.1 + 200.0)  # 100 m: 224,900 counts, several wraps
    left, _ = robot.encoder_counts()
    assert left == math.floor((-50.0 + 100_000.0) / CREATE2_MM_PER_COUNT) % 65536


def test_distance_and_angle_are_since_the_last_read():
    robot = in_mode(OIMode.SAFE)
    robot.receive(drive_direct(100, 100), 0.0)
    first = sensor(robot, 2, 0.5)  # group 2: packets 17-20
    second = sensor(robot, 2, 1.0)
    assert first[19] == 50 and second[19] == 50
    robot.receive(drive_direct(100, -100), 1.0)
    turned = sensor(robot, 20, 2.0)[20] + sensor(robot, 20, 3.0)[20]
    assert turned == round(math.degrees(2 * 200 / (CREATE2_WHEELBASE_M * 1000)))


def test_speed_quantisation_rounds_to_the_step():
    robot = in_mode(OIMode.SAFE, speed_step_mm_s=28.5)
    robot.receive(drive_direct(100, 10), 0.0)
    assert robot.wheel_speeds_mm_s() == pytest.approx((114.0, 0.0))


def test_slip_moves_the_body_less_than_the_encoders_count():
    robot = in_mode(OIMode.SAFE, slip_fraction=0.2)
    robot.receive(drive_direct(100, 100), 0.0)
    robot.advance(1.0)
    assert robot.pose()[0] == pytest.approx(0.08)
    assert robot.encoder_counts()[0] == math.floor(100.0 / CREATE2_MM_PER_COUNT)


def test_speed_noise_is_seeded():
    def run(seed: int) -> tuple[float, float, float]:
        robot = in_mode(OIMode.SAFE, seed=seed, speed_noise_mm_s=20.0)
        robot.receive(drive_direct(200, 200), 0.0)
        robot.advance(2.0)
        return robot.pose()

    assert run(3) == run(3)
    assert run(3) != run(4)
    assert abs(run(3)[0] - 0.4) < 0.05


def test_battery_drains_faster_when_driving():
    idle = in_mode(OIMode.SAFE)
    moving = in_mode(OIMode.SAFE)
    moving.receive(drive_direct(300, 300), 0.0)
    idle.advance(600.0)
    moving.advance(600.0)
    assert moving.battery_fraction() < idle.battery_fraction() < 0.9
    battery = sensor(moving, 3, 600.0)  # group 3: packets 21-26
    assert battery[23] < -500 and battery[26] == 2696
    assert 13000 < battery[22] < 16800


# ---- safety --------------------------------------------------------------------------------

def test_cliff_while_driving_forward_trips_safe_mode():
    robot = in_mode(OIMode.SAFE)
    robot.receive(drive_direct(200, 200), 0.0)
    robot.advance(0.5)
    robot.set_cliff(front_right=True)
    assert robot.mode == OIMode.PASSIVE
    assert robot.wheel_speeds_mm_s() == (0.0, 0.0)
    assert robot.last_trip == "cliff"
    assert sensor(robot, 11, 0.6) == {11: 1}


def test_cliff_while_standing_still_trips_only_when_driving_forward():
    robot = in_mode(OIMode.SAFE)
    robot.set_cliff(left=True)
    assert robot.mode == OIMode.SAFE
    robot.receive(drive_direct(-100, -100), 0.0)  # backing away on a straight line is allowed
    assert robot.mode == OIMode.SAFE
    robot.receive(drive_direct(100, 100), 0.5)
    assert robot.mode == OIMode.PASSIVE and robot.wheel_speeds_mm_s() == (0.0, 0.0)


def test_wheel_drop_trips_safe_mode_even_at_rest_but_not_full_mode():
    safe = in_mode(OIMode.SAFE)
    safe.set_wheel_drop(left=True)
    assert safe.mode == OIMode.PASSIVE and safe.last_trip == "wheel drop"
    assert sensor(safe, 7, 0.0) == {7: oi.WHEEL_DROP_LEFT}
    full = in_mode(OIMode.FULL)
    full.receive(drive_direct(100, 100), 0.0)
    full.set_wheel_drop(right=True)
    full.set_cliff(left=True)
    assert full.mode == OIMode.FULL and full.wheel_speeds_mm_s() == (100.0, 100.0)


def test_bump_is_reported_on_the_right_side_and_changes_no_mode():
    robot = in_mode(OIMode.SAFE)
    robot.receive(drive_direct(100, 100), 0.0)
    robot.set_bump(left=True)
    assert robot.mode == OIMode.SAFE and robot.wheel_speeds_mm_s() == (100.0, 100.0)
    assert sensor(robot, 7, 0.1) == {7: oi.BUMP_LEFT}


# ---- sensors and stream --------------------------------------------------------------------

def test_query_list_answers_packets_back_to_back_and_skips_unknown_ids():
    robot = in_mode(OIMode.SAFE)
    reply = robot.receive(command(Opcode.QUERY_LIST, 4, 35, 99, 43, 101), 0.0)
    assert len(reply) == 1 + 2 + 28


def test_group_100_is_80_bytes():
    robot = in_mode(OIMode.PASSIVE)
    assert len(robot.receive(command(Opcode.SENSORS, 100), 0.0)) == 80


def test_stream_sends_one_frame_every_15_ms_and_pauses():
    robot = in_mode(OIMode.SAFE, now=10.0)
    robot.receive(command(Opcode.STREAM, 2, 35, 43), 10.0)
    decoder = oi.StreamDecoder([35, 43])
    frames = []
    for step in range(301):  # 1 ms ticks, half a millisecond off the frame times
        frames += decoder.feed(robot.tick(10.0 + (step + 0.5) * 0.001))
    assert len(frames) == 21  # at 0, 15, ..., 300 ms
    assert all(frame[35] == 2 for frame in frames)
    robot.receive(command(Opcode.PAUSE_RESUME_STREAM, 0), 10.31)
    assert all(robot.tick(10.31 + 0.01 * k) == b"" for k in range(10))
    robot.receive(command(Opcode.PAUSE_RESUME_STREAM, 1), 10.5)
    assert decoder.feed(robot.tick(10.5)) != []
    robot.receive(command(Opcode.STOP), 10.6)
    assert robot.tick(11.0) == b"" and robot.next_frame_time() == math.inf


def test_a_late_tick_sends_one_frame_not_a_burst():
    robot = in_mode(OIMode.SAFE)
    robot.receive(command(Opcode.STREAM, 1, 35), 0.0)
    assert robot.tick(0.0) != b""
    assert len(robot.tick(1.0)) == oi.stream_frame_body_size([35]) + 3
    assert robot.tick(1.001) == b""
    assert robot.next_frame_time() == pytest.approx(1.015)


def test_unknown_opcodes_are_counted_not_fatal():
    robot = in_mode(OIMode.SAFE)
    reply = robot.receive(bytes([0, 99, 200, 255]) + command(Opcode.SENSORS, 35), 0.0)
    assert reply == bytes([2])
    assert robot.stats.unknown_opcodes == 4


def test_drive_pwm_and_leds():
    robot = in_mode(OIMode.FULL)
    robot.receive(command(Opcode.DRIVE_PWM, *oi.int16_bytes(255), *oi.int16_bytes(-51)), 0.0)
    assert robot.wheel_speeds_mm_s() == pytest.approx((500.0, -100.0))
    robot.receive(command(Opcode.LEDS, 0x08, 255, 128), 0.0)
    assert robot.leds == (0x08, 255, 128)
    robot.receive(command(Opcode.DIGIT_LEDS_ASCII, 0x41, 0x7F, 0x31, 0x20), 0.0)
    assert robot.digits == "A 1 "  # unprintable codes show as blanks


def test_stream_of_a_group_carries_its_members():
    robot = in_mode(OIMode.PASSIVE)
    robot.receive(command(Opcode.STREAM, 2, 101, 5), 0.0)
    (frame,) = oi.StreamDecoder([101, 5]).feed(robot.tick(0.0))
    assert set(frame) == set(oi.GROUPS[101]) | set(oi.GROUPS[5])
    assert frame[38] == 2  # packet 38: how many packets are streaming


# ---- sleep -----------------------------------------------------------------------------------

def test_five_minutes_in_passive_put_it_to_sleep_and_it_then_ignores_the_port():
    robot = in_mode(OIMode.PASSIVE)
    robot.receive(command(Opcode.STREAM, 1, 35), 0.0)
    assert robot.tick(0.0)
    robot.receive(command(Opcode.START), oi.PASSIVE_SLEEP_S - 1.0)  # no BRC: no new count
    assert not robot.asleep and robot.tick(oi.PASSIVE_SLEEP_S - 0.5)
    assert robot.tick(oi.PASSIVE_SLEEP_S) == b""
    assert robot.asleep
    assert robot.receive(command(Opcode.SENSORS, 35), oi.PASSIVE_SLEEP_S + 1.0) == b""
    robot.receive(command(Opcode.SAFE), oi.PASSIVE_SLEEP_S + 1.0)
    assert robot.mode == OIMode.PASSIVE and robot.tick(oi.PASSIVE_SLEEP_S + 2.0) == b""


def test_a_brc_pulse_wakes_it_and_restarts_the_count():
    robot = in_mode(OIMode.PASSIVE, sleep_after_s=10.0)
    robot.pulse_brc(8.0)
    robot.advance(17.0)
    assert not robot.asleep  # 9 s since the pulse
    robot.advance(18.0)
    assert robot.asleep
    robot.pulse_brc(20.0)
    assert not robot.asleep
    assert sensor(robot, 35, 20.0) == {35: OIMode.PASSIVE}
    robot.receive(command(Opcode.SAFE), 21.0)
    robot.advance(1000.0)
    assert robot.mode == OIMode.SAFE and not robot.asleep  # Safe never sleeps


def test_a_safe_mode_trip_starts_the_count():
    robot = in_mode(OIMode.SAFE, sleep_after_s=10.0)
    robot.advance(100.0)
    robot.set_wheel_drop(left=True)
    robot.advance(101.0)
    assert robot.mode == OIMode.PASSIVE and not robot.asleep
    robot.advance(111.0)
    assert robot.asleep


def test_safe_is_refused_while_a_wheel_hangs_and_the_count_runs_on():
    robot = in_mode(OIMode.SAFE, sleep_after_s=10.0)
    robot.advance(100.0)
    robot.set_wheel_drop(right=True)
    for t in (102.0, 105.0, 109.0):
        robot.receive(command(Opcode.SAFE), t)
        assert robot.mode == OIMode.PASSIVE and not robot.asleep
    robot.advance(110.0)
    assert robot.asleep  # ten seconds after the trip, the refused Safe commands no matter


def test_a_robot_standing_at_a_cliff_re_enters_safe_and_stays_awake():
    robot = in_mode(OIMode.SAFE, sleep_after_s=10.0)
    robot.receive(drive_direct(200, 200), 100.0)
    robot.set_cliff(front_left=True)
    assert robot.mode == OIMode.PASSIVE and robot.last_trip == "cliff"
    robot.receive(command(Opcode.SAFE), 101.0)
    robot.advance(200.0)
    assert robot.mode == OIMode.SAFE and not robot.asleep
    robot.receive(drive_direct(200, 200), 200.0)  # toward the cliff again: tripped again
    assert robot.mode == OIMode.PASSIVE and robot.wheel_speeds_mm_s() == (0.0, 0.0)


def test_motor_lag_spins_the_wheels_up_gradually():
    robot = in_mode(OIMode.SAFE, motor_lag_s=0.2)
    robot.receive(drive_direct(200, 200), 0.0)
    robot.advance(0.2)
    right, left = robot.wheel_speeds_mm_s()
    assert right == pytest.approx(200.0 * (1.0 - math.exp(-1.0)), rel=0.02) and left == right
    robot.advance(3.0)
    assert robot.wheel_speeds_mm_s() == (200.0, 200.0)


def test_acceleration_limit_ramps_the_speed():
    robot = in_mode(OIMode.SAFE, accel_limit_mm_s2=500.0)
    robot.receive(drive_direct(400, 400), 0.0)
    robot.advance(0.4)
    assert robot.wheel_speeds_mm_s() == pytest.approx((200.0, 200.0))
    assert robot.pose()[0] == pytest.approx(0.5 * 0.5 * 0.4**2, abs=1e-3)
    assert robot.encoder_counts()[0] == pytest.approx(40.0 / CREATE2_MM_PER_COUNT, abs=2)


def test_turn_scale_turns_the_body_less_than_the_wheels_say():
    robot = in_mode(OIMode.SAFE, turn_scale=360.0 / 420.0)
    quarter_s = (math.pi / 2) * (CREATE2_WHEELBASE_M * 1000.0 / 2) / 100.0
    robot.receive(drive_direct(100, -100), 0.0)
    robot.advance(quarter_s)
    assert robot.pose()[2] == pytest.approx(math.pi / 2 * 360.0 / 420.0)


def test_frames_can_come_unevenly_spaced():
    robot = in_mode(OIMode.SAFE, seed=1, frame_spacing_s=(0.003, 0.08))
    robot.receive(command(Opcode.STREAM, 1, 7), 0.0)
    times, now = [], 0.0
    while now < 5.0:
        if robot.tick(now):
            times.append(now)
        now += 0.001
    spacing = [b - a for a, b in zip(times, times[1:], strict=False)]
    assert min(spacing) < 0.01 and max(spacing) > 0.06
    assert 0.035 < sum(spacing) / len(spacing) < 0.05  # uniform on [3, 80] ms: mean 41.5 ms

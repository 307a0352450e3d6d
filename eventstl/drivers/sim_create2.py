"""The robot behind a simulated Create 2's Open Interface: modes, drive commands, kinematics,
encoders, battery, sensor packets and the sensor stream.

Pure model with no I/O and no clock of its own: the caller passes the time (s, any monotonic base)
to every call that lets time pass, so the same model runs in real time behind a pty
(`fake_create.FakeCreate2`) or in virtual time in a test or a fast simulator. Not thread-safe;
the pty server serialises access.
"""

from __future__ import annotations

import math
import random
from collections import deque
from collections.abc import Callable, Iterable
from dataclasses import dataclass

from eventstl.drivers import oi
from eventstl.drivers.odometry import Pose, arc_step
from eventstl.drivers.oi import OICommand, OIMode, Opcode, Packet
from eventstl.geometry import (
    CREATE2_BODY_RADIUS_M,
    CREATE2_MAX_DRIVE_RADIUS_MM,
    CREATE2_MAX_WHEEL_SPEED_MM_S,
    CREATE2_MM_PER_COUNT,
    CREATE2_WHEELBASE_M,
    wrap_angle,
)

WHEELBASE_MM = CREATE2_WHEELBASE_M * 1000.0
ROBOT_RADIUS_MM = CREATE2_BODY_RADIUS_M * 1000.0
MOTOR_PERIOD_S = oi.STREAM_PERIOD_S  # speed noise is redrawn on this grid
MOTOR_STEP_S = 0.005  # wheels that lag their command are integrated at most this long a step
# Battery drain, an assumption rather than a measurement (replace with your robot's packet 23
# readings): the electronics draw IDLE_CURRENT_MA, each wheel motor a current proportional to
# its speed (1.2 mA per mm/s: 600 mA at the 500 mm/s top speed).
IDLE_CURRENT_MA = 180.0
MOTOR_CURRENT_MA_PER_MM_S = 1.2  # per wheel
BATTERY_CAPACITY_MAH = 2696.0  # packet 26 of the simulated robot
BATTERY_EMPTY_MV = 13000.0
BATTERY_FULL_MV = 16800.0
BATTERY_RESISTANCE_OHM = 0.15
CLIFF_SIGNAL_FLOOR = 2600
CLIFF_SIGNAL_DROP = 12
TEMPERATURE_C = 25
RESET_BANNER = (
    b"bl-start\r\nSTR730\r\nbootloader id: #x4718 0000 (eventstl simulated Create 2)\r\n"
    b"battery-current-zero 252\r\n2016-01-01-0000-L   \r\n"
)
COMMAND_LOG_LENGTH = 2000
_REQUESTED_PACKETS = (Packet.REQUESTED_VELOCITY_MM_S, Packet.REQUESTED_RADIUS_MM,
                      Packet.REQUESTED_RIGHT_VELOCITY_MM_S, Packet.REQUESTED_LEFT_VELOCITY_MM_S)
"""What the last drive command asked for, reported back as sent (zeroed by a halt)."""
_CLIFF_PACKETS = (
    (Packet.CLIFF_LEFT, Packet.CLIFF_LEFT_SIGNAL),
    (Packet.CLIFF_FRONT_LEFT, Packet.CLIFF_FRONT_LEFT_SIGNAL),
    (Packet.CLIFF_FRONT_RIGHT, Packet.CLIFF_FRONT_RIGHT_SIGNAL),
    (Packet.CLIFF_RIGHT, Packet.CLIFF_RIGHT_SIGNAL),
)
"""(flag, signal) packets of the left, front-left, front-right and right cliff sensors."""


@dataclass(frozen=True)
class LoggedCommand:
    """A command the robot received: when (s), what, and whether its mode allowed it."""

    t: float
    opcode: int
    data: bytes
    honoured: bool


@dataclass(frozen=True)
class SimStats:
    """Counters of what the simulated robot saw and did."""

    commands: int
    ignored_commands: int
    unknown_opcodes: int
    malformed_commands: int
    frames_sent: int
    safety_trips: int


class SimulatedCreate2:
    """A Create 2 as the OI shows it. Feed command bytes with receive(), collect stream frames with
    tick(), and read or change the physical world through the accessors (after advance(now)).
    Commands with nothing to simulate (Baud, Motors, Buttons, Schedule, ...) are accepted and
    have no effect; the cleaning and docking behaviours only change the mode to Passive.

    Sleep: in Passive mode for sleep_after_s (the OI's five minutes) without a BRC pulse
    (pulse_brc()), the robot falls asleep: no stream, every byte ignored, until pulse_brc().
    Entering Passive (a Safe-mode trip too) starts the count; Safe and Full never sleep. Safe
    mode is refused while a wheel drop is sensed (the OI trips on one at once), and that
    refusal does not restart the count; a cliff trips Safe mode only while driving toward it,
    so a robot standing at one re-enters Safe (and stays awake).

    Kinematics: the wheels turn at the commanded speeds (optionally quantised to
    speed_step_mm_s, e.g. 28.5 to mimic the firmware's speed controller); the ground moves by
    (1 - slip_fraction) of that plus Gaussian speed noise (std speed_noise_mm_s, redrawn every
    15 ms, seeded by seed), and turns turn_scale of what the wheels imply (a Create 2 whose
    odometry reads 420 degrees for a true 360 has turn_scale 360/420), each wheel's ground
    travel further scaled by wheel_scales (right, left); the encoders count the wheel turns.
    Stream frames come every 15 ms, or spaced uniformly in frame_spacing_s (shortest,
    longest) as some robots measure. With motor_lag_s (first-order time constant, s) or
    accel_limit_mm_s2 the wheels follow the commanded speeds instead of jumping to them.
    Default: exact and noiseless.
    """

    def __init__(
        self,
        start_pose: Pose = (0.0, 0.0, 0.0),
        now: float = 0.0,
        *,
        seed: int | None = None,
        slip_fraction: float = 0.0,
        speed_noise_mm_s: float = 0.0,
        speed_step_mm_s: float = 0.0,
        motor_lag_s: float = 0.0,
        accel_limit_mm_s2: float = 0.0,
        turn_scale: float = 1.0,
        wheel_scales: tuple[float, float] = (1.0, 1.0),
        frame_spacing_s: tuple[float, float] = (oi.STREAM_PERIOD_S, oi.STREAM_PERIOD_S),
        battery_fraction: float = 0.9,
        battery_capacity_mah: float = BATTERY_CAPACITY_MAH,
        sleep_after_s: float = oi.PASSIVE_SLEEP_S,
    ) -> None:
        if not 0.0 <= slip_fraction < 1.0:
            raise ValueError("slip_fraction must be in [0, 1)")
        if speed_noise_mm_s < 0.0 or speed_step_mm_s < 0.0:
            raise ValueError("speed noise and speed step must be >= 0")
        if motor_lag_s < 0.0 or accel_limit_mm_s2 < 0.0 or not turn_scale > 0.0:
            raise ValueError("motor lag and acceleration limit must be >= 0, turn_scale > 0")
        self._motor_lag_s = motor_lag_s
        self._accel_limit_mm_s2 = accel_limit_mm_s2
        self._ground_wheelbase_m = CREATE2_WHEELBASE_M / turn_scale
        self._wheel_scales = (float(wheel_scales[0]), float(wheel_scales[1]))
        if not 0.0 < frame_spacing_s[0] <= frame_spacing_s[1]:
            raise ValueError("frame spacing must be (shortest, longest) s, 0 < shortest")
        self._frame_spacing_s = (float(frame_spacing_s[0]), float(frame_spacing_s[1]))
        self._target_mm_s = (0.0, 0.0)  # (right, left) the speed controller aims for
        self._time = float(now)
        self._pose: Pose = (float(start_pose[0]), float(start_pose[1]), wrap_angle(start_pose[2]))
        self._rng = random.Random(seed)
        self._slip_fraction = slip_fraction
        self._speed_noise_mm_s = speed_noise_mm_s
        self._speed_step_mm_s = speed_step_mm_s
        self._capacity_mah = battery_capacity_mah
        self._charge_mah = battery_capacity_mah * min(max(battery_fraction, 0.0), 1.0)
        self._parser = oi.CommandParser()
        self._mode = OIMode.OFF
        self._sleep_after_s = sleep_after_s
        self._passive_since: float | None = None  # when the BRC counter last started
        self._asleep = False
        self._wheel_mm_s = (0.0, 0.0)  # (right, left) the wheels actually turn at
        self._requested = dict.fromkeys(_REQUESTED_PACKETS, 0)
        self._noise_mm_s = (0.0, 0.0)
        self._next_noise_time = self._time
        self._encoder_counts = [0.0, 0.0]  # (left, right), unwrapped
        self._distance_mm = 0.0  # since last read of packet 19
        self._angle_deg = 0.0  # since last read of packet 20
        self._bumps = (False, False)  # (left, right)
        self._wheel_drops = (False, False)  # (left, right)
        self._cliffs = (False, False, False, False)  # left, front left, front right, right
        self._stream_ids: tuple[int, ...] = ()
        self._stream_paused = False
        self._next_stream_time = math.inf
        self._songs: dict[int, tuple[tuple[int, int], ...]] = {}
        self._song_number = 0
        self._song_end_time = -math.inf
        self.leds = (0, 0, 0)  # LED bits, power colour, power intensity
        self.digits = "    "
        self.last_trip = ""
        self._commands = 0
        self._ignored = 0
        self._frames_sent = 0
        self._trips = 0
        self.command_log: deque[LoggedCommand] = deque(maxlen=COMMAND_LOG_LENGTH)
        self._handlers: dict[int, Callable[[bytes], bytes]] = {
            Opcode.RESET: self._reset,
            Opcode.START: lambda data: self._enter(OIMode.PASSIVE),
            Opcode.SAFE: lambda data: self._enter(OIMode.SAFE),
            Opcode.FULL: lambda data: self._enter(OIMode.FULL),
            Opcode.POWER: lambda data: self._enter(OIMode.PASSIVE),
            Opcode.SPOT: lambda data: self._enter(OIMode.PASSIVE),
            Opcode.CLEAN: lambda data: self._enter(OIMode.PASSIVE),
            Opcode.MAX: lambda data: self._enter(OIMode.PASSIVE),
            Opcode.SEEK_DOCK: lambda data: self._enter(OIMode.PASSIVE),
            Opcode.STOP: self._stop,
            Opcode.DRIVE: self._drive,
            Opcode.DRIVE_DIRECT: self._drive_direct,
            Opcode.DRIVE_PWM: self._drive_pwm,
            Opcode.LEDS: self._set_leds,
            Opcode.DIGIT_LEDS_ASCII: self._set_digits,
            Opcode.SONG: self._store_song,
            Opcode.PLAY: self._play_song,
            Opcode.SENSORS: self._sensors,
            Opcode.QUERY_LIST: self._query_list,
            Opcode.STREAM: self._stream,
            Opcode.PAUSE_RESUME_STREAM: self._pause_resume,
        }

    # ---- time ----------------------------------------------------------------------------

    def advance(self, now: float) -> None:
        """Integrate wheels, encoders, pose and battery up to now (s), in steps of at most 15 ms;
        fall asleep if Passive for sleep_after_s."""
        if (not self._asleep and self._passive_since is not None
                and now >= self._passive_since + self._sleep_after_s):
            self._asleep = True
            self._stream_ids = ()  # awake again, it streams only when asked anew
        if now <= self._time:
            return
        if self._wheel_mm_s == (0.0, 0.0) and self._target_mm_s == (0.0, 0.0):
            self._drain_battery(now - self._time)
            self._time = now
            self._next_noise_time = max(self._next_noise_time, now)
            return
        while self._time < now:
            if self._time >= self._next_noise_time:
                self._draw_noise()
                self._next_noise_time = self._time + MOTOR_PERIOD_S
            step_end = min(now, self._next_noise_time)
            if self._wheel_mm_s != self._target_mm_s:
                step_end = min(step_end, self._time + MOTOR_STEP_S)
            self._roll(step_end - self._time)
            self._time = step_end

    def _draw_noise(self) -> None:
        if self._speed_noise_mm_s > 0.0:
            sigma = self._speed_noise_mm_s
            self._noise_mm_s = (self._rng.gauss(0.0, sigma), self._rng.gauss(0.0, sigma))

    def _follow_target(self, dt: float) -> None:
        """Move the true wheel speeds toward the commanded ones for dt s (lag, acceleration)."""
        follow = -math.expm1(-dt / self._motor_lag_s) if self._motor_lag_s else 1.0
        limit = self._accel_limit_mm_s2 * dt if self._accel_limit_mm_s2 else math.inf
        speeds = []
        for speed, target in zip(self._wheel_mm_s, self._target_mm_s, strict=True):
            speed += min(max((target - speed) * follow, -limit), limit)
            speeds.append(target if abs(target - speed) < 0.5 else speed)  # within 0.5 mm/s
        self._wheel_mm_s = (speeds[0], speeds[1])

    def _roll(self, dt: float) -> None:
        if self._wheel_mm_s != self._target_mm_s:
            self._follow_target(dt)
        right_mm_s, left_mm_s = self._wheel_mm_s
        right_mm, left_mm = right_mm_s * dt, left_mm_s * dt
        self._encoder_counts[0] += left_mm / CREATE2_MM_PER_COUNT
        self._encoder_counts[1] += right_mm / CREATE2_MM_PER_COUNT
        self._distance_mm += 0.5 * (right_mm + left_mm)
        self._angle_deg += math.degrees((right_mm - left_mm) / WHEELBASE_MM)
        keep = 1.0 - self._slip_fraction
        right_keep, left_keep = keep * self._wheel_scales[0], keep * self._wheel_scales[1]
        right_noise, left_noise = self._noise_mm_s
        right_ground_mm = (right_mm_s * right_keep + right_noise) * dt if right_mm_s else 0.0
        left_ground_mm = (left_mm_s * left_keep + left_noise) * dt if left_mm_s else 0.0
        self._pose = arc_step(self._pose, right_ground_mm / 1000.0, left_ground_mm / 1000.0,
                              self._ground_wheelbase_m)
        self._drain_battery(dt)

    def _current_ma(self) -> float:
        """Packet 23's current, mA: negative while discharging."""
        return -draw_current_ma(*self._wheel_mm_s)

    def _drain_battery(self, dt: float) -> None:
        self._charge_mah = max(0.0, self._charge_mah + self._current_ma() * dt / 3600.0)

    # ---- the OI --------------------------------------------------------------------------

    def receive(self, data: bytes, now: float) -> bytes:
        """Parse command bytes arriving at time now; returns the robot's reply bytes. Asleep,
        it ignores them."""
        self.advance(now)
        if self._asleep:
            return b""
        reply = bytearray()
        for command in self._parser.feed(data):
            reply += self._execute(command)
        return bytes(reply)

    def _execute(self, command: OICommand) -> bytes:
        self._commands += 1
        honoured = self._mode in oi.ALLOWED_MODES[command.opcode]
        self.command_log.append(LoggedCommand(self._time, command.opcode, command.data, honoured))
        if not honoured:
            self._ignored += 1
            return b""
        handler = self._handlers.get(command.opcode)
        return handler(command.data) if handler is not None else b""

    def tick(self, now: float) -> bytes:
        """Advance to now; the next stream frame if one is due (one at most: a late tick skips
        the slots it missed rather than bursting)."""
        self.advance(now)
        if not self._streaming() or now < self._next_stream_time:
            return b""
        frame = oi.encode_stream_frame(self._stream_ids, self._read_values(self._stream_ids))
        spacing_s = self._frame_spacing()
        self._next_stream_time += spacing_s
        if self._next_stream_time <= now:
            self._next_stream_time = now + spacing_s
        self._frames_sent += 1
        return frame

    def _frame_spacing(self) -> float:
        shortest, longest = self._frame_spacing_s
        return shortest if shortest == longest else self._rng.uniform(shortest, longest)

    def next_frame_time(self) -> float:
        """When the next stream frame is due (s), or inf if nothing is streaming."""
        return self._next_stream_time if self._streaming() else math.inf

    def _streaming(self) -> bool:
        return (bool(self._stream_ids) and not self._stream_paused
                and self._mode != OIMode.OFF and not self._asleep)

    def pulse_brc(self, now: float) -> None:
        """A low pulse on the BRC pin (or the Clean button): wakes a sleeping robot (in
        Passive, discarding any half-received command) and restarts the five-minute count."""
        self.advance(now)
        if self._asleep:
            self._asleep = False
            self._parser = oi.CommandParser()
        if self._passive_since is not None:
            self._passive_since = now

    @property
    def asleep(self) -> bool:
        return self._asleep

    def _enter(self, mode: OIMode) -> bytes:
        if mode == OIMode.SAFE and self._mode == OIMode.PASSIVE and any(self._wheel_drops):
            return b""  # refused while a wheel hangs; the sleep count runs on (BRC restarts it)
        if mode != OIMode.PASSIVE:
            self._passive_since = None
        elif self._mode != OIMode.PASSIVE:  # only BRC restarts the count of a Passive robot
            self._passive_since = self._time
        self._mode = mode
        if mode == OIMode.PASSIVE:
            self._halt()
        self._check_safety()
        return b""

    def _stop(self, data: bytes) -> bytes:
        self._passive_since = None
        self._mode = OIMode.OFF
        self._halt()
        self._stream_ids = ()
        return b""

    def _reset(self, data: bytes) -> bytes:
        self._stop(data)
        self._songs.clear()
        self._encoder_counts = [0.0, 0.0]
        self._distance_mm = 0.0
        self._angle_deg = 0.0
        return RESET_BANNER

    def _drive(self, data: bytes) -> bytes:
        velocity = _clamp(_int16(data[0:2]), CREATE2_MAX_WHEEL_SPEED_MM_S)
        radius = _int16(data[2:4])
        if radius in oi.DRIVE_STRAIGHT_RADII or radius == 0:
            right = left = float(velocity)
        elif radius == oi.DRIVE_TURN_COUNTER_CLOCKWISE:
            right, left = float(velocity), float(-velocity)
        elif radius == oi.DRIVE_TURN_CLOCKWISE:
            right, left = float(-velocity), float(velocity)
        else:
            radius = _clamp(radius, CREATE2_MAX_DRIVE_RADIUS_MM)
            right = velocity * (radius + 0.5 * WHEELBASE_MM) / radius
            left = velocity * (radius - 0.5 * WHEELBASE_MM) / radius
            fastest = max(abs(right), abs(left))
            if fastest > CREATE2_MAX_WHEEL_SPEED_MM_S:
                right, left = (w * CREATE2_MAX_WHEEL_SPEED_MM_S / fastest for w in (right, left))
        self._requested[Packet.REQUESTED_VELOCITY_MM_S] = velocity
        self._requested[Packet.REQUESTED_RADIUS_MM] = _int16(data[2:4])
        self._set_wheels(right, left)
        return b""

    def _drive_direct(self, data: bytes) -> bytes:
        right = _clamp(_int16(data[0:2]), CREATE2_MAX_WHEEL_SPEED_MM_S)
        left = _clamp(_int16(data[2:4]), CREATE2_MAX_WHEEL_SPEED_MM_S)
        self._requested[Packet.REQUESTED_VELOCITY_MM_S] = (right + left) // 2
        straight = right == left
        self._requested[Packet.REQUESTED_RADIUS_MM] = oi.DRIVE_STRAIGHT_RADII[1] if straight else 0
        self._set_wheels(right, left)
        return b""

    def _drive_pwm(self, data: bytes) -> bytes:
        per_pwm = CREATE2_MAX_WHEEL_SPEED_MM_S / oi.MAX_PWM
        right = _clamp(_int16(data[0:2]), oi.MAX_PWM) * per_pwm
        left = _clamp(_int16(data[2:4]), oi.MAX_PWM) * per_pwm
        self._set_wheels(right, left)
        return b""

    def _set_wheels(self, right_mm_s: float, left_mm_s: float) -> None:
        self._requested[Packet.REQUESTED_RIGHT_VELOCITY_MM_S] = round(right_mm_s)
        self._requested[Packet.REQUESTED_LEFT_VELOCITY_MM_S] = round(left_mm_s)
        self._target_mm_s = (self._quantise(right_mm_s), self._quantise(left_mm_s))
        if not (self._motor_lag_s or self._accel_limit_mm_s2):
            self._wheel_mm_s = self._target_mm_s
        self._check_safety()

    def _halt(self) -> None:
        self._wheel_mm_s = self._target_mm_s = (0.0, 0.0)
        self._requested = dict.fromkeys(self._requested, 0)

    def _quantise(self, speed_mm_s: float) -> float:
        if self._speed_step_mm_s <= 0.0:
            return float(speed_mm_s)
        return round(speed_mm_s / self._speed_step_mm_s) * self._speed_step_mm_s

    def _set_leds(self, data: bytes) -> bytes:
        self.leds = (data[0], data[1], data[2])
        return b""

    def _set_digits(self, data: bytes) -> bytes:
        self.digits = "".join(chr(c) if 32 <= c <= 126 else " " for c in data)
        return b""

    def _store_song(self, data: bytes) -> bytes:
        number, notes = data[0], data[2:]
        if number < oi.SONG_SLOTS:
            self._songs[number] = tuple(zip(notes[0::2], notes[1::2], strict=True))
        return b""

    def _play_song(self, data: bytes) -> bytes:
        song = self._songs.get(data[0])
        if song is not None:
            self._song_number = data[0]
            self._song_end_time = self._time + sum(duration for _, duration in song) / 64.0
        return b""

    def _sensors(self, data: bytes) -> bytes:
        return self._reply(data[:1])

    def _query_list(self, data: bytes) -> bytes:
        return self._reply(data[1:])

    def _reply(self, packet_ids: Iterable[int]) -> bytes:
        known = [packet_id for packet_id in packet_ids if oi.is_packet_id(packet_id)]
        return oi.encode_packets(known, self._read_values(known))

    def _stream(self, data: bytes) -> bytes:
        self._stream_ids = tuple(pid for pid in data[1:] if oi.is_packet_id(pid))
        self._stream_paused = False
        self._next_stream_time = self._time
        return b""

    def _pause_resume(self, data: bytes) -> bytes:
        self._stream_paused = data[0] == 0
        if not self._stream_paused:
            self._next_stream_time = self._time
        return b""

    # ---- safety --------------------------------------------------------------------------

    def _check_safety(self) -> None:
        """Safe mode's trips: a wheel drop, or a cliff while driving forward (or backward on a
        radius under the robot's), stops the motors and falls back to Passive. Bumps do not."""
        if self._mode != OIMode.SAFE:
            return
        if any(self._wheel_drops):
            self._trip("wheel drop")
        elif any(self._cliffs) and self._moving_toward_cliff():
            self._trip("cliff")

    def _moving_toward_cliff(self) -> bool:
        right, left = self._target_mm_s  # where the wheels are headed, spun up or not
        velocity = 0.5 * (right + left)
        if velocity > 0.0:
            return True
        turn_rate = (right - left) / WHEELBASE_MM
        return turn_rate != 0.0 and abs(velocity / turn_rate) < ROBOT_RADIUS_MM

    def _trip(self, reason: str) -> None:
        self._mode = OIMode.PASSIVE
        self._passive_since = self._time
        self._halt()
        self._trips += 1
        self.last_trip = reason

    # ---- sensors -------------------------------------------------------------------------

    def _read_values(self, packet_ids: Iterable[int]) -> dict[int, int]:
        """Every single packet's value now; reading 19/20 restarts their since-last-read sums."""
        members = {member for pid in packet_ids for member in oi.member_packets(pid)}
        values = self._sensor_values()
        if Packet.DISTANCE_MM in members:
            values[Packet.DISTANCE_MM] = round(self._distance_mm)
            self._distance_mm -= values[Packet.DISTANCE_MM]
        if Packet.ANGLE_DEG in members:
            values[Packet.ANGLE_DEG] = round(self._angle_deg)
            self._angle_deg -= values[Packet.ANGLE_DEG]
        return values

    def _sensor_values(self) -> dict[int, int]:
        bump_left, bump_right = self._bumps
        drop_left, drop_right = self._wheel_drops
        bits = (
            (oi.BUMP_RIGHT if bump_right else 0)
            | (oi.BUMP_LEFT if bump_left else 0)
            | (oi.WHEEL_DROP_RIGHT if drop_right else 0)
            | (oi.WHEEL_DROP_LEFT if drop_left else 0)
        )
        current = self._current_ma()
        right, left = self._wheel_mm_s
        values = dict.fromkeys(oi.PACKETS, 0)
        values.update(
            {
                Packet.BUMPS_WHEEL_DROPS: bits,
                Packet.CHARGING_STATE: 0,
                Packet.VOLTAGE_MV: round(
                    BATTERY_EMPTY_MV
                    + (BATTERY_FULL_MV - BATTERY_EMPTY_MV) * self.battery_fraction()
                    + BATTERY_RESISTANCE_OHM * current
                ),
                Packet.CURRENT_MA: round(current),
                Packet.TEMPERATURE_C: TEMPERATURE_C,
                Packet.BATTERY_CHARGE_MAH: round(self._charge_mah),
                Packet.BATTERY_CAPACITY_MAH: round(self._capacity_mah),
                Packet.OI_MODE: int(self._mode),
                Packet.SONG_NUMBER: self._song_number,
                Packet.SONG_PLAYING: int(self._time < self._song_end_time),
                Packet.STREAM_PACKET_COUNT: len(self._stream_ids),
                Packet.LEFT_ENCODER_COUNTS: math.floor(self._encoder_counts[0]) % (1 << 16),
                Packet.RIGHT_ENCODER_COUNTS: math.floor(self._encoder_counts[1]) % (1 << 16),
                Packet.LEFT_MOTOR_CURRENT_MA: round(MOTOR_CURRENT_MA_PER_MM_S * abs(left)),
                Packet.RIGHT_MOTOR_CURRENT_MA: round(MOTOR_CURRENT_MA_PER_MM_S * abs(right)),
                Packet.STASIS: int(right + left > 0.0),
            }
        )
        for (flag, signal), cliff in zip(_CLIFF_PACKETS, self._cliffs, strict=True):
            values[flag] = int(cliff)
            values[signal] = CLIFF_SIGNAL_DROP if cliff else CLIFF_SIGNAL_FLOOR
        values.update(self._requested)
        return values

    # ---- the physical world (call advance(now) first) ---------------------------------------

    @property
    def mode(self) -> OIMode:
        return self._mode

    def pose(self) -> Pose:
        """True pose (x m, y m, theta rad in (-pi, pi])."""
        return self._pose

    def set_pose(self, pose: Pose) -> None:
        self._pose = (float(pose[0]), float(pose[1]), wrap_angle(float(pose[2])))

    def wheel_speeds_mm_s(self) -> tuple[float, float]:
        """(right, left) speeds the wheels turn at now; 0 after a stop or a safety trip."""
        return self._wheel_mm_s

    def encoder_counts(self) -> tuple[int, int]:
        """(left, right) as packets 43/44 report them (16-bit, wrapping)."""
        return (
            math.floor(self._encoder_counts[0]) % (1 << 16),
            math.floor(self._encoder_counts[1]) % (1 << 16),
        )

    def battery_fraction(self) -> float:
        return self._charge_mah / self._capacity_mah if self._capacity_mah > 0 else 0.0

    def set_cliff(
        self,
        left: bool = False,
        front_left: bool = False,
        front_right: bool = False,
        right: bool = False,
    ) -> None:
        """Which cliff sensors see a drop (all four are set; omitted ones are clear)."""
        self._cliffs = (bool(left), bool(front_left), bool(front_right), bool(right))
        self._check_safety()

    def set_wheel_drop(self, left: bool = False, right: bool = False) -> None:
        self._wheel_drops = (bool(left), bool(right))
        self._check_safety()

    def set_bump(self, left: bool = False, right: bool = False) -> None:
        self._bumps = (bool(left), bool(right))

    @property
    def stats(self) -> SimStats:
        return SimStats(
            commands=self._commands,
            ignored_commands=self._ignored,
            unknown_opcodes=self._parser.unknown_opcodes,
            malformed_commands=self._parser.malformed_commands,
            frames_sent=self._frames_sent,
            safety_trips=self._trips,
        )


def draw_current_ma(right_mm_s: float, left_mm_s: float) -> float:
    """What a Create 2 draws from its battery with its wheels at these speeds, mA (> 0)."""
    return IDLE_CURRENT_MA + MOTOR_CURRENT_MA_PER_MM_S * (abs(right_mm_s) + abs(left_mm_s))


def _int16(two_bytes: bytes) -> int:
    return int.from_bytes(two_bytes, "big", signed=True)


def _clamp(value: int, limit: int) -> int:
    return min(max(value, -limit), limit)

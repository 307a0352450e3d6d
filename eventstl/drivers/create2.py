"""The Create 2 adapter: how an onboard agent drives a real (or simulated) Create 2 through
pycreate2.

Layers, as in libcreate: pycreate2's serial port and command writers; our stream reader
(`oi.StreamDecoder`: resync on header 19, checksum, the requested ids only); encoder odometry;
a typed `Create2State`. Per control tick the agent calls `read_state()` (drains what the 15 ms
sensor stream delivered, no request round trip, no sleep) and `drive()` (one 5-byte write).

pycreate2 0.8.0 defects this module works around, where they bite:

1. Bump bits decoded on the wrong sides: its `Sensors.bumps_wheeldrops.bump_left` holds bit 0,
   which the OI defines as the right bump. We never use its decoder; packet 7 is decoded here
   with the OI's bit layout (`oi.BUMP_LEFT`, `oi.BUMP_RIGHT`, ...).
2. `drive_direct` packs with struct ">2h", so float speeds raise struct.error. We round and
   clamp to integer mm/s before calling it.
3. `start()`, `safe()`, `full()`, `stop()` each sleep 0.5 s, and `safe()`, `full()`, `stop()`
   also write and play four songs. We write the mode opcodes through its
   SerialCommandInterface ourselves and confirm the mode from the sensor stream instead.
4. `Create2.__del__` drives, sleeps ~2 s, sets the LEDs and sends Stop (robot Off) whenever the
   object is garbage-collected, and raises if the port is already closed. We use a subclass
   whose `__del__` does nothing; `shutdown()` stops the wheels and leaves the robot in Passive
   explicitly. Its constructor prints a banner to stdout; we silence it.
5. `get_sensors()` asks for group 100, sleeps 15 ms and reads 80 bytes with no checksum and no
   resynchronisation, so one stray byte (the firmware's unsolicited text) misaligns every later
   read. We stream the packets we need and decode frames with resync and checksum, and re-request
   the stream after a silence, as libcreate does.

Not thread-safe: one agent thread owns a driver.
"""

from __future__ import annotations

import contextlib
import io
import logging
import math
import select
import time
from collections.abc import Callable
from dataclasses import dataclass
from enum import Enum

import pycreate2
import serial

from eventstl.drivers import oi
from eventstl.drivers.calibration import WheelCalibration
from eventstl.drivers.odometry import EncoderOdometry, Pose
from eventstl.drivers.oi import OIMode, Opcode, Packet
from eventstl.geometry import CREATE2_MAX_WHEEL_SPEED_MM_S, wheel_speeds_mm_s

log = logging.getLogger(__name__)

# Bumps/drops, the four cliffs, charging state, voltage, current, charge, capacity, OI mode,
# left and right encoders: a 35-byte frame every 15 ms (a slot holds 172 bytes at 115200 baud).
STREAM_PACKETS: tuple[Packet, ...] = (
    Packet.BUMPS_WHEEL_DROPS, Packet.CLIFF_LEFT, Packet.CLIFF_FRONT_LEFT, Packet.CLIFF_FRONT_RIGHT,
    Packet.CLIFF_RIGHT, Packet.CHARGING_STATE, Packet.VOLTAGE_MV, Packet.CURRENT_MA,
    Packet.BATTERY_CHARGE_MAH, Packet.BATTERY_CAPACITY_MAH, Packet.OI_MODE,
    Packet.LEFT_ENCODER_COUNTS, Packet.RIGHT_ENCODER_COUNTS,
)
STREAM_FRAME_BYTES = oi.stream_frame_body_size(STREAM_PACKETS) + 3
"""A stream frame of STREAM_PACKETS: header, length, body, checksum."""
MODES = {"safe": OIMode.SAFE, "full": OIMode.FULL}
_MODE_OPCODES = {OIMode.SAFE: Opcode.SAFE, OIMode.FULL: Opcode.FULL}
SAMPLE_LATENCY_S = 0.05
"""How long before it became readable a frame's encoders may have been sampled (s): the
Create's own 15 ms cadence, the 3 ms the frame takes on the wire, a USB adapter's 16 ms latency
timer, and margin. Every byte that arrived before a read is drained by it, so a frame first
seen by a read was sampled after the read before it, less this."""
_RESEND_PERIOD_S = 0.25  # while connecting or recovering, resend the mode this often
BRC_PULSE_S = 0.5
"""How long a BRC pulse holds the pin low (the OI: a low pulse wakes the robot and restarts
its five-minute sleep count; three 50 ms pulses would change the baud rate instead)."""
KEEP_AWAKE_PERIOD_S = 60.0
"""In Passive mode BRC is pulsed this often (the OI's example: every minute), or three times
within the sleep time if that is shorter."""
WAKE_RETRY_S = 2.0
"""While a connecting robot sends nothing, BRC is pulsed this often (pulse and boot time)."""


class BrcLine(Enum):
    """Which modem line of the serial port drives the Create 2's BRC pin (mini-DIN pin 5),
    where the cable wires one to it; asserting the line pulls BRC low."""

    NONE = "none"
    RTS = "rts"
    DTR = "dtr"


BrcPin = Callable[[bool], None]
"""Drives the BRC pin: True pulls it low, False releases it (a modem line, or a simulated
Create's pin, `FakeCreate2.set_brc`)."""


class Create2Error(Exception):
    """Something the onboard agent has to act on: the robot is not doing what it was told."""


class RobotTripped(Create2Error):
    """The robot left the commanded mode (usually a Safe-mode trip to Passive: a cliff or a
    wheel drop); its wheels are stopped and drive commands are ignored until recover()."""

    def __init__(self, state: Create2State, reason: str) -> None:
        super().__init__(f"robot dropped to {state.oi_mode.name} ({reason})")
        self.state = state
        self.reason = reason


class RobotNotAnswering(Create2Error):
    """No valid sensor frame for silent_s seconds (the robot hangs, is off, or is asleep)."""

    def __init__(self, message: str, silent_s: float = math.inf) -> None:
        super().__init__(message)
        self.silent_s = silent_s


class RobotAsleep(RobotNotAnswering):
    """Silent after sleep_after_s in Passive mode: the Create 2 fell asleep (the OI's
    five minutes) and ignores the port until its BRC pin is pulsed or Clean is pressed."""


class BrcUnavailable(Create2Error):
    """The BRC line asked for cannot be driven on this port (a pty, or a driver without modem
    control lines)."""


class RobotDisconnected(RobotNotAnswering):
    """The serial port failed (cable pulled, device gone); reconnect() reopens it."""


@dataclass(frozen=True)
class Create2State:
    """What the robot reported in its newest stream frame, with the odometry pose.

    t is the monotonic time (s) the driver read that frame off the port (it may have waited
    there up to one 15 ms stream period) and age_s is how long before read_state() returned.
    """

    t: float
    age_s: float
    x_m: float
    y_m: float
    theta_rad: float
    bump_left: bool
    bump_right: bool
    wheel_drop_left: bool
    wheel_drop_right: bool
    cliff_left: bool
    cliff_front_left: bool
    cliff_front_right: bool
    cliff_right: bool
    oi_mode: OIMode
    charging_state: int
    voltage_mv: int
    current_ma: int
    charge_mah: int
    capacity_mah: int
    battery_fraction: float
    encoder_left: int
    encoder_right: int

    @property
    def pose(self) -> Pose:
        return (self.x_m, self.y_m, self.theta_rad)

    @property
    def any_cliff(self) -> bool:
        cliffs = (self.cliff_left, self.cliff_front_left, self.cliff_front_right, self.cliff_right)
        return any(cliffs)

    @property
    def any_wheel_drop(self) -> bool:
        return self.wheel_drop_left or self.wheel_drop_right


@dataclass(frozen=True)
class DriverStats:
    """Counters of the sensor link, for logs and health reports."""

    frames: int
    checksum_errors: int
    malformed_frames: int
    skipped_bytes: int
    stream_requests: int
    odometry_rejects: int


class _Create2WithoutDestructor(pycreate2.Create2):
    """pycreate2.Create2 whose __del__ does nothing (defect 4 in the module docstring)."""

    def __del__(self) -> None:
        pass


class Create2Driver:
    """One Create 2 on a serial port (a USB cable's /dev/ttyUSB0, or a simulated robot's pty).

    mode is "safe" (default: the firmware stops at cliffs and wheel drops) or "full".
    start_pose (x m, y m, theta rad) seeds the odometry. read_state() waits at most frame_wait_s
    for a frame newer than the last one before returning the last state again (age_s tells);
    after restream_after_s of silence it re-requests the stream, and after
    not_answering_after_s it raises RobotNotAnswering (RobotAsleep if the frames had shown
    Passive mode for sleep_after_s by then). calibration (from `eventstl calibrate`)
    corrects every wheel command for this robot's wheel scales and wheelbase.

    brc: the BRC pin, if the cable wires it to a modem line (`BrcLine`) or a `BrcPin`; then a
    robot that sends nothing while connecting is woken by a pulse, and one in Passive mode is
    pulsed every KEEP_AWAKE_PERIOD_S so it never falls asleep. Pulses never block: the pin is
    released by a later call once BRC_PULSE_S has passed.
    """

    def __init__(
        self,
        port: str,
        mode: str = "safe",
        *,
        start_pose: Pose = (0.0, 0.0, 0.0),
        frame_wait_s: float = 0.1,
        restream_after_s: float = 0.25,
        not_answering_after_s: float = 1.0,
        connect_timeout_s: float = 3.0,
        sleep_after_s: float = oi.PASSIVE_SLEEP_S,
        clock: Callable[[], float] = time.monotonic,
        calibration: WheelCalibration | None = None,
        brc: BrcLine | BrcPin = BrcLine.NONE,
    ) -> None:
        if mode not in MODES:
            raise ValueError(f"mode must be one of {sorted(MODES)}, not {mode!r}")
        self.port = port
        self.mode = MODES[mode]
        self.calibration = calibration
        self._frame_wait_s = frame_wait_s
        self._restream_after_s = restream_after_s
        self._not_answering_after_s = not_answering_after_s
        self._connect_timeout_s = connect_timeout_s
        self._sleep_after_s = sleep_after_s
        self._clock = clock
        self._odometry = EncoderOdometry(start_pose)
        self._create: pycreate2.Create2 | None = None
        self._serial: serial.Serial | None = None
        self._decoder = oi.StreamDecoder(STREAM_PACKETS)
        self._values: dict[int, int] = {}
        self._last_frame_time = -math.inf
        self._read_s = -math.inf  # when the port was last read (drained)
        self._last_request_time = -math.inf
        self._stream_requests = 0
        self._frames_seen = 0  # frames since connect, to tell fresh ones from stale
        self._passive_since: float | None = None  # frames said Passive since (kept on reopen)
        self._brc = brc
        self._keep_awake_s = min(KEEP_AWAKE_PERIOD_S, sleep_after_s / 3.0)
        self._brc_low_since: float | None = None  # the pin is held low since (a pulse)
        self._brc_pulsed_at = -math.inf
        self.brc_pulses = 0

    # ---- lifecycle -------------------------------------------------------------------------

    @property
    def connected(self) -> bool:
        return self._serial is not None

    def connect(self) -> Create2State:
        """Open the port, Start, enter the mode, start the sensor stream, and wait (up to
        connect_timeout_s) until a frame confirms the mode."""
        self._open()
        self._set_brc(False)  # released: fails at once on a port without the line
        self._brc_low_since = None
        self._write(Opcode.START)
        self._write(_MODE_OPCODES[self.mode])
        self._request_stream()
        return self._await_mode("connect")

    def recover(self) -> Create2State:
        """Re-enter the commanded mode after a trip, once the cause is cleared; raises
        RobotTripped again if the robot will not stay there (a wheel still hangs)."""
        self._require_open()
        self._write(_MODE_OPCODES[self.mode])
        return self._await_mode("recover")

    def reconnect(self) -> Create2State:
        """Close and reopen the port (after RobotDisconnected); the pose is kept."""
        self._close_port()
        return self.connect()

    def shutdown(self) -> None:
        """Stop the wheels, stop the stream, leave the robot in Passive and close the port.
        Safe to call twice and on a dead link (the port is closed regardless)."""
        if self._create is None:
            return
        try:
            self._create.drive_direct(0, 0)
            self._write(Opcode.PAUSE_RESUME_STREAM, 0)
            self._write(Opcode.START)
        except (Create2Error, serial.SerialException, OSError) as error:
            log.warning("Create 2 on %s: shutdown could not reach the robot: %s", self.port, error)
        finally:
            self._close_port()

    def __enter__(self) -> Create2Driver:
        self.connect()
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.shutdown()

    # ---- per tick ----------------------------------------------------------------------------

    def drive(self, v_m_s: float, omega_rad_s: float) -> tuple[int, int]:
        """Forward speed (m/s) and turn rate (rad/s, counter-clockwise) as wheel speeds; returns
        the (right, left) mm/s sent."""
        return self.drive_wheels(*wheel_speeds_mm_s(v_m_s, omega_rad_s))

    def drive_wheels(self, right_mm_s: float, left_mm_s: float) -> tuple[int, int]:
        """Drive Direct with the speeds rounded to integer mm/s and clamped to +-500; with a
        calibration, the speeds that make the robot do what the nominal one would."""
        if not (math.isfinite(right_mm_s) and math.isfinite(left_mm_s)):
            raise ValueError(f"wheel speeds must be finite, got {right_mm_s}, {left_mm_s}")
        if self.calibration is not None:
            right_mm_s, left_mm_s = self.calibration.command(right_mm_s, left_mm_s)
        limit = CREATE2_MAX_WHEEL_SPEED_MM_S
        right = min(max(round(right_mm_s), -limit), limit)
        left = min(max(round(left_mm_s), -limit), limit)
        create = self._require_open()
        try:
            create.drive_direct(right, left)
        except (serial.SerialException, OSError) as error:
            raise RobotDisconnected(f"writing to {self.port} failed: {error}") from error
        return right, left

    def stop(self) -> None:
        """Wheels to 0 (the mode stays)."""
        self.drive_wheels(0, 0)

    def read_state(self) -> Create2State:
        """The robot's state from the newest stream frame, odometry integrated over every frame.

        Raises RobotTripped if the robot left the commanded mode (the state is attached),
        RobotNotAnswering after not_answering_after_s without a valid frame, RobotDisconnected
        if the port failed.
        """
        self._require_open()
        deadline = self._clock() + self._frame_wait_s
        new_frames = self._drain(0.0)
        while not new_frames:
            now = self._clock()
            if now - max(self._last_frame_time, self._last_request_time) >= self._restream_after_s:
                self._request_stream()
            if now >= deadline:
                silent = now - self._last_frame_time
                if silent >= self._not_answering_after_s:
                    raise self._silent(f"Create 2 on {self.port} sent no valid sensor frame "
                                       f"for {silent:.2f} s", silent)
                break
            next_request = max(self._last_frame_time, self._last_request_time)
            wait_until = min(deadline, next_request + self._restream_after_s)
            new_frames = self._drain(max(0.0, wait_until - now))
        now = self._clock()
        self._service_brc(self._passive_since is not None
                          and now - self._brc_pulsed_at >= self._keep_awake_s)
        state = self._state()
        if state.oi_mode != self.mode:
            raise RobotTripped(state, _trip_reason(state))
        return state

    def set_pose(self, x_m: float, y_m: float, theta_rad: float) -> None:
        """Reset the odometry pose (e.g. to a motion-capture fix)."""
        self._odometry.set_pose((x_m, y_m, theta_rad))

    @property
    def stats(self) -> DriverStats:
        return DriverStats(
            frames=self._decoder.frames,
            checksum_errors=self._decoder.checksum_errors,
            malformed_frames=self._decoder.malformed_frames,
            skipped_bytes=self._decoder.skipped_bytes,
            stream_requests=self._stream_requests,
            odometry_rejects=self._odometry.rejected_steps,
        )

    # ---- internals -------------------------------------------------------------------------

    def _open(self) -> None:
        self._close_port()
        try:
            with contextlib.redirect_stdout(io.StringIO()):
                self._create = _Create2WithoutDestructor(self.port)
        except (serial.SerialException, OSError) as error:
            raise RobotDisconnected(f"cannot open {self.port}: {error}") from error
        self._serial = self._create.SCI.ser
        self._serial.timeout = 0  # reads never block; waiting is done with select()
        self._odometry.rebaseline()
        self._read_s = self._clock()
        self._values = {}
        self._frames_seen = 0
        self._last_frame_time = self._clock()

    def _close_port(self) -> None:
        if self._serial is not None:
            with contextlib.suppress(serial.SerialException, OSError):
                self._serial.close()
        self._serial = None
        self._create = None

    def _require_open(self) -> pycreate2.Create2:
        if self._create is None:
            raise RobotDisconnected(f"Create 2 on {self.port} is not connected")
        return self._create

    def _write(self, opcode: int, *data: int) -> None:
        create = self._require_open()
        try:
            create.SCI.write(int(opcode), tuple(data))
        except (serial.SerialException, OSError) as error:
            raise RobotDisconnected(f"writing to {self.port} failed: {error}") from error

    def _request_stream(self) -> None:
        self._write(Opcode.STREAM, len(STREAM_PACKETS), *STREAM_PACKETS)
        self._last_request_time = self._clock()
        self._stream_requests += 1

    def _await_mode(self, action: str) -> Create2State:
        """Wait for a frame, received after the mode was sent, that shows the mode; resend the
        mode (and, while nothing streams, Start and the stream request) every 0.25 s."""
        start = self._clock()
        sent_at = start
        frames_before = self._frames_seen
        while True:
            now = self._clock()
            if self._frames_seen > frames_before and self._values.get(Packet.OI_MODE) == self.mode:
                return self._state()
            if now - start >= self._connect_timeout_s:
                break
            self._service_brc(self._frames_seen == 0 and now - start >= _RESEND_PERIOD_S
                              and now - self._brc_pulsed_at >= WAKE_RETRY_S)  # asleep?
            if now - sent_at >= _RESEND_PERIOD_S:
                if self._frames_seen == frames_before:
                    self._write(Opcode.START)
                self._write(_MODE_OPCODES[self.mode])
                if self._frames_seen == frames_before:
                    self._request_stream()
                sent_at = now
                frames_before = self._frames_seen
            self._drain(min(_RESEND_PERIOD_S, self._connect_timeout_s - (now - start)))
        if self._frames_seen == 0:
            raise self._silent(f"Create 2 on {self.port} sent no sensor data within "
                               f"{self._connect_timeout_s} s ({action}; is it on and awake? One "
                               f"left in Passive sleeps after {self._sleep_after_s:g} s: press "
                               "its Clean button)",
                               self._clock() - start)
        state = self._state()
        raise RobotTripped(state, _trip_reason(state))

    def _drain(self, wait_s: float) -> int:
        """Read what has arrived (waiting up to wait_s for the first byte) and apply every
        complete frame; returns how many frames were new."""
        port = self._serial
        if port is None:
            raise RobotDisconnected(f"Create 2 on {self.port} is not connected")
        previous_read_s = self._read_s
        try:
            if wait_s > 0.0:
                readable, _, _ = select.select([port.fileno()], [], [], wait_s)
                data = port.read(max(1, port.in_waiting)) if readable else b""
            else:
                waiting = port.in_waiting
                data = port.read(waiting) if waiting else b""
        except (serial.SerialException, OSError) as error:
            raise RobotDisconnected(f"reading {self.port} failed: {error}") from error
        now = self._read_s = self._clock()
        if not data:
            return 0
        frames = self._decoder.feed(data)
        for values in frames:
            self._apply(values, previous_read_s - SAMPLE_LATENCY_S, now)
        return len(frames)

    def _service_brc(self, due: bool) -> None:
        """Release a pulse that has lasted BRC_PULSE_S, or start one if one is due."""
        if self._brc is BrcLine.NONE:
            return
        now = self._clock()
        if self._brc_low_since is not None:
            if now - self._brc_low_since >= BRC_PULSE_S:
                self._set_brc(False)
                self._brc_low_since = None
        elif due:
            self._set_brc(True)
            self._brc_low_since = self._brc_pulsed_at = now
            self.brc_pulses += 1

    def _set_brc(self, low: bool) -> None:
        if isinstance(self._brc, BrcLine):
            if self._brc is BrcLine.NONE:
                return
            port = self._serial
            if port is None:
                raise RobotDisconnected(f"Create 2 on {self.port} is not connected")
            try:
                setattr(port, self._brc.value, low)
            except (serial.SerialException, OSError) as error:
                raise BrcUnavailable(f"cannot drive BRC through {self._brc.value.upper()} on "
                                     f"{self.port}: {error} (a pty has no modem lines; use "
                                     "--brc none)") from error
        else:
            self._brc(low)

    def _silent(self, message: str, silent_s: float) -> RobotNotAnswering:
        """The error for a silent robot: RobotAsleep if it had been in Passive long enough to
        fall asleep."""
        passive_s = None if self._passive_since is None else self._clock() - self._passive_since
        if passive_s is None or passive_s < self._sleep_after_s:
            return RobotNotAnswering(message, silent_s)
        return RobotAsleep(
            f"{message}: it is asleep (in Passive mode for {passive_s:.0f} s; a Create 2 sleeps "
            f"after {self._sleep_after_s:g} s there and then ignores the port): press its Clean "
            "button, or pulse its BRC pin" + (
                "" if self._brc is BrcLine.NONE else
                f" (pulsed {self.brc_pulses} time(s) through it: is BRC wired?)"), silent_s)

    def _apply(self, values: dict[int, int], sampled_after_s: float, now: float) -> None:
        """One decoded frame, sampled within [sampled_after_s, now] (monotonic s)."""
        self._odometry.update(values[Packet.LEFT_ENCODER_COUNTS],
                              values[Packet.RIGHT_ENCODER_COUNTS], sampled_after_s, now)
        self._values.update(values)
        self._last_frame_time = now
        self._frames_seen += 1
        if values.get(Packet.OI_MODE) != OIMode.PASSIVE:
            self._passive_since = None
        elif self._passive_since is None:
            self._passive_since = now

    def _state(self) -> Create2State:
        values = self._values
        bits = values.get(Packet.BUMPS_WHEEL_DROPS, 0)
        x, y, theta = self._odometry.pose
        charge = values.get(Packet.BATTERY_CHARGE_MAH, 0)
        capacity = values.get(Packet.BATTERY_CAPACITY_MAH, 0)
        return Create2State(
            t=self._last_frame_time,
            age_s=self._clock() - self._last_frame_time,
            x_m=x,
            y_m=y,
            theta_rad=theta,
            bump_left=bool(bits & oi.BUMP_LEFT),
            bump_right=bool(bits & oi.BUMP_RIGHT),
            wheel_drop_left=bool(bits & oi.WHEEL_DROP_LEFT),
            wheel_drop_right=bool(bits & oi.WHEEL_DROP_RIGHT),
            cliff_left=bool(values.get(Packet.CLIFF_LEFT, 0)),
            cliff_front_left=bool(values.get(Packet.CLIFF_FRONT_LEFT, 0)),
            cliff_front_right=bool(values.get(Packet.CLIFF_FRONT_RIGHT, 0)),
            cliff_right=bool(values.get(Packet.CLIFF_RIGHT, 0)),
            oi_mode=_oi_mode(values.get(Packet.OI_MODE, 0)),
            charging_state=values.get(Packet.CHARGING_STATE, 0),
            voltage_mv=values.get(Packet.VOLTAGE_MV, 0),
            current_ma=values.get(Packet.CURRENT_MA, 0),
            charge_mah=charge,
            capacity_mah=capacity,
            battery_fraction=min(1.0, charge / capacity) if capacity else 0.0,
            encoder_left=values.get(Packet.LEFT_ENCODER_COUNTS, 0),
            encoder_right=values.get(Packet.RIGHT_ENCODER_COUNTS, 0),
        )


def _oi_mode(value: int) -> OIMode:
    try:
        return OIMode(value)
    except ValueError:
        return OIMode.OFF


def _trip_reason(state: Create2State) -> str:
    if state.any_wheel_drop:
        return "wheel drop"
    if state.any_cliff:
        return "cliff"
    return f"mode is {state.oi_mode.name}"

"""The iRobot Create 2 Open Interface (OI) as bytes: opcodes, the sensor packet table, stream frames
and an incremental command parser.

Pure byte handling, no I/O. The simulated Create 2 parses commands and encodes packets with it; the
adapter decodes stream frames with it; so both ends share one packet table.
Source: iRobot Create 2 Open Interface (OI) Specification based on the iRobot Roomba 600 (2016).
"""

from __future__ import annotations

import struct
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from enum import IntEnum

STREAM_PERIOD_S = 0.015
PASSIVE_SLEEP_S = 300.0
"""In Passive mode a Create 2 falls asleep after five minutes without a pulse on its BRC pin,
and then ignores the serial port (no stream, no commands) until BRC is pulsed (or its Clean
button pressed). Safe and Full mode never sleep."""
STREAM_HEADER = 19
MAX_PWM = 255
MAX_SONG_NOTES = 16
SONG_SLOTS = 5  # songs 0-4


class Opcode(IntEnum):
    """Create 2 OI opcodes (the first byte of every command)."""

    RESET = 7
    START = 128
    BAUD = 129
    SAFE = 131
    FULL = 132
    POWER = 133
    SPOT = 134
    CLEAN = 135
    MAX = 136
    DRIVE = 137
    MOTORS = 138
    LEDS = 139
    SONG = 140
    PLAY = 141
    SENSORS = 142
    SEEK_DOCK = 143
    PWM_MOTORS = 144
    DRIVE_DIRECT = 145
    DRIVE_PWM = 146
    STREAM = 148
    QUERY_LIST = 149
    PAUSE_RESUME_STREAM = 150
    SCHEDULING_LEDS = 162
    DIGIT_LEDS_RAW = 163
    DIGIT_LEDS_ASCII = 164
    BUTTONS = 165
    SCHEDULE = 167
    SET_DAY_TIME = 168
    STOP = 173


class OIMode(IntEnum):
    """Packet 35, the OI mode."""

    OFF = 0
    PASSIVE = 1
    SAFE = 2
    FULL = 3


DRIVE_STRAIGHT_RADII = (-32768, 32767)  # Drive radius specials 0x8000 and 0x7FFF
DRIVE_TURN_CLOCKWISE = -1
DRIVE_TURN_COUNTER_CLOCKWISE = 1

# Data bytes after the opcode of each fixed-length command.
FIXED_DATA_BYTES: dict[int, int] = {
    Opcode.RESET: 0,
    Opcode.START: 0,
    Opcode.BAUD: 1,
    Opcode.SAFE: 0,
    Opcode.FULL: 0,
    Opcode.POWER: 0,
    Opcode.SPOT: 0,
    Opcode.CLEAN: 0,
    Opcode.MAX: 0,
    Opcode.DRIVE: 4,
    Opcode.MOTORS: 1,
    Opcode.LEDS: 3,
    Opcode.PLAY: 1,
    Opcode.SENSORS: 1,
    Opcode.SEEK_DOCK: 0,
    Opcode.PWM_MOTORS: 3,
    Opcode.DRIVE_DIRECT: 4,
    Opcode.DRIVE_PWM: 4,
    Opcode.PAUSE_RESUME_STREAM: 1,
    Opcode.SCHEDULING_LEDS: 2,
    Opcode.DIGIT_LEDS_RAW: 4,
    Opcode.DIGIT_LEDS_ASCII: 4,
    Opcode.BUTTONS: 1,
    Opcode.SCHEDULE: 15,
    Opcode.SET_DAY_TIME: 3,
    Opcode.STOP: 0,
}

_ALL_MODES = frozenset(OIMode)
_AWAKE = frozenset({OIMode.PASSIVE, OIMode.SAFE, OIMode.FULL})
_CONTROL = frozenset({OIMode.SAFE, OIMode.FULL})

# The modes in which the OI honours each command (the spec's "Available in modes").
ALLOWED_MODES: dict[int, frozenset[OIMode]] = {
    Opcode.RESET: _ALL_MODES,
    Opcode.START: _ALL_MODES,
    Opcode.BAUD: _AWAKE,
    Opcode.SAFE: _AWAKE,
    Opcode.FULL: _AWAKE,
    Opcode.POWER: _AWAKE,
    Opcode.SPOT: _AWAKE,
    Opcode.CLEAN: _AWAKE,
    Opcode.MAX: _AWAKE,
    Opcode.DRIVE: _CONTROL,
    Opcode.MOTORS: _CONTROL,
    Opcode.LEDS: _CONTROL,
    Opcode.SONG: _AWAKE,
    Opcode.PLAY: _CONTROL,
    Opcode.SENSORS: _AWAKE,
    Opcode.SEEK_DOCK: _AWAKE,
    Opcode.PWM_MOTORS: _CONTROL,
    Opcode.DRIVE_DIRECT: _CONTROL,
    Opcode.DRIVE_PWM: _CONTROL,
    Opcode.STREAM: _AWAKE,
    Opcode.QUERY_LIST: _AWAKE,
    Opcode.PAUSE_RESUME_STREAM: _AWAKE,
    Opcode.SCHEDULING_LEDS: _CONTROL,
    Opcode.DIGIT_LEDS_RAW: _CONTROL,
    Opcode.DIGIT_LEDS_ASCII: _CONTROL,
    Opcode.BUTTONS: _AWAKE,
    Opcode.SCHEDULE: _AWAKE,
    Opcode.SET_DAY_TIME: _AWAKE,
    Opcode.STOP: _AWAKE,
}


class Packet(IntEnum):
    """Sensor packet ids (the OI spec's packets 7-58), named as the packet table names them."""

    BUMPS_WHEEL_DROPS = 7
    WALL = 8
    CLIFF_LEFT = 9
    CLIFF_FRONT_LEFT = 10
    CLIFF_FRONT_RIGHT = 11
    CLIFF_RIGHT = 12
    VIRTUAL_WALL = 13
    WHEEL_OVERCURRENTS = 14
    DIRT_DETECT = 15
    UNUSED_16 = 16
    IR_OMNI = 17
    BUTTONS = 18
    DISTANCE_MM = 19
    ANGLE_DEG = 20
    CHARGING_STATE = 21
    VOLTAGE_MV = 22
    CURRENT_MA = 23
    TEMPERATURE_C = 24
    BATTERY_CHARGE_MAH = 25
    BATTERY_CAPACITY_MAH = 26
    WALL_SIGNAL = 27
    CLIFF_LEFT_SIGNAL = 28
    CLIFF_FRONT_LEFT_SIGNAL = 29
    CLIFF_FRONT_RIGHT_SIGNAL = 30
    CLIFF_RIGHT_SIGNAL = 31
    UNUSED_32 = 32
    UNUSED_33 = 33
    CHARGING_SOURCES = 34
    OI_MODE = 35
    SONG_NUMBER = 36
    SONG_PLAYING = 37
    STREAM_PACKET_COUNT = 38
    REQUESTED_VELOCITY_MM_S = 39
    REQUESTED_RADIUS_MM = 40
    REQUESTED_RIGHT_VELOCITY_MM_S = 41
    REQUESTED_LEFT_VELOCITY_MM_S = 42
    LEFT_ENCODER_COUNTS = 43
    RIGHT_ENCODER_COUNTS = 44
    LIGHT_BUMPER = 45
    LIGHT_BUMP_LEFT_SIGNAL = 46
    LIGHT_BUMP_FRONT_LEFT_SIGNAL = 47
    LIGHT_BUMP_CENTER_LEFT_SIGNAL = 48
    LIGHT_BUMP_CENTER_RIGHT_SIGNAL = 49
    LIGHT_BUMP_FRONT_RIGHT_SIGNAL = 50
    LIGHT_BUMP_RIGHT_SIGNAL = 51
    IR_LEFT = 52
    IR_RIGHT = 53
    LEFT_MOTOR_CURRENT_MA = 54
    RIGHT_MOTOR_CURRENT_MA = 55
    MAIN_BRUSH_CURRENT_MA = 56
    SIDE_BRUSH_CURRENT_MA = 57
    STASIS = 58


@dataclass(frozen=True)
class PacketSpec:
    """One sensor packet: its id, name, size in bytes and whether it is a signed integer."""

    packet_id: int
    name: str
    size: int
    signed: bool = False


def _packet_table() -> dict[int, PacketSpec]:
    rows = [
        (Packet.BUMPS_WHEEL_DROPS, 1, False),
        (Packet.WALL, 1, False),
        (Packet.CLIFF_LEFT, 1, False),
        (Packet.CLIFF_FRONT_LEFT, 1, False),
        (Packet.CLIFF_FRONT_RIGHT, 1, False),
        (Packet.CLIFF_RIGHT, 1, False),
        (Packet.VIRTUAL_WALL, 1, False),
        (Packet.WHEEL_OVERCURRENTS, 1, False),
        (Packet.DIRT_DETECT, 1, False),
        (Packet.UNUSED_16, 1, False),
        (Packet.IR_OMNI, 1, False),
        (Packet.BUTTONS, 1, False),
        (Packet.DISTANCE_MM, 2, True),
        (Packet.ANGLE_DEG, 2, True),
        (Packet.CHARGING_STATE, 1, False),
        (Packet.VOLTAGE_MV, 2, False),
        (Packet.CURRENT_MA, 2, True),
        (Packet.TEMPERATURE_C, 1, True),
        (Packet.BATTERY_CHARGE_MAH, 2, False),
        (Packet.BATTERY_CAPACITY_MAH, 2, False),
        (Packet.WALL_SIGNAL, 2, False),
        (Packet.CLIFF_LEFT_SIGNAL, 2, False),
        (Packet.CLIFF_FRONT_LEFT_SIGNAL, 2, False),
        (Packet.CLIFF_FRONT_RIGHT_SIGNAL, 2, False),
        (Packet.CLIFF_RIGHT_SIGNAL, 2, False),
        (Packet.UNUSED_32, 1, False),
        (Packet.UNUSED_33, 2, False),
        (Packet.CHARGING_SOURCES, 1, False),
        (Packet.OI_MODE, 1, False),
        (Packet.SONG_NUMBER, 1, False),
        (Packet.SONG_PLAYING, 1, False),
        (Packet.STREAM_PACKET_COUNT, 1, False),
        (Packet.REQUESTED_VELOCITY_MM_S, 2, True),
        (Packet.REQUESTED_RADIUS_MM, 2, True),
        (Packet.REQUESTED_RIGHT_VELOCITY_MM_S, 2, True),
        (Packet.REQUESTED_LEFT_VELOCITY_MM_S, 2, True),
        (Packet.LEFT_ENCODER_COUNTS, 2, False),
        (Packet.RIGHT_ENCODER_COUNTS, 2, False),
        (Packet.LIGHT_BUMPER, 1, False),
        (Packet.LIGHT_BUMP_LEFT_SIGNAL, 2, False),
        (Packet.LIGHT_BUMP_FRONT_LEFT_SIGNAL, 2, False),
        (Packet.LIGHT_BUMP_CENTER_LEFT_SIGNAL, 2, False),
        (Packet.LIGHT_BUMP_CENTER_RIGHT_SIGNAL, 2, False),
        (Packet.LIGHT_BUMP_FRONT_RIGHT_SIGNAL, 2, False),
        (Packet.LIGHT_BUMP_RIGHT_SIGNAL, 2, False),
        (Packet.IR_LEFT, 1, False),
        (Packet.IR_RIGHT, 1, False),
        (Packet.LEFT_MOTOR_CURRENT_MA, 2, True),
        (Packet.RIGHT_MOTOR_CURRENT_MA, 2, True),
        (Packet.MAIN_BRUSH_CURRENT_MA, 2, True),
        (Packet.SIDE_BRUSH_CURRENT_MA, 2, True),
        (Packet.STASIS, 1, False),
    ]
    return {packet: PacketSpec(packet, packet.name.lower(), size, signed)
            for packet, size, signed in rows}


PACKETS: dict[int, PacketSpec] = _packet_table()

# Group packets: asking for one returns its member packets back to back, in this order.
GROUPS: dict[int, tuple[int, ...]] = {
    0: tuple(range(7, 27)),
    1: tuple(range(7, 17)),
    2: tuple(range(17, 21)),
    3: tuple(range(21, 27)),
    4: tuple(range(27, 35)),
    5: tuple(range(35, 43)),
    6: tuple(range(7, 43)),
    100: tuple(range(7, 59)),
    101: tuple(range(43, 59)),
    106: tuple(range(46, 52)),
    107: tuple(range(54, 59)),
}

# Packet 7 bits.
BUMP_RIGHT = 0x01
BUMP_LEFT = 0x02
WHEEL_DROP_RIGHT = 0x04
WHEEL_DROP_LEFT = 0x08


def is_packet_id(packet_id: int) -> bool:
    """True for a sensor packet or group id the Create 2 knows."""
    return packet_id in PACKETS or packet_id in GROUPS


def member_packets(packet_id: int) -> tuple[int, ...]:
    """The single packets a packet or group id stands for, in wire order."""
    if packet_id in GROUPS:
        return GROUPS[packet_id]
    if packet_id in PACKETS:
        return (packet_id,)
    raise KeyError(f"unknown sensor packet id {packet_id}")


def packet_size(packet_id: int) -> int:
    """Data bytes of a packet or group."""
    return sum(PACKETS[member].size for member in member_packets(packet_id))


def _struct_format(spec: PacketSpec) -> str:
    code = {1: "b", 2: "h"}[spec.size]
    return ">" + (code if spec.signed else code.upper())


def _clamp_to_packet(spec: PacketSpec, value: int) -> int:
    bits = 8 * spec.size
    low, high = (-(1 << (bits - 1)), (1 << (bits - 1)) - 1) if spec.signed else (0, (1 << bits) - 1)
    return min(max(int(value), low), high)


def encode_packets(packet_ids: Iterable[int], values: Mapping[int, int]) -> bytes:
    """The data bytes of the given packets/groups, back to back (a Sensors or Query List reply).

    values maps single packet ids to integers; out-of-range values saturate at the packet's
    limits, as the robot's own int16 counters do.
    """
    out = bytearray()
    for packet_id in packet_ids:
        for member in member_packets(packet_id):
            spec = PACKETS[member]
            out += struct.pack(_struct_format(spec), _clamp_to_packet(spec, values.get(member, 0)))
    return bytes(out)


def decode_packets(packet_ids: Iterable[int], data: bytes) -> dict[int, int]:
    """Inverse of encode_packets: single packet id -> integer; ValueError on a size mismatch."""
    values: dict[int, int] = {}
    offset = 0
    for packet_id in packet_ids:
        for member in member_packets(packet_id):
            spec = PACKETS[member]
            chunk = data[offset : offset + spec.size]
            if len(chunk) != spec.size:
                raise ValueError(f"sensor data too short for packet {member}")
            values[member] = struct.unpack(_struct_format(spec), chunk)[0]
            offset += spec.size
    if offset != len(data):
        raise ValueError(f"{len(data) - offset} bytes of sensor data left over")
    return values


def checksum_byte(frame_without_checksum: bytes) -> int:
    """The byte that makes the low 8 bits of the whole frame's sum zero."""
    return (-sum(frame_without_checksum)) & 0xFF


def encode_stream_frame(packet_ids: Sequence[int], values: Mapping[int, int]) -> bytes:
    """One stream frame: 19, N, then each requested id followed by its data, then the checksum."""
    body = bytearray()
    for packet_id in packet_ids:
        body.append(packet_id)
        body += encode_packets((packet_id,), values)
    frame = bytes([STREAM_HEADER, len(body)]) + bytes(body)
    return frame + bytes([checksum_byte(frame)])


def stream_frame_body_size(packet_ids: Sequence[int]) -> int:
    """N of a stream frame for these ids: one id byte plus the data bytes per requested packet."""
    return sum(1 + packet_size(packet_id) for packet_id in packet_ids)


def encode_command(opcode: int, *data: int) -> bytes:
    """A command as bytes: the opcode then its data bytes (each 0-255)."""
    return bytes([int(opcode), *data])


def int16_bytes(value: int) -> tuple[int, int]:
    """High and low byte of a big-endian int16, for Drive/Drive Direct data."""
    high, low = struct.pack(">h", int(value))
    return high, low


@dataclass(frozen=True)
class OICommand:
    """One parsed command: its opcode and its data bytes."""

    opcode: int
    data: bytes = b""


class CommandParser:
    """Incremental OI command parser: feed it whatever bytes arrived, get whole commands back.

    A command split across writes waits for its remaining bytes (as the OI does); several commands
    in one write all come out. A byte that is not a Create 2 opcode is skipped and counted, never
    fatal. A Song with a note count outside 1-16 is dropped (opcode, number and count bytes) and
    counted as malformed, so a stray count byte cannot swallow the commands after it.
    """

    def __init__(self) -> None:
        self._buffer = bytearray()
        self.unknown_opcodes = 0
        self.malformed_commands = 0

    @property
    def pending_bytes(self) -> int:
        """Bytes of an incomplete command waiting for the rest."""
        return len(self._buffer)

    def feed(self, data: bytes) -> list[OICommand]:
        self._buffer += data
        commands: list[OICommand] = []
        while self._buffer:
            opcode = self._buffer[0]
            length = self._command_length()
            if length is None:
                break
            if length == 0:
                self.unknown_opcodes += 1
                del self._buffer[0]
                continue
            if length < 0:
                self.malformed_commands += 1
                del self._buffer[:-length]
                continue
            if len(self._buffer) < length:
                break
            commands.append(OICommand(opcode, bytes(self._buffer[1:length])))
            del self._buffer[:length]
        return commands

    def _command_length(self) -> int | None:
        """Total bytes of the command at the buffer's head; None if more bytes are needed to tell,
        0 for an unknown opcode, minus the bytes to drop for a malformed header."""
        opcode = self._buffer[0]
        if opcode in FIXED_DATA_BYTES:
            return 1 + FIXED_DATA_BYTES[opcode]
        if opcode == Opcode.SONG:
            if len(self._buffer) < 3:
                return None
            notes = self._buffer[2]
            if not 1 <= notes <= MAX_SONG_NOTES:
                return -3
            return 3 + 2 * notes
        if opcode in (Opcode.STREAM, Opcode.QUERY_LIST):
            if len(self._buffer) < 2:
                return None
            return 2 + self._buffer[1]
        return 0


class StreamDecoder:
    """Incremental stream-frame decoder that resynchronises on the header byte 19.

    Bytes before a header (unsolicited text, the reset banner, debris of a broken frame) are
    skipped and counted. A frame whose checksum fails, or whose body is not a valid sequence of
    (id, data), or (when expected_ids is given) does not carry exactly the requested ids, is
    rejected and the search restarts one byte after its header, so a lost or corrupted byte costs
    at most the frames it touched.
    """

    def __init__(self, expected_ids: Sequence[int] | None = None) -> None:
        self._buffer = bytearray()
        self._expected_ids = tuple(expected_ids) if expected_ids is not None else None
        self._expected_body = (
            stream_frame_body_size(self._expected_ids) if self._expected_ids is not None else None
        )
        self.frames = 0
        self.checksum_errors = 0
        self.malformed_frames = 0
        self.skipped_bytes = 0

    def feed(self, data: bytes) -> list[dict[int, int]]:
        """Decode every complete frame in the bytes so far; each as single packet id -> value."""
        self._buffer += data
        frames: list[dict[int, int]] = []
        while True:
            start = self._buffer.find(STREAM_HEADER)
            if start < 0:
                self.skipped_bytes += len(self._buffer)
                self._buffer.clear()
                return frames
            if start:
                self.skipped_bytes += start
                del self._buffer[:start]
            if len(self._buffer) < 2:
                return frames
            body_size = self._buffer[1]
            if self._expected_body is not None and body_size != self._expected_body:
                self._reject_header()
                self.malformed_frames += 1
                continue
            if len(self._buffer) < body_size + 3:
                return frames
            frame = bytes(self._buffer[: body_size + 3])
            if sum(frame) & 0xFF:
                self.checksum_errors += 1
                self._reject_header()
                continue
            values = self._parse_body(frame[2:-1])
            if values is None:
                self.malformed_frames += 1
                self._reject_header()
                continue
            del self._buffer[: body_size + 3]
            self.frames += 1
            frames.append(values)

    def _reject_header(self) -> None:
        self.skipped_bytes += 1
        del self._buffer[0]

    def _parse_body(self, body: bytes) -> dict[int, int] | None:
        values: dict[int, int] = {}
        ids: list[int] = []
        offset = 0
        while offset < len(body):
            packet_id = body[offset]
            if not is_packet_id(packet_id):
                return None
            size = packet_size(packet_id)
            data = body[offset + 1 : offset + 1 + size]
            if len(data) != size:
                return None
            values.update(decode_packets((packet_id,), data))
            ids.append(packet_id)
            offset += 1 + size
        if self._expected_ids is not None and tuple(ids) != self._expected_ids:
            return None
        return values

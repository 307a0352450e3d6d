"""Ask a Create 2 what state it is in, without driving it: for `eventstl doctor`.

One Query List (opcode 149) for the OI mode and the battery packets. A robot whose OI is not
started (Off mode, just switched on) answers nothing; it then gets Start, which only enters
Passive (no motion, no actuators), and is asked again. Any sensor stream left running by an
earlier client is paused first, so its frames do not mix into the reply.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import serial

from eventstl.drivers.create2 import RobotDisconnected, RobotNotAnswering
from eventstl.drivers.oi import OIMode, Opcode, Packet, decode_packets, encode_command, packet_size

BAUD = 115200
PROBE_PACKETS: tuple[Packet, ...] = (Packet.OI_MODE, Packet.CHARGING_STATE, Packet.VOLTAGE_MV,
                                      Packet.BATTERY_CHARGE_MAH, Packet.BATTERY_CAPACITY_MAH)
"""OI mode, charging state, voltage (mV), charge (mAh), capacity (mAh)."""
_SETTLE_S = 0.05  # after Start or a stream pause, before the query: bytes in flight arrive


@dataclass(frozen=True)
class Create2Probe:
    """What the robot reported. `oi_mode_found` is the mode before the probe (OFF when it
    answered only after Start); `oi_mode` the mode it reported."""

    oi_mode_found: OIMode
    oi_mode: OIMode
    charging_state: int
    voltage_mv: int
    charge_mah: int
    capacity_mah: int

    @property
    def battery_fraction(self) -> float | None:
        """Charge over capacity (0-1); None when the robot reports no capacity."""
        if self.capacity_mah <= 0:
            return None
        return min(1.0, self.charge_mah / self.capacity_mah)


def _query(link: serial.Serial, timeout_s: float) -> bytes | None:
    link.reset_input_buffer()
    link.write(encode_command(Opcode.QUERY_LIST, len(PROBE_PACKETS), *PROBE_PACKETS))
    size = sum(packet_size(packet_id) for packet_id in PROBE_PACKETS)
    link.timeout = timeout_s
    reply = link.read(size)
    return reply if len(reply) == size else None


def probe_create2(port: str, timeout_s: float = 1.0) -> Create2Probe:
    """Query the Create 2 on `port` (waiting up to `timeout_s` per query).

    Raises RobotDisconnected if the port cannot be opened, RobotNotAnswering if the robot
    answers neither before nor after Start, ValueError for an OI mode outside 0-3.
    """
    try:
        link = serial.Serial(port, BAUD, timeout=timeout_s)
    except (serial.SerialException, OSError) as error:
        raise RobotDisconnected(f"cannot open {port}: {error}") from error
    with link:
        try:
            link.write(encode_command(Opcode.PAUSE_RESUME_STREAM, 0))
            time.sleep(_SETTLE_S)
            reply = _query(link, timeout_s)
            found = None
            if reply is None:
                link.write(encode_command(Opcode.START))
                time.sleep(_SETTLE_S)
                reply = _query(link, timeout_s)
                found = OIMode.OFF
        except (serial.SerialException, OSError) as error:
            raise RobotDisconnected(f"talking to {port} failed: {error}") from error
    if reply is None:
        raise RobotNotAnswering(f"the Create 2 on {port} answered no sensor query within "
                                f"{timeout_s:g} s, before or after Start")
    values = decode_packets(PROBE_PACKETS, reply)
    mode = OIMode(values[Packet.OI_MODE])
    return Create2Probe(found if found is not None else mode, mode, values[Packet.CHARGING_STATE],
                        values[Packet.VOLTAGE_MV], values[Packet.BATTERY_CHARGE_MAH],
                        values[Packet.BATTERY_CAPACITY_MAH])

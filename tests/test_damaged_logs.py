"""Damaged run logs, as a disk or a copy damages them, read by the real `eventstl verify`.

MCAP chunks are independent: a chunk damaged in the middle of a log loses its own messages,
never the chunks after it, and `verify` says which span of mission time was lost. A log whose
only chunk (the one with the mission) is damaged says so, not that nothing was saved.
"""

from __future__ import annotations

import json
import struct
import subprocess
import sys
from pathlib import Path

import pytest
from mcap.reader import make_reader
from mcap.writer import CompressionType, Writer

from eventstl.base_station.recorder import MCAP_MAGIC, read_run

EXAMPLE = Path(__file__).resolve().parents[1] / "examples" / "paper_physical.yaml"
CHUNK = 0x06
DATA_END = 0x0F

pytestmark = pytest.mark.xdist_group("damaged-logs")
"""The tests share `fast_log`: on one xdist worker (`--dist loadgroup`) it is run once."""


def eventstl(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "eventstl", *args], capture_output=True,
                          text=True, timeout=240, check=False)


def chunks(data: bytes) -> list[tuple[int, int, float, float]]:
    """(offset, record length, first and last log time s after the first chunk's) of every
    chunk of a log, read from the MCAP framing."""
    found, position = [], len(MCAP_MAGIC)
    while position + 9 <= len(data):
        opcode, length = struct.unpack_from("<BQ", data, position)
        if opcode == DATA_END:
            break
        if opcode == CHUNK:
            start, end = struct.unpack_from("<QQ", data, position + 9)
            found.append((position, length, start, end))
        position += 9 + length
    origin = found[0][2]
    return [(at, length, (start - origin) / 1e9, (end - origin) / 1e9)
            for at, length, start, end in found]


def rechunked(source: Path, target: Path, chunk_bytes: int) -> Path:
    """`source`'s messages written again in chunks of about `chunk_bytes` (uncompressed): the
    recorder cuts a chunk every 0.2 s of wall time, so how many a fast run has depends on the
    machine's speed."""
    with source.open("rb") as stream, target.open("wb") as out:
        reader = make_reader(stream)
        writer = Writer(out, chunk_size=chunk_bytes, compression=CompressionType.ZSTD)
        writer.start(profile="", library="test rechunk")
        summary = reader.get_summary()
        schema_ids = {schema.id: writer.register_schema(schema.name, schema.encoding, schema.data)
                      for schema in summary.schemas.values()}
        channel_ids = {channel.id: writer.register_channel(
            channel.topic, channel.message_encoding, schema_ids[channel.schema_id],
            channel.metadata) for channel in summary.channels.values()}
        for _, channel, message in reader.iter_messages(log_time_order=False):
            writer.add_message(channel_ids[channel.id], message.log_time, message.data,
                               message.publish_time, message.sequence)
        writer.finish()
    return target


@pytest.fixture(scope="module")
def fast_log(tmp_path_factory) -> Path:
    """The physical demo's log from `eventstl sim --fast`, in chunks of 32 KiB (several)."""
    out_dir = tmp_path_factory.mktemp("fast")
    result = eventstl("sim", str(EXAMPLE), "--fast", "--out", str(out_dir))
    assert result.returncode == 0, result.stderr
    return rechunked(out_dir / "run.mcap", out_dir / "rechunked.mcap", 32 * 1024)


def test_a_damaged_chunk_in_the_middle_loses_only_its_span(fast_log, tmp_path):
    data = bytearray(fast_log.read_bytes())
    found = chunks(bytes(data))
    assert len(found) >= 3, "the log should have chunks before and after the damaged one"
    at, length, lost_from_s, lost_to_s = found[len(found) // 2]
    data[at + 9 + length // 2] ^= 0xFF  # one flipped byte in its compressed data
    damaged = tmp_path / "damaged.mcap"
    damaged.write_bytes(bytes(data))

    result = eventstl("verify", str(damaged), "--json")
    assert result.returncode in (0, 1) and "Traceback" not in result.stderr
    report = json.loads(result.stdout)
    assert report["truncated"] is False  # the data after the damage was read to its end
    [(start_s, end_s)] = report["lost_s"]
    assert start_s <= lost_from_s + 0.2 and end_s >= lost_to_s - 0.2
    assert "a damaged chunk lost what was logged in t = " in result.stderr
    assert "cut short" not in result.stderr
    # Every message of the other chunks is there, up to the end of the run; a chunk may end
    # within a tick, so states at the span's ends may be lost or kept.
    intact, salvaged = read_run(fast_log), read_run(damaged)
    assert salvaged.recorded_until_s == intact.recorded_until_s
    margin_s = 1e-6
    for robot, states in intact.states.items():
        outside = [state for state in states
                   if not start_s - margin_s <= state.t <= end_s + margin_s]
        inside = [state for state in salvaged.states[robot] if state not in outside]
        assert [state for state in salvaged.states[robot] if state in outside] == outside
        assert all(abs(state.t - start_s) < margin_s or abs(state.t - end_s) < margin_s
                   for state in inside)


def test_a_log_cut_inside_its_only_readable_chunk_says_so(fast_log, tmp_path):
    data = fast_log.read_bytes()
    at, length, _, _ = chunks(data)[0]  # the chunk with the mission
    half = tmp_path / "half.mcap"
    half.write_bytes(data[: at + 9 + length // 2])
    result = eventstl("verify", str(half))
    assert result.returncode == 2
    assert result.stderr.startswith(f"{half}: error: the run log ends before its /mission "
                                    f"message can be read: its record at byte {at:,} of ")
    assert "before anything was saved" not in result.stderr


def test_a_log_whose_mission_chunk_is_damaged_says_so(fast_log, tmp_path):
    data = bytearray(fast_log.read_bytes())
    at, length, _, _ = chunks(bytes(data))[0]
    data[at + 9 + length // 2] ^= 0xFF
    damaged = tmp_path / "damaged-first.mcap"
    damaged.write_bytes(bytes(data))
    result = eventstl("verify", str(damaged))
    assert result.returncode == 2
    assert "/mission message is in a damaged chunk (later chunks read)" in result.stderr

"""The OI byte layer: packet table, packet and frame encoding, the incremental parsers."""

from __future__ import annotations

import struct

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from eventstl.drivers import oi
from eventstl.drivers.oi import CommandParser, OICommand, Opcode, StreamDecoder

# Sizes the Create 2 OI spec gives for its group packets.
SPEC_GROUP_SIZES = {0: 26, 1: 10, 2: 6, 3: 10, 4: 14, 5: 12, 6: 52, 100: 80, 101: 28, 106: 12,
                    107: 9}


def test_group_sizes_match_the_spec():
    assert {group: oi.packet_size(group) for group in oi.GROUPS} == SPEC_GROUP_SIZES


def test_group_100_offsets_match_pycreate2s_decoder():
    # pycreate2 decodes group 100 by byte offsets: OI mode at 40, encoders at 52 and 54.
    members = oi.GROUPS[100]
    offsets = {}
    position = 0
    for member in members:
        offsets[member] = position
        position += oi.PACKETS[member].size
    assert (offsets[34], offsets[35], offsets[43], offsets[44], offsets[58]) == (39, 40, 52, 54, 79)


def test_signed_packets_round_trip_negative_values():
    values = {19: -120, 20: -7, 23: -1500, 24: -5, 41: -500, 42: 500, 43: 65535, 22: 16000}
    data = oi.encode_packets([19, 20, 22, 23, 24, 41, 42, 43], values)
    assert oi.decode_packets([19, 20, 22, 23, 24, 41, 42, 43], data) == values
    assert data[:2] == struct.pack(">h", -120)


def test_encoding_saturates_out_of_range_values():
    data = oi.encode_packets([19, 43, 7], {19: 40000, 43: -3, 7: 999})
    assert oi.decode_packets([19, 43, 7], data) == {19: 32767, 43: 0, 7: 255}


def test_decode_refuses_wrong_sizes():
    with pytest.raises(ValueError):
        oi.decode_packets([22], b"\x01")
    with pytest.raises(ValueError):
        oi.decode_packets([7], b"\x01\x02")


def test_stream_frame_layout_and_checksum():
    frame = oi.encode_stream_frame([7, 43], {7: 0x03, 43: 0x1234})
    assert frame[:2] == bytes([19, 5])
    assert frame[2:7] == bytes([7, 0x03, 43, 0x12, 0x34])
    assert sum(frame) & 0xFF == 0


def test_decoder_reads_frames_fed_byte_by_byte_and_back_to_back():
    ids = [35, 43, 44]
    frames = [oi.encode_stream_frame(ids, {35: 2, 43: n, 44: 2 * n}) for n in range(5)]
    decoder = StreamDecoder(ids)
    decoded = []
    for byte in b"".join(frames):
        decoded += decoder.feed(bytes([byte]))
    assert [frame[43] for frame in decoded] == [0, 1, 2, 3, 4]
    assert decoder.frames == 5 and decoder.skipped_bytes == 0


def test_decoder_resyncs_after_text_and_rejects_corruption():
    ids = [7, 35]
    good = oi.encode_stream_frame(ids, {7: 1, 35: 2})
    corrupted = bytearray(good)
    corrupted[3] ^= 0x40
    stream = b"battery low\r\n\x13\x05" + good + bytes(corrupted) + b"x" + good
    decoder = StreamDecoder(ids)
    decoded = decoder.feed(stream)
    assert decoded == [{7: 1, 35: 2}, {7: 1, 35: 2}]
    assert decoder.checksum_errors + decoder.malformed_frames >= 1


def test_decoder_without_expected_ids_accepts_groups():
    frame = oi.encode_stream_frame([101], {43: 7, 44: 9})
    (values,) = StreamDecoder().feed(frame)
    assert values[43] == 7 and values[44] == 9 and values[58] == 0


def test_decoder_rejects_a_valid_frame_with_other_ids():
    decoder = StreamDecoder([7])
    assert decoder.feed(oi.encode_stream_frame([8], {8: 1})) == []
    assert decoder.feed(oi.encode_stream_frame([7], {7: 1})) == [{7: 1}]


def test_parser_waits_for_split_commands():
    parser = CommandParser()
    assert parser.feed(bytes([145, 0])) == []
    assert parser.pending_bytes == 2
    assert parser.feed(bytes([100, 255])) == []
    assert parser.feed(bytes([156, 145, 1])) == [OICommand(145, bytes([0, 100, 255, 156]))]
    assert parser.pending_bytes == 2


def test_parser_splits_concatenated_commands_and_variable_lengths():
    data = (
        bytes([128, 131])
        + bytes([140, 0, 2, 60, 32, 62, 32])  # song 0, two notes
        + bytes([148, 3, 7, 35, 43])
        + bytes([149, 1, 100])
        + bytes([164, 65, 66, 67, 68])
    )
    commands = CommandParser().feed(data)
    assert [command.opcode for command in commands] == [128, 131, 140, 148, 149, 164]
    assert commands[2].data == bytes([0, 2, 60, 32, 62, 32])
    assert commands[3].data == bytes([3, 7, 35, 43])


def test_parser_skips_and_counts_unknown_opcodes():
    parser = CommandParser()
    commands = parser.feed(bytes([0, 1, 200, 131, 147, 142, 35]))
    assert commands == [OICommand(131), OICommand(142, bytes([35]))]
    assert parser.unknown_opcodes == 4


def test_parser_drops_a_song_with_an_impossible_note_count():
    parser = CommandParser()
    commands = parser.feed(bytes([140, 0, 40, 131]))
    assert commands == [OICommand(131)]
    assert parser.malformed_commands == 1


# ---- properties -----------------------------------------------------------------------------

_commands = st.one_of(
    st.sampled_from(sorted(oi.FIXED_DATA_BYTES)).flatmap(
        lambda op: st.binary(min_size=oi.FIXED_DATA_BYTES[op], max_size=oi.FIXED_DATA_BYTES[op])
        .map(lambda data, op=op: OICommand(op, data))
    ),
    st.lists(st.integers(0, 255), min_size=1, max_size=16 * 2)
    .filter(lambda notes: len(notes) % 2 == 0)
    .flatmap(
        lambda notes: st.integers(0, 4).map(
            lambda number, notes=notes: OICommand(
                Opcode.SONG, bytes([number, len(notes) // 2, *notes])
            )
        )
    ),
    st.sampled_from([Opcode.STREAM, Opcode.QUERY_LIST]).flatmap(
        lambda op: st.lists(st.integers(0, 255), max_size=20).map(
            lambda ids, op=op: OICommand(op, bytes([len(ids), *ids]))
        )
    ),
)


def _encode(command: OICommand) -> bytes:
    return bytes([command.opcode]) + command.data


def _chunks(data: bytes, cuts: list[int]) -> list[bytes]:
    points = sorted({cut % (len(data) + 1) for cut in cuts} | {0, len(data)})
    return [data[a:b] for a, b in zip(points, points[1:], strict=False)]


@settings(max_examples=300, deadline=None)
@given(st.binary(max_size=400), st.lists(st.integers(0, 1000), max_size=12))
def test_random_bytes_never_crash_the_parser_and_chunking_does_not_matter(data, cuts):
    whole = CommandParser()
    at_once = whole.feed(data)
    pieces = CommandParser()
    chunked = [command for chunk in _chunks(data, cuts) for command in pieces.feed(chunk)]
    assert chunked == at_once
    assert pieces.unknown_opcodes == whole.unknown_opcodes
    assert pieces.pending_bytes == whole.pending_bytes
    for command in at_once:
        assert command.opcode in oi.FIXED_DATA_BYTES or command.opcode in (
            Opcode.SONG, Opcode.STREAM, Opcode.QUERY_LIST)


@settings(max_examples=300, deadline=None)
@given(st.lists(_commands, max_size=15), st.lists(st.integers(0, 1000), max_size=12))
def test_valid_command_streams_parse_back_exactly_however_they_are_split(commands, cuts):
    data = b"".join(_encode(command) for command in commands)
    parser = CommandParser()
    parsed = [command for chunk in _chunks(data, cuts) for command in parser.feed(chunk)]
    assert parsed == commands
    assert parser.pending_bytes == 0 and parser.unknown_opcodes == 0


@settings(max_examples=300, deadline=None)
@given(st.binary(max_size=400), st.lists(st.integers(0, 1000), max_size=12))
def test_random_bytes_never_crash_the_stream_decoder(data, cuts):
    for expected in (None, (7, 35, 43)):
        decoder = StreamDecoder(expected)
        for chunk in _chunks(data, cuts):
            for values in decoder.feed(chunk):
                assert all(packet_id in oi.PACKETS for packet_id in values)


@settings(max_examples=200, deadline=None)
@given(
    st.lists(st.tuples(st.integers(0, 65535), st.integers(0, 3)), min_size=1, max_size=8),
    st.lists(st.binary(max_size=12), min_size=1, max_size=8),
)
def test_frames_survive_interleaved_junk_without_a_header_byte(frames, junk):
    ids = (35, 43)
    clean_junk = [bytes(b for b in chunk if b != oi.STREAM_HEADER) for chunk in junk]
    stream = b""
    for index, (counts, mode) in enumerate(frames):
        stream += clean_junk[index % len(clean_junk)]
        stream += oi.encode_stream_frame(ids, {35: mode, 43: counts})
    decoded = StreamDecoder(ids).feed(stream)
    assert [(values[43], values[35]) for values in decoded] == frames


def test_packet_enum_names_every_table_row_and_decodes_by_name():
    assert set(oi.PACKETS) == set(oi.Packet)
    assert oi.PACKETS[oi.Packet.LEFT_ENCODER_COUNTS].name == "left_encoder_counts"
    assert oi.PACKETS[oi.Packet.CURRENT_MA].signed
    frame = oi.encode_stream_frame(
        [oi.Packet.OI_MODE, oi.Packet.LEFT_ENCODER_COUNTS],
        {oi.Packet.OI_MODE: 2, oi.Packet.LEFT_ENCODER_COUNTS: 65535},
    )
    (values,) = oi.StreamDecoder().feed(frame)
    assert values[oi.Packet.OI_MODE] == oi.OIMode.SAFE
    assert values[oi.Packet.LEFT_ENCODER_COUNTS] == 65535

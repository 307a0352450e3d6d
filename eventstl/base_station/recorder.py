"""The run log: every wire payload the base station sees, in one MCAP file, and reading it back.

Channels use JSON message encoding with the wire's JSON Schemas, so Foxglove and the `mcap`
CLI can open a log, and the log alone is enough for `verify` and `plot`
(docs/architecture.md, "Log").
`write_other` logs channels beside them that `read_run` skips (the Foxglove scene of
scene.py, written through foxglove_out.FoxgloveTee).
`read_run` turns a log into plain payload lists and, for the monitor, a uniformly sampled
`Trace`. A log whose recording was killed has no summary, and a damaged one fails its
index; `read_run` then walks its records one by one, keeps every message of every chunk it
can read (chunks are independent, so a damaged one loses its own messages only:
`RunLog.lost_s`) and says where the readable data ends (`RunLog.truncated`).
"""

from __future__ import annotations

import io
import json
import math
import struct
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from types import TracebackType
from typing import Any, BinaryIO, Protocol, TypeVar

import msgspec
import numpy as np
from mcap.data_stream import ReadDataStream
from mcap.opcode import Opcode
from mcap.reader import make_reader
from mcap.records import Channel, Chunk, DataEnd, Footer, Header, Message
from mcap.stream_reader import breakup_chunk
from mcap.well_known import MessageEncoding, SchemaEncoding
from mcap.writer import CompressionType, Writer

from eventstl import __version__
from eventstl.spec.ast import Mission
from eventstl.spec.errors import MissionError
from eventstl.spec.monitor import Trace
from eventstl.wire.keys import check_chunk
from eventstl.wire.messages import (
    SCHEMAS,
    BadPayload,
    EventsPayload,
    FeedbackPayload,
    MissionPayload,
    PlanPayload,
    RobotStatePayload,
    TruthPayload,
    decode,
    encode,
)
from eventstl.wire.mission import mission_from_payload

MISSION_TOPIC = "/mission"
EVENTS_TOPIC = "/events"
PLAN_TOPIC = "/plan"
FEEDBACK_TOPIC = "/feedback"
_ROBOTS_PREFIX = "/robots/"
_STATE_SUFFIX = "/state"
_TRUTH_PREFIX = "/sim/"
_TRUTH_SUFFIX = "/truth"

_FIXED_TOPIC_KINDS = {
    MISSION_TOPIC: "mission",
    EVENTS_TOPIC: "events",
    PLAN_TOPIC: "plan",
    FEEDBACK_TOPIC: "feedback",
}

_SCHEMA_BYTES = {kind: json.dumps(schema).encode("utf-8") for kind, schema in SCHEMAS.items()}

# Written chunks survive a crash of the recording process; the one in progress does not.
DEFAULT_FLUSH_INTERVAL_S = 0.2
STATE_GAP_S = 0.5
"""Two states of one robot further apart than this (mission s) leave a gap: the slowest
agent (5 Hz) reports every 0.2 s, so a gap is at least two lost states in a row."""
SEGMENT_INFIX = ".seg"
"""A run continued by a restarted base station goes on in RUN.seg1.mcap, RUN.seg2.mcap, ..."""
MAX_SEGMENTS = 1000


def segment_path(path: str | Path, index: int) -> Path:
    """Segment `index` of the run logged at `path` (0 is `path` itself)."""
    path = Path(path)
    return path if index == 0 else path.with_name(f"{path.stem}{SEGMENT_INFIX}{index}"
                                                  f"{path.suffix}")


def next_segment_path(path: str | Path) -> Path:
    """The first segment of `path` that does not exist yet: where a continued run goes on."""
    for index in range(MAX_SEGMENTS):
        candidate = segment_path(path, index)
        if not candidate.exists():
            return candidate
    raise MissionError(f"the run already has {MAX_SEGMENTS} segments", str(path))


def robot_state_topic(robot_id: str) -> str:
    return f"{_ROBOTS_PREFIX}{check_chunk(robot_id, 'robot id')}{_STATE_SUFFIX}"


def truth_topic(robot_id: str) -> str:
    """Where a simulator logs a robot's true pose, beside its estimate on robot_state_topic."""
    return f"{_TRUTH_PREFIX}{check_chunk(robot_id, 'robot id')}{_TRUTH_SUFFIX}"


def robot_of_topic(topic: str, prefix: str = _ROBOTS_PREFIX,
                   suffix: str = _STATE_SUFFIX) -> str | None:
    """The robot whose state (or, with the truth prefix and suffix, true pose) `topic` logs,
    None for any other topic."""
    if topic.startswith(prefix) and topic.endswith(suffix):
        robot_id = topic[len(prefix):-len(suffix)]
        if robot_id and "/" not in robot_id:
            return robot_id
    return None


def topic_kind(topic: str) -> str | None:
    """The payload kind logged on `topic`, or None if the topic is not one of the run log's."""
    if topic in _FIXED_TOPIC_KINDS:
        return _FIXED_TOPIC_KINDS[topic]
    if robot_of_topic(topic, _TRUTH_PREFIX, _TRUTH_SUFFIX) is not None:
        return "truth"
    return "robot_state" if robot_of_topic(topic) is not None else None


def _kind_of(topic: str) -> str:
    kind = topic_kind(topic)
    if kind is None:
        raise ValueError(f"{topic!r} is not a run-log topic")
    return kind


class PayloadLog(Protocol):
    """Where a run's payloads are logged: a `RunRecorder`, or what stands in for one."""

    def write(self, topic: str, payload: msgspec.Struct,
              log_time_ns: int | None = None) -> None: ...

    def write_encoded(self, topic: str, kind: str, data: bytes,
                      log_time_ns: int | None = None) -> None: ...

    def flush_if_due(self) -> None: ...


class RunRecorder:
    """Writes one run's MCAP log; `write` may be called from any thread (Zenoh callbacks).

    `write` checks and serialises a payload as `encode` does; `write_encoded` logs bytes that
    are already serialised (what was just published, or a payload received and decoded), so a
    payload is serialised once. `read_run` decodes every message strictly. Use as a context
    manager, or call `close`: the MCAP summary is written on close.
    """

    def __init__(self, path: str | Path, flush_interval_s: float = DEFAULT_FLUSH_INTERVAL_S
                 ) -> None:
        self.path = Path(path)
        self._flush_interval_s = flush_interval_s
        self._lock = threading.Lock()
        self._stream = self.path.open("wb")
        self._writer = Writer(self._stream, compression=CompressionType.ZSTD)
        self._writer.start(profile="", library=f"eventstl {__version__}")
        self._schema_ids: dict[tuple[str, str, bytes], int] = {}
        self._channel_ids: dict[str, int] = {}
        self._last_flush_s = time.monotonic()
        self._closed = False

    def _channel(self, topic: str, schema: tuple[str, str, bytes], message_encoding: str) -> int:
        """The channel id of `topic`, registering it and its (name, encoding, data) schema."""
        if topic not in self._channel_ids:
            if schema not in self._schema_ids:
                name, encoding, data = schema
                self._schema_ids[schema] = self._writer.register_schema(
                    name=name, encoding=encoding, data=data)
            self._channel_ids[topic] = self._writer.register_channel(
                topic=topic, message_encoding=message_encoding,
                schema_id=self._schema_ids[schema],
            )
        return self._channel_ids[topic]

    def write(self, topic: str, payload: msgspec.Struct, log_time_ns: int | None = None) -> None:
        """Log `payload` on `topic` at `log_time_ns` (Unix ns, default now).

        Raises ValueError for a topic that is not a run-log topic, BadPayload for a payload
        `encode` refuses.
        """
        kind = _kind_of(topic)
        self.write_encoded(topic, kind, encode(kind, payload), log_time_ns)

    def write_encoded(self, topic: str, kind: str, data: bytes,
                      log_time_ns: int | None = None) -> None:
        """Log the serialised `kind` payload `data` on `topic` at `log_time_ns` (Unix ns,
        default now), unchecked: `data` is what `encode(kind, ...)` returned, or bytes that
        `decode(kind, ...)` accepted.

        Raises ValueError for a topic that is not a run-log topic or does not carry `kind`.
        """
        carried = _kind_of(topic)
        if carried != kind:
            raise ValueError(f"{topic!r} carries {carried} payloads, not {kind}")
        schema = (SCHEMAS[kind]["title"], SchemaEncoding.JSONSchema, _SCHEMA_BYTES[kind])
        self._add(topic, schema, MessageEncoding.JSON, data, log_time_ns)

    def write_other(self, topic: str, schema: tuple[str, str, bytes], message_encoding: str,
                    data: bytes, log_time_ns: int | None = None) -> None:
        """Log a message of a channel `read_run` skips (the Foxglove scene, say), unchecked:
        `schema` is (name, encoding, data) as MCAP stores it, e.g. ("foxglove.Log",
        "protobuf", a FileDescriptorSet).

        Raises ValueError for a run-log topic (those go through `write`).
        """
        if topic_kind(topic) is not None:
            raise ValueError(f"{topic!r} is a run-log topic: log it with write()")
        self._add(topic, schema, message_encoding, data, log_time_ns)

    def _add(self, topic: str, schema: tuple[str, str, bytes], message_encoding: str,
             data: bytes, log_time_ns: int | None) -> None:
        log_time = time.time_ns() if log_time_ns is None else int(log_time_ns)
        with self._lock:
            if self._closed:
                raise ValueError(f"the run log {self.path} is closed")
            channel_id = self._channel(topic, schema, message_encoding)
            self._writer.add_message(channel_id=channel_id, log_time=log_time, data=bytes(data),
                                     publish_time=log_time)
            self._flush_if_due()

    def flush_if_due(self) -> None:
        """Write out the chunk in progress if the flush interval has passed, so a crash loses
        at most that long even when nothing is being written (the base calls it every tick)."""
        with self._lock:
            if not self._closed:
                self._flush_if_due()

    def _flush_if_due(self) -> None:
        now_s = time.monotonic()
        if now_s - self._last_flush_s >= self._flush_interval_s:
            self._writer.flush()
            self._last_flush_s = now_s

    def close(self) -> None:
        """Write the summary and close the file; closing twice is harmless."""
        with self._lock:
            if self._closed:
                return
            self._closed = True
            try:
                self._writer.finish()
            finally:
                self._stream.close()

    def __enter__(self) -> RunRecorder:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 traceback: TracebackType | None) -> None:
        self.close()


# --- reading -----------------------------------------------------------------------------------


def _wrap_angle(theta_rad: np.ndarray) -> np.ndarray:
    """Angles into (-pi, pi]."""
    return np.arctan2(np.sin(theta_rad), np.cos(theta_rad))


def _gaps(times_s: np.ndarray) -> list[tuple[float, float]]:
    """(from, to) of each step of `times_s` (sorted, s) longer than STATE_GAP_S."""
    steps = np.flatnonzero(np.diff(times_s) > STATE_GAP_S)
    return [(float(times_s[index]), float(times_s[index + 1])) for index in steps]


_Timed = TypeVar("_Timed", RobotStatePayload, TruthPayload, EventsPayload)


def _sorted_by_time(samples: list[_Timed]) -> tuple[np.ndarray, list[_Timed]]:
    """Samples ordered by mission time; of samples with the same time the last logged wins."""
    by_time: dict[float, _Timed] = {}
    for sample in samples:
        by_time[float(sample.t)] = sample
    times = sorted(by_time)
    return np.asarray(times, dtype=float), [by_time[t] for t in times]


@dataclass(frozen=True)
class RunLog:
    """One recorded run: the mission and every logged payload, each list in log-time order.

    `truncated` is True for a log salvaged from a recording that was cut short (no summary,
    or damaged data at its end): it holds the messages up to the cut, `recorded_until_s`
    says where.
    `segments` are the files read, in order (more than one when a restarted base station
    continued the run).
    """

    path: str
    mission: Mission
    mission_payload: MissionPayload
    states: dict[str, list[RobotStatePayload]]
    events: list[EventsPayload]
    plans: list[PlanPayload]
    feedback: list[FeedbackPayload]
    truncated: bool = False
    segments: tuple[str, ...] = ()
    truths: dict[str, list[TruthPayload]] = field(default_factory=dict)
    """Per robot, the true poses a simulator logged (empty for a real run)."""
    lost_s: tuple[tuple[float, float | None], ...] = ()
    """Mission-time (from, to) spans (s) of damaged chunks in the middle of the log: what
    was logged between is lost, the chunks after were read (to None: nothing followed)."""

    @property
    def t0_ns(self) -> int:
        """Mission start, Unix ns; payload times `t` are seconds after it."""
        return int(self.mission_payload.t0)

    @property
    def recorded_until_s(self) -> float:
        """The latest mission time (s) any logged payload reports; 0 if none does."""
        payloads = [*self.events, *self.plans, *self.feedback]
        payloads.extend(state for states in self.states.values() for state in states)
        return max((float(payload.t) for payload in payloads), default=0.0)

    @property
    def has_truth(self) -> bool:
        """Whether every robot's true pose is in the log (a simulated run)."""
        return all(self.truths.get(robot) for robot in self.mission.robot_names)

    def trace(self, rate_hz: float | None = None, truth: bool = False) -> Trace:
        """The run resampled on one grid k / rate_hz (mission s), k = 0, 1, ...

        The grid starts at mission time 0 and ends at the last instant every robot has a
        logged state, so no robot's pose is invented past its last report (a robot whose first
        report comes after 0 holds that first pose back to 0). Poses are interpolated linearly,
        theta along the shorter way round; events hold their last broadcast value (False before
        the first). `rate_hz` defaults to the mission's rate. Grid samples inside a robot's
        `state_gaps` (and before its first report) are marked unknown for it, so the
        monitor does not take the interpolation for what the robot did. With `truth`, the
        poses are the simulator's true ones instead of the robots' estimates.
        """
        rate = float(self.mission_payload.rate_hz if rate_hz is None else rate_hz)
        if not (rate > 0.0 and math.isfinite(rate)):
            raise MissionError(f"trace rate must be a positive number of Hz, got {rate_hz!r}")
        robot_samples = []
        poses = self.truths if truth else self.states
        for robot in self.mission.robot_names:
            if not poses.get(robot):
                what = "true pose" if truth else "state"
                raise MissionError(f"the run log has no {what} of robot {robot}", self.path)
            robot_samples.append(_sorted_by_time(poses[robot]))
        end_s = min(float(times[-1]) for times, _ in robot_samples)
        count = max(int(math.floor(end_s * rate + 1e-9)) + 1, 1)
        grid_s = np.arange(count, dtype=float) / rate
        states = np.empty((count, 3 * len(robot_samples)))
        unknown = {}
        for robot, (times, _) in zip(self.mission.robot_names, robot_samples, strict=True):
            mask = grid_s < times[0] - STATE_GAP_S
            for start_s, end_s in _gaps(times):
                mask |= (grid_s > start_s) & (grid_s < end_s)
            if mask.any():
                unknown[robot] = mask
        for index, (times, samples) in enumerate(robot_samples):
            columns = {name: np.array([getattr(sample, name) for sample in samples], dtype=float)
                       for name in ("x", "y", "theta")}
            states[:, 3 * index] = np.interp(grid_s, times, columns["x"])
            states[:, 3 * index + 1] = np.interp(grid_s, times, columns["y"])
            states[:, 3 * index + 2] = _wrap_angle(
                np.interp(grid_s, times, np.unwrap(columns["theta"])))
        return Trace(times_s=grid_s, states=states, events=self._event_samples(grid_s),
                     unknown=unknown, battery=self._battery_samples(grid_s))

    def state_gaps(self) -> dict[str, list[tuple[float, float]]]:
        """Per robot with any, the (from, to) mission times (s) between two of its logged
        states more than STATE_GAP_S apart: what it did then is not in the log."""
        gaps = {}
        for robot, samples in self.states.items():
            found = _gaps(_sorted_by_time(samples)[0])
            if found:
                gaps[robot] = found
        return gaps

    def _battery_samples(self, grid_s: np.ndarray) -> dict[str, np.ndarray]:
        """Per robot, the charge its states reported last at each grid time (NaN before the
        first and while it reports none); from the states even when judging the truth, whose
        payload has no charge."""
        sampled = {}
        for robot in self.mission.robot_names:
            times, samples = _sorted_by_time(self.states.get(robot, []))
            held = np.array([math.nan] + [math.nan if sample.battery is None
                                          else sample.battery for sample in samples])
            sampled[robot] = held[np.searchsorted(np.asarray(times, dtype=float), grid_s,
                                                  side="right")]
        return sampled

    def _event_samples(self, grid_s: np.ndarray) -> dict[str, np.ndarray]:
        times, broadcasts = _sorted_by_time(self.events)
        sampled = {}
        for name in self.mission.events:
            known = [(t, message.values[name])
                     for t, message in zip(times, broadcasts, strict=True)
                     if name in message.values]
            change_times = np.array([t for t, _ in known], dtype=float)
            held = np.array([False] + [value for _, value in known], dtype=bool)
            # Index 0 of `held` is the value before the first broadcast.
            sampled[name] = held[np.searchsorted(change_times, grid_s, side="right")]
        return sampled


def _indexed_messages(stream: BinaryIO) -> list[tuple[str, int, bytes]]:
    """(topic, log time ns, data) of every message, in log-time order, via the summary."""
    reader = make_reader(stream, validate_crcs=True)
    return [(channel.topic, message.log_time, message.data)
            for _, channel, message in reader.iter_messages(log_time_order=True)]


MCAP_MAGIC = b"\x89MCAP0\r\n"
_RECORD_HEAD = struct.Struct("<BQ")  # opcode, content length (bytes)
MAX_CHUNK_BYTES = 1 << 30
"""The most a chunk may claim to decompress to: a damaged size cannot make the reader
allocate more."""


@dataclass(frozen=True)
class _Salvage:
    """What could be read of a log record by record.

    `messages` are (topic, log time ns, data) in log-time order; `complete` says the data
    section was read to its end; `lost_ns` are the (after, before) log times (ns) around each
    stretch of damaged records that readable ones follow (None: the log's start or end);
    `cut` says why the readable data ends early, if it does.
    """

    messages: list[tuple[str, int, bytes]]
    complete: bool
    lost_ns: list[tuple[int | None, int | None]]
    cut: str | None


_READERS = {Opcode.HEADER: Header.read, Opcode.CHANNEL: Channel.read,
            Opcode.DATA_END: DataEnd.read, Opcode.FOOTER: Footer.read}
"""The records outside chunks that `read_run` uses; it skips the others."""


def _record_at(data: bytes, position: int, chunk_only: bool = False
               ) -> tuple[int, list[Any]] | None:
    """The end of the record framed at `position` and what it holds (a chunk's records,
    decompressed and CRC-checked, or the record itself; [] for records `read_run` skips),
    None if it is cut short or damaged (or, with `chunk_only`, no chunk)."""
    if position + _RECORD_HEAD.size > len(data):
        return None
    opcode, length = _RECORD_HEAD.unpack_from(data, position)
    end = position + _RECORD_HEAD.size + length
    if end > len(data) or (chunk_only and opcode != Opcode.CHUNK):
        return None
    content = data[position + _RECORD_HEAD.size:end]
    stream = ReadDataStream(io.BytesIO(content))
    # A damaged record fails inside mcap (and zstandard) in many ways: struct.error,
    # ZstdError, CRCValidationError, UnicodeDecodeError...; each means "not readable".
    try:
        if opcode == Opcode.CHUNK:
            chunk = Chunk.read(stream)
            if chunk.uncompressed_size > MAX_CHUNK_BYTES:
                return None
            return end, breakup_chunk(chunk, validate_crc=True)
        if opcode == Opcode.MESSAGE:
            return end, [Message.read(stream, len(content))]
        return end, [_READERS[opcode](stream)] if opcode in _READERS else []
    except Exception:
        return None


def _salvaged_messages(data: bytes, path_text: str) -> _Salvage:
    """Every message of the log that can be read, walking its records one by one.

    MCAP chunks are independent: a damaged one (flipped bytes, a bad length) loses its own
    messages only. The walk skips it to the next record that reads as a chunk, and notes the
    stretch lost; the data ends early only where nothing readable follows (a file cut short,
    the chunk being written when the recorder died).
    """
    if not data:
        raise MissionError("the run log is empty: the recording was cut short before anything "
                           "was saved", path_text)
    if not data.startswith(MCAP_MAGIC):
        raise MissionError("not an MCAP run log (it does not start with the MCAP magic)",
                           path_text)
    channels: dict[int, Channel] = {}
    found: list[tuple[int, int, bytes]] = []  # channel id, log time ns, data
    damaged_at: list[int] = []  # for each damaged stretch, how many messages came before it
    position, complete, cut, started = len(MCAP_MAGIC), False, None, False
    while position < len(data):
        read = _record_at(data, position)
        if read is None:
            if complete:
                break  # a damaged summary: the data section was read whole
            if not started:
                raise MissionError("not an MCAP run log (its header cannot be read)", path_text)
            resume = _next_chunk(data, position + 1)
            if resume is None:
                cut = (f"its record at byte {position:,} of {len(data):,} is cut short or "
                       "damaged, and nothing readable follows")
                break
            damaged_at.append(len(found))
            position = resume
            continue
        end, records = read
        for record in records:
            if isinstance(record, Header):
                started = True
            elif isinstance(record, Channel):
                channels[record.id] = record
            elif isinstance(record, Message):
                found.append((record.channel_id, record.log_time, record.data))
            elif isinstance(record, DataEnd):
                complete = True  # the summary follows: its channels may name lost ones
            elif isinstance(record, Footer):
                break
        if not started:
            raise MissionError("not an MCAP run log (it has no header)", path_text)
        position = end
    lost = []
    for index in damaged_at:
        after = found[index - 1][1] if index > 0 else None
        before = found[index][1] if index < len(found) else None
        lost.append((after, before))
    messages = [(channels[channel].topic, log_time, payload)
                for channel, log_time, payload in found if channel in channels]
    messages.sort(key=lambda message: message[1])
    return _Salvage(messages, complete, lost, cut)


def _next_chunk(data: bytes, start: int) -> int | None:
    """The offset of the first record at or after `start` that reads as a whole chunk."""
    position = data.find(bytes([Opcode.CHUNK]), start)
    while position != -1 and _record_at(data, position, chunk_only=True) is None:
        position = data.find(bytes([Opcode.CHUNK]), position + 1)
    return None if position == -1 else position


@dataclass(frozen=True)
class _Segment:
    """One file of a run log, decoded: its mission payload and its other payloads in
    log-time order as (topic, kind, payload); `lost_s` the mission-time (from, to) spans of
    its damaged chunks (None: to its end)."""

    path: str
    mission_payload: MissionPayload
    payloads: list[tuple[str, str, Any]]
    complete: bool
    lost_s: tuple[tuple[float, float | None], ...] = ()


def _read_segment(path: str | Path) -> _Segment:
    path_text = str(path)
    try:
        stream = Path(path).open("rb")
    except OSError as error:
        raise MissionError(f"cannot read the run log: {error.strerror}", path_text) from None
    with stream:
        try:
            salvage = _Salvage(_indexed_messages(stream), True, [], None)
        # A cut or corrupted file fails inside mcap (and zstandard) in many ways: McapError,
        # struct.error, ZstdError, UnicodeDecodeError, KeyError... all mean "no usable index".
        except Exception:
            stream.seek(0)
            salvage = _salvaged_messages(stream.read(), path_text)
    mission_payload: MissionPayload | None = None
    payloads: list[tuple[str, str, Any]] = []
    for topic, log_time_ns, data in salvage.messages:
        kind = topic_kind(topic)
        if kind is None:
            continue
        try:
            payload = decode(kind, data)
        except BadPayload as error:
            raise MissionError(
                f"{topic} message logged at {log_time_ns} ns is not a valid "
                f"{kind} payload: {error.reason}", path_text) from None
        if kind != "mission":
            payloads.append((topic, kind, payload))
        elif mission_payload is None:
            mission_payload = payload
    if mission_payload is None:
        if salvage.lost_ns:
            raise MissionError(f"the run log's {MISSION_TOPIC} message is in a damaged chunk "
                               "(later chunks read), and nothing of the run is judged "
                               "without it", path_text)
        if salvage.cut is not None:
            raise MissionError(f"the run log ends before its {MISSION_TOPIC} message can be "
                               f"read: {salvage.cut}", path_text)
        if not salvage.complete:
            raise MissionError(f"the run log ends before its {MISSION_TOPIC} message: the "
                               "recording was cut short before anything was saved", path_text)
        raise MissionError(f"the run log has no {MISSION_TOPIC} message; is it an eventstl "
                           "run log?", path_text)
    t0_ns = int(mission_payload.t0)
    lost_s = tuple(((after - t0_ns) / 1e9, None if before is None else (before - t0_ns) / 1e9)
                   for after, before in salvage.lost_ns if after is not None)
    return _Segment(path_text, mission_payload, payloads, salvage.complete, lost_s)


def _same_run(first: MissionPayload, other: MissionPayload) -> bool:
    return first.t0 == other.t0 and first.source == other.source


def read_run(path: str | Path) -> RunLog:
    """Read a run log written by RunRecorder; anything else is a MissionError naming the file.

    A run that a restarted base station continued is read as one with its segments
    (`RUN.seg1.mcap`, ... beside `path`, those of the same mission and t0; others are stale
    and ignored). A log without its summary (the recorder was killed) is read up to where
    its data ends; the run comes back with `truncated` set when its last segment was cut.
    """
    first = _read_segment(path)
    segments = [first]
    for index in range(1, MAX_SEGMENTS):
        candidate = segment_path(path, index)
        if not candidate.exists():
            break
        segment = _read_segment(candidate)
        if _same_run(first.mission_payload, segment.mission_payload):
            segments.append(segment)
    states: dict[str, list[RobotStatePayload]] = {}
    truths: dict[str, list[TruthPayload]] = {}
    lists: dict[str, list[Any]] = {"events": [], "plan": [], "feedback": []}
    for segment in segments:
        for topic, kind, payload in segment.payloads:
            if kind == "robot_state":
                states.setdefault(robot_of_topic(topic), []).append(payload)
            elif kind == "truth":
                truths.setdefault(robot_of_topic(topic, _TRUTH_PREFIX, _TRUTH_SUFFIX),
                                  []).append(payload)
            else:
                lists[kind].append(payload)
    return RunLog(
        path=first.path,
        mission=mission_from_payload(first.mission_payload),
        mission_payload=first.mission_payload,
        states=states,
        events=lists["events"],
        plans=lists["plan"],
        feedback=lists["feedback"],
        truncated=not segments[-1].complete,
        segments=tuple(segment.path for segment in segments),
        truths=truths,
        lost_s=tuple(span for segment in segments for span in segment.lost_s),
    )

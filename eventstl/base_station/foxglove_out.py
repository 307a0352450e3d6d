"""Foxglove on record and live from one place: the run's payloads, tapped where they are logged.

`FoxgloveTee` stands where the base station's (or the fast simulator's) `RunRecorder` stands: it
logs every run payload as the recorder does, and logs the Foxglove messages `SceneFeed` derives
from it beside them in the same MCAP, and serves both over the Foxglove WebSocket protocol
(`FoxgloveLive`, the foxglove-sdk server) when asked to; so a live view and a recorded run
show the same channels.
"""

from __future__ import annotations

import json
import logging
import threading
import time
from types import TracebackType

import foxglove
import msgspec
from mcap.well_known import MessageEncoding, SchemaEncoding

from eventstl.base_station.recorder import (
    EVENTS_TOPIC,
    FEEDBACK_TOPIC,
    MISSION_TOPIC,
    PLAN_TOPIC,
    RunRecorder,
    robot_of_topic,
    robot_state_topic,
    topic_kind,
)
from eventstl.base_station.scene import FoxgloveMessage, SceneFeed
from eventstl.spec.errors import MissionError
from eventstl.wire.messages import SCHEMAS, decode, encode

log = logging.getLogger(__name__)

DEFAULT_FOXGLOVE_HOST = "127.0.0.1"
MAX_CLIENT_BACKLOG = 256
"""Messages buffered per WebSocket client; a slow viewer loses the oldest, never the run."""


def parse_address(text: str) -> tuple[str, int]:
    """`[HOST:]PORT` as (host, port); HOST defaults to loopback, PORT 0 picks a free one.
    MissionError if malformed."""
    host, _, port_text = text.rpartition(":")
    host = host.strip("[]") or DEFAULT_FOXGLOVE_HOST
    if not port_text.isdigit() or int(port_text) > 65535:
        raise MissionError(f"--foxglove {text!r}: expected [HOST:]PORT with PORT in 0-65535, "
                           "e.g. 8765 or 0.0.0.0:8765")
    return host, int(port_text)


class FoxgloveLive:
    """A Foxglove WebSocket server (foxglove.websocket.v1) with one channel per topic logged.

    Port 0 picks a free port (see `port`). Raises RuntimeError if the server cannot start.
    """

    def __init__(self, host: str, port: int) -> None:
        self.host = host
        self._context = foxglove.Context()
        self._server = foxglove.start_server(name="eventstl", host=host, port=port,
                                             context=self._context,
                                             message_backlog_size=MAX_CLIENT_BACKLOG)
        self._channels: dict[str, foxglove.Channel] = {}

    @property
    def port(self) -> int:
        return self._server.port

    @property
    def url(self) -> str:
        """The address to give Foxglove's "Open connection" dialog."""
        host = f"[{self.host}]" if ":" in self.host else self.host
        return f"ws://{host}:{self.port}"

    @property
    def app_url(self) -> str | None:
        """A link that opens this server in the Foxglove web app (None once stopped)."""
        return self._server.app_url()

    def declare(self, topic: str, schema: foxglove.Schema, message_encoding: str) -> None:
        """Advertise `topic` now. Declare every channel before clients connect: one
        advertised while a client is connecting may refuse that client's subscription."""
        if topic not in self._channels:
            self._channels[topic] = foxglove.Channel(topic, schema=schema,
                                                     message_encoding=message_encoding,
                                                     context=self._context)

    def log(self, message: FoxgloveMessage) -> None:
        self.declare(message.topic, message.schema, message.message_encoding)
        self._channels[message.topic].log(message.data, log_time=message.log_time_ns)

    def close(self) -> None:
        self._server.stop()


_WIRE_SCHEMAS = {
    kind: foxglove.Schema(name=schema["title"], encoding=SchemaEncoding.JSONSchema,
                          data=json.dumps(schema).encode("utf-8"))
    for kind, schema in SCHEMAS.items()
}


class FoxgloveTee:
    """A `RunRecorder` stand-in that also logs, and serves, what Foxglove should show.

    `write`/`write_encoded` may be called from any thread, as the recorder's may. `close`
    closes the recorder and stops the server.
    """

    def __init__(self, feed: SceneFeed, recorder: RunRecorder | None = None,
                 live: FoxgloveLive | None = None) -> None:
        self.feed = feed
        self.recorder = recorder
        self.live = live
        self._lock = threading.Lock()
        self._failed = False
        if live is not None:
            wire_topics = [(MISSION_TOPIC, "mission"), (PLAN_TOPIC, "plan"),
                           (EVENTS_TOPIC, "events"), (FEEDBACK_TOPIC, "feedback")]
            wire_topics += [(robot_state_topic(robot), "robot_state")
                            for robot in feed.mission.robot_names]
            for topic, kind in wire_topics:
                live.declare(topic, _WIRE_SCHEMAS[kind], MessageEncoding.JSON)
            for topic, schema, message_encoding in feed.channels():
                live.declare(topic, schema, message_encoding)

    def write(self, topic: str, payload: msgspec.Struct,
              log_time_ns: int | None = None) -> None:
        """As `RunRecorder.write`: raises ValueError for a topic that is not a run-log topic,
        BadPayload for a payload `encode` refuses."""
        kind = topic_kind(topic)
        if kind is None:
            raise ValueError(f"{topic!r} is not a run-log topic")
        self.write_encoded(topic, kind, encode(kind, payload), log_time_ns)

    def write_encoded(self, topic: str, kind: str, data: bytes,
                      log_time_ns: int | None = None) -> None:
        """As `RunRecorder.write_encoded` (`data` is already checked), plus the scene."""
        log_time = time.time_ns() if log_time_ns is None else int(log_time_ns)
        if self.recorder is not None:
            self.recorder.write_encoded(topic, kind, data, log_time)
        with self._lock:
            if self.live is not None:
                self.live.log(FoxgloveMessage(topic, _WIRE_SCHEMAS[kind], MessageEncoding.JSON,
                                              bytes(data), log_time))
            for message in self._derive(topic, kind, data, log_time):
                if self.recorder is not None:
                    schema = message.schema
                    self.recorder.write_other(message.topic,
                                              (schema.name, schema.encoding, schema.data),
                                              message.message_encoding, message.data,
                                              message.log_time_ns)
                if self.live is not None:
                    self.live.log(message)

    def _derive(self, topic: str, kind: str, data: bytes,
                log_time_ns: int) -> list[FoxgloveMessage]:
        """The scene's messages for one payload; none once the scene has failed, which it
        may only do loudly, never taking the run down with it (the wire channels go on)."""
        if self._failed:
            return []
        try:
            return self.feed.observe(kind, decode(kind, data), log_time_ns,
                                     robot=robot_of_topic(topic))
        except Exception:
            self._failed = True
            log.exception("the Foxglove scene failed on a %s payload: it is off for the rest "
                          "of the run (the run log and the live view keep every wire payload)",
                          kind)
            return []

    def flush_if_due(self) -> None:
        """As `RunRecorder.flush_if_due` (the base calls it every tick)."""
        if self.recorder is not None:
            self.recorder.flush_if_due()

    def close(self) -> None:
        try:
            if self.recorder is not None:
                self.recorder.close()
        finally:
            if self.live is not None:
                self.live.close()

    def __enter__(self) -> FoxgloveTee:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 traceback: TracebackType | None) -> None:
        self.close()

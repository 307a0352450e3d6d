"""Payloads of the wire table: one typed struct per kind, its builder, and strict decoding.

Each kind is a `msgspec.Struct`; its type annotations (with `Meta` bounds) are the single
definition of the payload. `decode` parses and validates untrusted bytes into the struct in
one pass (msgspec's JSON decoder), `encode` serialises one of ours and checks it the same way,
and the recorder stores each struct's JSON Schema (msgspec generates it) as the MCAP channel
schema, so a log always says exactly what its messages are. Unknown fields are allowed (and
dropped), so a newer sender can add fields without breaking older receivers; a different `"v"`
is refused. Integers are JSON integers (`7`, not `7.0`), numbers are finite.

Infinite interval ends (plain `G phi` has b = inf) travel as `null`: JSON has no infinity.

Nothing here needs the mission parser (wire/mission.py builds and reads the mission payload),
so a process that only puts an estop loads no spec, numpy or lark.
"""

from __future__ import annotations

import logging
import math
import re
import threading
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Annotated, Any, Literal

import msgspec

from eventstl.activation import Activation
from eventstl.feedback import FeedbackKind, FeedbackRecord

_log = logging.getLogger(__name__)

WIRE_VERSION = 1
JSON_SCHEMA_DIALECT = "https://json-schema.org/draft/2020-12/schema"

MAX_STATE_FEEDBACK = 64
"""At most this many feedback records ride on one robot state (an agent sends a few)."""
MAX_COMPONENTS = 10_000
"""At most this many component automata (items) in a plan's joint state."""
MAX_ECHOED_ROBOTS = 1_000
"""At most this many robots in a plan's `echo` (far above any team)."""

TimeS = Annotated[float, msgspec.Meta(description="mission time, s since t0")]
EndS = Annotated[float | None,
                 msgspec.Meta(description="s after t_int; null means no end (inf)")]
Metres = Annotated[float, msgspec.Meta(description="m")]
Rad = Annotated[float, msgspec.Meta(description="rad")]
Session = Annotated[str | None, msgspec.Meta(
    description="the sending agent's Zenoh session id (zid), as its liveliness token "
                "alive/robot/ID/ZID names it; absent in logs of older agents")]
Count = Annotated[int, msgspec.Meta(ge=0)]
Triple = tuple[float, float, float]


class _Payload(msgspec.Struct, omit_defaults=True):
    """A payload of the wire: every kind starts with the wire version."""

    v: Literal[1]


class EventPayload(_Payload):
    """Set one environment event (key event/{name})."""

    value: bool


class EventsPayload(_Payload):
    """The base station's current value of every event, on change and at 1 Hz."""

    t: TimeS
    values: dict[str, bool]


class ActivationPayload(msgspec.Struct, kw_only=True):
    """One CBF a plan switches on (spec.abstraction.Activation on the wire)."""

    prop: str
    item: str
    robot: str
    t_int: Annotated[float, msgspec.Meta(description="activation time, mission s")]
    a: Annotated[float, msgspec.Meta(description="window start, s after t_int")]
    b: EndS
    h0: Annotated[float, msgspec.Meta(description="the proposition's h at t_int")]


class PlanPayload(_Payload):
    """The automaton transition the base station chose and the CBFs it switches on."""

    t: TimeS
    seq: Count
    state: Annotated[list[int], msgspec.Meta(
        max_length=MAX_COMPONENTS,
        description="the joint state: one state per component automaton")]
    next: Annotated[list[int], msgspec.Meta(
        max_length=MAX_COMPONENTS,
        description="per component, the destination of the edge aimed for")]
    active: list[ActivationPayload]
    echo: Annotated[dict[str, tuple[float, float]], msgspec.Meta(
        max_length=MAX_ECHOED_ROBOTS,
        description="per robot, [t of its last state (its clock), when the base received it "
                    "(base clock)], mission s: a round trip for the robot's clock-skew "
                    "estimate; absent from older base stations")] = {}


class FeedbackEntry(msgspec.Struct, kw_only=True, omit_defaults=True):
    """A feedback record as it rides on a robot state (a feedback payload without `v`).

    `kind` is a FeedbackKind value, kept a plain string on the wire so a newer sender's new
    kinds do not get whole states dropped by older receivers.
    """

    t: TimeS
    kind: str
    items: Annotated[list[str], msgspec.Meta(description="item names")]
    message: str
    robots: list[str] = []
    events: list[str] = []
    session: Session = None


class FeedbackPayload(FeedbackEntry, kw_only=True):
    """A message to the user about items that cannot be, or were not, satisfied."""

    v: Literal[1]


class RobotStatePayload(_Payload):
    """One robot's pose and health at its control rate."""

    t: TimeS
    x: Metres
    y: Metres
    theta: Rad
    mode: str
    battery: Annotated[float, msgspec.Meta(
        ge=0, le=1, description="charge fraction; null when the robot cannot tell")] | None
    feedback: Annotated[list[FeedbackEntry], msgspec.Meta(max_length=MAX_STATE_FEEDBACK)]
    session: Session = None


class _TimedPose(_Payload):
    t: TimeS
    x: Metres
    y: Metres
    theta: Rad


class MocapPayload(_TimedPose):
    """A pose from motion capture or the simulated world (world frame)."""


class TruthPayload(_TimedPose):
    """A simulated robot's true pose, logged beside its estimate (simulated runs only)."""


class SetPosePayload(_Payload):
    """An operator's measured pose of one robot (key robot/{id}/pose); an agent on odometry
    continues from it, and one whose pose was unknown may drive again."""

    x: Metres
    y: Metres
    theta: Rad


class EstopPayload(_Payload):
    """An operator's stop of every robot now, or its release."""

    stop: bool
    by: Annotated[str | None, msgspec.Meta(
        description="who sends it (an operator's identity), as it says")] = None


class EstopStatePayload(_Payload):
    """The base station's word on the fleet's estop latch, on change and at 1 Hz."""

    stop: Annotated[bool, msgspec.Meta(description="the fleet is estopped (latched)")]
    seq: Annotated[int, msgspec.Meta(
        ge=0, description="how many times the latch changed since the base started")]
    since: Annotated[int | None, msgspec.Meta(
        description="when the latch last changed, Unix ns (base clock); null for a latch "
                    "the base station came back with")]
    by: Annotated[str | None, msgspec.Meta(
        description="who sent the estop or resume, as the sender says")]


class MissionRobot(msgspec.Struct, kw_only=True):
    """One robot of the mission: its start pose (m, m, rad) and speed limits."""

    id: str
    model: str
    start: Triple
    max_speed: Triple | None


class MissionItem(msgspec.Struct, kw_only=True):
    name: str
    text: str


class MissionProposition(msgspec.Struct, kw_only=True, omit_defaults=True):
    name: str
    item: str
    kind: str
    a: float
    b: EndS
    robots: list[str]
    predicate: Annotated[str | None, msgspec.Meta(
        description="its predicates as written, joined by ' & '")] = None


class MissionPayload(_Payload):
    """The running mission; robots re-parse `source`, the rest is for people and tools."""

    name: str
    t0: Annotated[int, msgspec.Meta(description="mission start, Unix ns")]
    source: Annotated[str, msgspec.Meta(description="the mission YAML text")]
    source_path: str
    robots: list[MissionRobot]
    events: list[str]
    items: list[MissionItem]
    propositions: list[MissionProposition]
    rate_hz: Annotated[float, msgspec.Meta(gt=0)]


TYPES: dict[str, type[msgspec.Struct]] = {
    "event": EventPayload,
    "events": EventsPayload,
    "plan": PlanPayload,
    "robot_state": RobotStatePayload,
    "mocap": MocapPayload,
    "truth": TruthPayload,
    "set_pose": SetPosePayload,
    "feedback": FeedbackPayload,
    "estop": EstopPayload,
    "estop_state": EstopStatePayload,
    "mission": MissionPayload,
}
"""The struct of every kind of the wire table (docs/architecture.md)."""

KINDS: tuple[str, ...] = tuple(TYPES)


def _schema(kind: str, payload_type: type[msgspec.Struct]) -> dict[str, Any]:
    """The kind's JSON Schema as msgspec writes it, with the struct at the root (MCAP and
    Foxglove read a root object schema) and the nested structs under $defs."""
    _, components = msgspec.json.schema_components([payload_type],
                                                   ref_template="#/$defs/{name}")
    schema = {"$schema": JSON_SCHEMA_DIALECT,
              **components.pop(payload_type.__name__), "title": f"eventstl.{kind}"}
    if components:
        schema["$defs"] = components
    return schema


SCHEMAS: dict[str, dict[str, Any]] = {kind: _schema(kind, payload_type)
                                      for kind, payload_type in TYPES.items()}
"""The JSON Schema of every kind, as the MCAP channels store it."""


class BadPayload(ValueError):
    """A payload that does not match its kind; `reason` says what is wrong, for the drop log."""

    def __init__(self, kind: str, reason: str) -> None:
        super().__init__(f"bad {kind} payload: {reason}")
        self.kind = kind
        self.reason = reason


_DECODERS = {kind: msgspec.json.Decoder(payload_type) for kind, payload_type in TYPES.items()}
_ENCODER = msgspec.json.Encoder()
_AT = re.compile(r"^(?P<what>.*?)(?: - at `\$(?P<path>[^`]*)`)?$", re.DOTALL)
_MISSING = re.compile(r"^Object missing required field `(?P<name>[^`]*)`$")


_PATH_PART = re.compile(r"\.(\w+)|\[(\d+)\]")
_NOT_FOUND = object()


def _value_at(data: bytes | str, path: str) -> Any:
    """The JSON value at `path` (`active[1].t_int`) of `data`; _NOT_FOUND if there is none
    (or msgspec did not name the key: `values[...]`)."""
    if "[...]" in path:
        return _NOT_FOUND
    try:
        value = msgspec.json.decode(data)
        for name, index in _PATH_PART.findall(f".{path}"):
            value = value[name] if name else value[int(index)]
    except (msgspec.DecodeError, RecursionError, KeyError, IndexError, TypeError):
        return _NOT_FOUND
    return value


def _reason(error: msgspec.ValidationError, data: bytes | str) -> str:
    """msgspec's message as our drop logs say it: `field 'active[1].t_int' must be ...`,
    with the offending value where msgspec does not name it (a bound: `got 1.5`)."""
    match = _AT.match(str(error))
    what, path = match["what"], (match["path"] or "").lstrip(".")
    missing = _MISSING.match(what)
    if missing:
        return f"missing field {(f'{path}.' if path else '') + missing['name']!r}"
    what = (what.replace("`", "").replace("Expected ", "must be ", 1)
            .replace("Number out of range", "must be finite (number out of range)"))
    if ", got " not in what and "out of range" not in what:
        value = _value_at(data, path)
        if value is not _NOT_FOUND:
            shown = repr(value)
            what += f", got {shown if len(shown) <= 40 else shown[:37] + '...'}"
    if not path:
        return f"payload {what.replace('object', 'a JSON object')}"
    return f"field {path!r} {what}"


class _Version(msgspec.Struct):
    """Only the version of a payload, read to say why a payload was refused."""

    v: Any = msgspec.UNSET


_VERSION = msgspec.json.Decoder(_Version)


def _version_problem(data: bytes | str) -> str | None:
    """Why `data` is not of this wire version, or None (also when it is not a JSON object:
    the full decode says so)."""
    try:
        version = _VERSION.decode(data).v
    except (msgspec.DecodeError, msgspec.ValidationError, RecursionError):
        return None
    if version is msgspec.UNSET:
        return "missing field 'v' (the wire version)"
    if version != WIRE_VERSION or type(version) is not int:
        return f"unsupported version {version!r} (this build speaks v{WIRE_VERSION})"
    return None


def _kind_decoder(kind: str) -> msgspec.json.Decoder:
    try:
        return _DECODERS[kind]
    except KeyError:
        raise ValueError(f"unknown payload kind {kind!r} (known: {', '.join(KINDS)})") from None


def decode(kind: str, data: bytes | bytearray | memoryview | str) -> Any:
    """Parse and validate one `kind` payload from the wire into its struct (TYPES[kind]);
    raise BadPayload saying why not. Accepts anything `bytes()` accepts (a `zenoh.ZBytes`)."""
    decoder = _kind_decoder(kind)
    if not isinstance(data, (bytes, str)):
        data = bytes(data)
    try:
        return decoder.decode(data)
    except msgspec.ValidationError as error:
        raise BadPayload(kind, _version_problem(data) or _reason(error, data)) from None
    except msgspec.DecodeError as error:
        raise BadPayload(kind, f"not JSON ({error})") from None
    except RecursionError:
        raise BadPayload(kind, "JSON nested too deeply") from None


def encode(kind: str, payload: msgspec.Struct) -> bytes:
    """Serialise one of our payloads (compact UTF-8 JSON); raise BadPayload if a receiver
    would refuse it (checked by decoding it back: a NaN or infinity becomes `null`)."""
    decoder = _kind_decoder(kind)
    if type(payload) is not TYPES[kind]:
        raise TypeError(f"a {kind} payload is a {TYPES[kind].__name__}, "
                        f"got {type(payload).__name__}")
    try:
        data = _ENCODER.encode(payload)
        decoder.decode(data)
    except msgspec.ValidationError as error:
        reason = _version_problem(data) or _reason(error, data)
        raise BadPayload(kind, reason + (" (NaN and infinity are written as null)"
                                         if reason.endswith("got null") else "")) from None
    except TypeError as error:  # a value JSON cannot hold
        raise BadPayload(kind, str(error)) from None
    return data


# --- builders --------------------------------------------------------------------------------


def end_to_wire(value: float) -> float | None:
    """An interval end (s) as the wire carries it: null for inf."""
    return None if math.isinf(value) else float(value)


def end_from_wire(value: float | None) -> float:
    return math.inf if value is None else float(value)


def event_payload(value: bool) -> EventPayload:
    return EventPayload(v=WIRE_VERSION, value=bool(value))


def events_payload(t_s: float, values: Mapping[str, bool]) -> EventsPayload:
    return EventsPayload(v=WIRE_VERSION, t=float(t_s),
                         values={name: bool(value) for name, value in values.items()})


def activation_to_payload(activation: Activation) -> ActivationPayload:
    return ActivationPayload(prop=activation.prop, item=activation.item, robot=activation.robot,
                             t_int=float(activation.t_int), a=float(activation.a),
                             b=end_to_wire(activation.b), h0=float(activation.h0))


def activation_from_payload(entry: ActivationPayload) -> Activation:
    return Activation(prop=entry.prop, item=entry.item, robot=entry.robot,
                      t_int=float(entry.t_int), a=float(entry.a), b=end_from_wire(entry.b),
                      h0=float(entry.h0))


def plan_payload(
    t_s: float, seq: int, state: Sequence[int], next_state: Sequence[int],
    active: Sequence[Activation], *, encoded_active: list[ActivationPayload] | None = None,
    echo: Mapping[str, tuple[float, float]] | None = None,
) -> PlanPayload:
    """The plan broadcast: the joint automaton `state`, the chosen `next_state` (one entry per
    component automaton), and the active CBFs. `encoded_active`, if given, is `active`
    already converted (a heartbeat re-sends the same hundreds of activations). `echo`: per
    robot, (t of its last state, base mission time it arrived) in s."""
    if encoded_active is None:
        encoded_active = [activation_to_payload(activation) for activation in active]
    return PlanPayload(v=WIRE_VERSION, t=float(t_s), seq=int(seq),
                       state=[int(value) for value in state],
                       next=[int(value) for value in next_state], active=encoded_active,
                       echo={robot: (float(sent), float(received))
                             for robot, (sent, received) in (echo or {}).items()})


def plan_activations(payload: PlanPayload) -> tuple[Activation, ...]:
    """The activations of a (decoded) plan."""
    return tuple(activation_from_payload(entry) for entry in payload.active)


def robot_state_payload(
    t_s: float,
    x_m: float,
    y_m: float,
    theta_rad: float,
    mode: str,
    battery: float | None,
    feedback: Sequence[FeedbackEntry] = (),
    session_id: str | None = None,
) -> RobotStatePayload:
    """A robot's state; `battery` is the charge fraction 0..1, None if unknown; `session_id`
    the agent's Zenoh session, for the base station to check it is the robot's live one."""
    return RobotStatePayload(
        v=WIRE_VERSION, t=float(t_s), x=float(x_m), y=float(y_m), theta=float(theta_rad),
        mode=mode, battery=None if battery is None else float(battery),
        feedback=[feedback_entry(entry) for entry in feedback], session=session_id)


def mocap_payload(t_s: float, x_m: float, y_m: float, theta_rad: float) -> MocapPayload:
    return MocapPayload(v=WIRE_VERSION, t=float(t_s), x=float(x_m), y=float(y_m),
                        theta=float(theta_rad))


def set_pose_payload(x_m: float, y_m: float, theta_rad: float) -> SetPosePayload:
    return SetPosePayload(v=WIRE_VERSION, x=float(x_m), y=float(y_m), theta=float(theta_rad))


def truth_payload(t_s: float, x_m: float, y_m: float, theta_rad: float) -> TruthPayload:
    """A simulated robot's true pose at mission time t_s."""
    return TruthPayload(v=WIRE_VERSION, t=float(t_s), x=float(x_m), y=float(y_m),
                        theta=float(theta_rad))


def feedback_payload(
    t_s: float, kind: FeedbackKind, items: Sequence[str], message: str,
    robots: Sequence[str] = (),
) -> FeedbackPayload:
    return FeedbackPayload(v=WIRE_VERSION, t=float(t_s), kind=kind.value, items=list(items),
                           message=message, robots=list(robots))


def feedback_from_record(record: FeedbackRecord) -> FeedbackPayload:
    """The wire payload of a feedback record from the planner or a controller."""
    return FeedbackPayload(v=WIRE_VERSION, t=float(record.t), kind=record.kind.value,
                           items=list(record.items), message=record.message,
                           robots=list(record.robots), events=list(record.events))


def feedback_entry(feedback: FeedbackEntry) -> FeedbackEntry:
    """`feedback` as it rides on a robot state: the same record without the version."""
    if type(feedback) is FeedbackEntry:
        return feedback
    return FeedbackEntry(t=feedback.t, kind=feedback.kind, items=feedback.items,
                         message=feedback.message, robots=feedback.robots,
                         events=feedback.events, session=feedback.session)


def estop_payload(stop: bool, by: str | None = None) -> EstopPayload:
    """An operator's estop (True) or resume (False); `by` names who sends it."""
    return EstopPayload(v=WIRE_VERSION, stop=bool(stop), by=by)


def estop_state_payload(stop: bool, seq: int, since_ns: int | None,
                        by: str | None) -> EstopStatePayload:
    """The base station's broadcast of the fleet's estop latch."""
    return EstopStatePayload(v=WIRE_VERSION, stop=bool(stop), seq=int(seq),
                             since=None if since_ns is None else int(since_ns), by=by)


# --- dropping bad payloads -------------------------------------------------------------------


@dataclass(frozen=True)
class DropRecord:
    """How many payloads on one key were dropped, and why the last one was."""

    count: int
    last_reason: str


DROP_KEYS_KEPT = 64
"""How many distinct keys a DropCounter names; drops on further keys share one record."""
OTHER_KEYS = "(other keys)"
"""The key of the shared record, once DROP_KEYS_KEPT keys are named."""


class DropCounter:
    """Counts malformed payloads per key so subscribers drop them instead of dying.

    The first drop on each key is logged as a warning; later ones are only counted, so a
    misbehaving sender at 50 Hz cannot flood the log. At most `max_keys` keys are named (a
    flood on distinct keys cannot grow it); drops on others are counted under OTHER_KEYS.
    Thread-safe: Zenoh calls subscriber callbacks from its own threads.
    """

    def __init__(self, max_keys: int = DROP_KEYS_KEPT) -> None:
        self._lock = threading.Lock()
        self._records: dict[str, DropRecord] = {}
        self._max_keys = max_keys

    def drop(self, key: str, reason: str) -> DropRecord:
        """Count one dropped payload on `key`; returns the key's updated record."""
        with self._lock:
            if key not in self._records and len(self._records) >= self._max_keys:
                reason = f"on {key}: {reason}"
                key = OTHER_KEYS
            previous = self._records.get(key)
            record = DropRecord(count=1 if previous is None else previous.count + 1,
                                last_reason=reason)
            self._records[key] = record
        if previous is None:
            _log.warning("dropping malformed payload on %s: %s", key, reason)
        return record

    def refuse(self, key: str, problem: str | None) -> bool:
        """Count a drop on `key` if there is a `problem`; True if there was."""
        if problem is None:
            return False
        self.drop(key, problem)
        return True

    def decode(self, kind: str, key: str, data: bytes | bytearray | memoryview | str
               ) -> Any:
        """`decode(kind, data)`, or None after counting the drop if the payload is bad."""
        try:
            return decode(kind, data)
        except BadPayload as error:
            self.drop(key, error.reason)
            return None

    def snapshot(self) -> dict[str, DropRecord]:
        with self._lock:
            return dict(self._records)

    @property
    def total(self) -> int:
        with self._lock:
            return sum(record.count for record in self._records.values())

    def summary(self) -> str:
        """One line per key, for status displays and shutdown reports; empty if none dropped."""
        return "\n".join(
            f"dropped {record.count} malformed payload(s) on {key}: last {record.last_reason}"
            for key, record in sorted(self.snapshot().items())
        )

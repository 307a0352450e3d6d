"""JSON payloads of the wire table: builders, one JSON Schema per kind, and strict decoding.

The schemas are the single definition of each payload: `decode` checks incoming bytes against
them in full (they are untrusted), and the recorder stores them as the MCAP channel schemas, so
a log always says exactly what its messages are. `encode` serialises our own payloads, which
the builders below make and the tests prove schema-valid; on that hot path it checks only the
top level (version, every field present with its JSON type), and `strict=True` asks for the
full check. Only the JSON Schema keywords used below are interpreted (type, const, minimum,
maximum, exclusiveMinimum, minItems, maxItems, properties, required, additionalProperties,
items). Unknown fields are allowed, so a newer sender can add fields without breaking older
receivers; a different `"v"` is refused.

Infinite interval ends (plain `G phi` has b = inf) travel as `null`: JSON has no infinity.
"""

from __future__ import annotations

import json
import logging
import math
import threading
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

from eventstl.feedback import FeedbackKind, FeedbackRecord
from eventstl.spec.abstraction import Abstraction, Activation, Proposition, abstract
from eventstl.spec.ast import Mission
from eventstl.spec.mission import parse_mission_text

_log = logging.getLogger(__name__)

WIRE_VERSION = 1
JSON_SCHEMA_DIALECT = "https://json-schema.org/draft/2020-12/schema"

MAX_STATE_FEEDBACK = 64
"""At most this many feedback records ride on one robot state (an agent sends a few)."""

_NUMBER = {"type": "number"}
_INTEGER = {"type": "integer"}
_STRING = {"type": "string"}
_BOOLEAN = {"type": "boolean"}
_TIME_S = {"type": "number", "description": "mission time, s since t0"}
_END_S = {"type": ["number", "null"], "description": "s after t_int; null means no end (inf)"}


def _object(properties: dict[str, Any], optional: dict[str, Any] | None = None
            ) -> dict[str, Any]:
    """An object schema requiring `properties`, describing `optional` ones (others allowed)."""
    return {"type": "object", "properties": {**properties, **(optional or {})},
            "required": list(properties)}


def _payload_schema(kind: str, description: str, fields: dict[str, Any],
                    optional: dict[str, Any] | None = None) -> dict[str, Any]:
    return {
        "$schema": JSON_SCHEMA_DIALECT,
        "title": f"eventstl.{kind}",
        "description": description,
        **_object({"v": {"const": WIRE_VERSION}, **fields}, optional),
    }


_SESSION = {"type": "string", "description": "the sending agent's Zenoh session id (zid), as "
                                              "its liveliness token alive/robot/ID/ZID names it; "
                                              "absent in logs of older agents"}
_BY = {"type": "string", "description": "who sends it (an operator's identity), as it says"}


_ACTIVATION = _object(
    {
        "prop": _STRING,
        "item": _STRING,
        "robot": _STRING,
        "t_int": {"type": "number", "description": "activation time, mission s"},
        "a": {"type": "number", "description": "window start, s after t_int"},
        "b": _END_S,
        "h0": {"type": "number", "description": "the proposition's h at t_int"},
    }
)

MAX_COMPONENTS = 10_000
MAX_ECHOED_ROBOTS = 1_000
"""Robots a plan's `echo` may name (far above any team)."""
"""At most this many component automata (items) in a plan's joint state."""

_POSE = {
    "x": {"type": "number", "description": "m"},
    "y": {"type": "number", "description": "m"},
    "theta": {"type": "number", "description": "rad"},
}
"""The pose fields of state, mocap, truth and set_pose payloads (world frame)."""

_TRIPLE = {"type": "array", "items": _NUMBER, "minItems": 3, "maxItems": 3}

SCHEMAS: dict[str, dict[str, Any]] = {
    "event": _payload_schema(
        "event", "Set one environment event (key event/{name}).", {"value": _BOOLEAN}
    ),
    "events": _payload_schema(
        "events",
        "The base station's current value of every event, on change and at 1 Hz.",
        {"t": _TIME_S, "values": {"type": "object", "additionalProperties": _BOOLEAN}},
    ),
    "plan": _payload_schema(
        "plan",
        "The automaton transition the base station chose and the CBFs it switches on.",
        {
            "t": _TIME_S,
            "seq": {"type": "integer", "minimum": 0},
            "state": {"type": "array", "items": _INTEGER, "maxItems": MAX_COMPONENTS,
                      "description": "the joint state: one state per component automaton"},
            "next": {"type": "array", "items": _INTEGER, "maxItems": MAX_COMPONENTS,
                     "description": "per component, the destination of the edge aimed for"},
            "active": {"type": "array", "items": _ACTIVATION},
        },
        optional={"echo": {
            "type": "object", "maxProperties": MAX_ECHOED_ROBOTS,
            "additionalProperties": {"type": "array", "items": _NUMBER,
                                     "minItems": 2, "maxItems": 2},
            "description": "per robot, [t of its last state (its clock), when the base "
                           "received it (base clock)], mission s: a round trip for the "
                           "robot's clock-skew estimate; absent from older base stations"}},
    ),
    "robot_state": _payload_schema(
        "robot_state",
        "One robot's pose and health at its control rate.",
        {
            "t": _TIME_S,
            **_POSE,
            "mode": _STRING,
            "battery": {
                "type": ["number", "null"],
                "minimum": 0,
                "maximum": 1,
                "description": "charge fraction; null when the robot cannot tell",
            },
            "feedback": {"type": "array", "items": {"type": "object"},
                         "maxItems": MAX_STATE_FEEDBACK},
        },
        optional={"session": _SESSION},
    ),
    "mocap": _payload_schema(
        "mocap",
        "A pose from motion capture or the simulated world.",
        {
            "t": _TIME_S,
            **_POSE,
        },
    ),
    "truth": _payload_schema(
        "truth",
        "A simulated robot's true pose, logged beside its estimate (simulated runs only).",
        {
            "t": _TIME_S,
            **_POSE,
        },
    ),
    "set_pose": _payload_schema(
        "set_pose",
        "An operator's measured pose of one robot (key robot/{id}/pose); an agent on odometry "
        "continues from it, and one whose pose was unknown may drive again.",
        {
            **_POSE,
        },
    ),
    "feedback": _payload_schema(
        "feedback",
        "A message to the user about items that cannot be, or were not, satisfied.",
        {
            "t": _TIME_S,
            "kind": _STRING,
            "items": {"type": "array", "items": _STRING, "description": "item names"},
            "message": _STRING,
        },
        optional={"session": _SESSION},
    ),
    "estop": _payload_schema("estop", "An operator's stop of every robot now, or its release.",
                             {"stop": _BOOLEAN}, optional={"by": _BY}),
    "estop_state": _payload_schema(
        "estop_state",
        "The base station's word on the fleet's estop latch, on change and at 1 Hz.",
        {
            "stop": {"type": "boolean", "description": "the fleet is estopped (latched)"},
            "seq": {"type": "integer", "minimum": 0,
                    "description": "how many times the latch changed since the base started"},
            "since": {"type": ["integer", "null"],
                      "description": "when the latch last changed, Unix ns (base clock); null "
                                     "for a latch the base station came back with"},
            "by": {"type": ["string", "null"],
                   "description": "who sent the estop or resume, as the sender says"},
        },
    ),
    "mission": _payload_schema(
        "mission",
        "The running mission; robots re-parse `source`, the rest is for people and tools.",
        {
            "name": _STRING,
            "t0": {"type": "integer", "description": "mission start, Unix ns"},
            "source": {"type": "string", "description": "the mission YAML text"},
            "source_path": _STRING,
            "robots": {
                "type": "array",
                "items": _object(
                    {
                        "id": _STRING,
                        "model": _STRING,
                        "start": _TRIPLE,
                        "max_speed": {**_TRIPLE, "type": ["array", "null"]},
                    }
                ),
            },
            "events": {"type": "array", "items": _STRING},
            "items": {"type": "array", "items": _object({"name": _STRING, "text": _STRING})},
            "propositions": {
                "type": "array",
                "items": _object(
                    {
                        "name": _STRING,
                        "item": _STRING,
                        "kind": _STRING,
                        "a": _NUMBER,
                        "b": _END_S,
                        "robots": {"type": "array", "items": _STRING},
                    },
                    optional={
                        "predicate": {
                            "type": "string",
                            "description": "its predicates as written, joined by ' & '",
                        },
                    },
                ),
            },
            "rate_hz": {"type": "number", "exclusiveMinimum": 0},
        },
    ),
}

KINDS: tuple[str, ...] = tuple(SCHEMAS)


class BadPayload(ValueError):
    """A payload that does not match its kind; `reason` says what is wrong, for the drop log."""

    def __init__(self, kind: str, reason: str) -> None:
        super().__init__(f"bad {kind} payload: {reason}")
        self.kind = kind
        self.reason = reason


# --- validation ------------------------------------------------------------------------------

_JSON_TYPES = {
    "object": lambda value: isinstance(value, dict),
    "array": lambda value: isinstance(value, list),
    "string": lambda value: isinstance(value, str),
    "boolean": lambda value: isinstance(value, bool),
    # As in JSON Schema, 3.0 is an integer: some JSON writers print every number as a float.
    "integer": lambda value: (isinstance(value, int) and not isinstance(value, bool))
    or (isinstance(value, float) and value.is_integer()),
    "number": lambda value: isinstance(value, (int, float)) and not isinstance(value, bool),
    "null": lambda value: value is None,
}


def _json_type(value: Any) -> str:
    for name in ("object", "array", "string", "boolean", "integer", "number", "null"):
        if _JSON_TYPES[name](value):
            return name
    return type(value).__name__


def _problem(value: Any, schema: Mapping[str, Any], where: str | tuple = "") -> str | None:
    """The first way `value` breaks `schema` (a reason naming the field), or None.

    `where` is the field's path, as text or as parts (names and indices) that are joined only
    when something is wrong: a plan of hundreds of activations is read back from every log.
    """
    if "const" in schema and not (
        value == schema["const"] and _json_type(value) == _json_type(schema["const"])
    ):
        return f"{_field(where)} must be {schema['const']!r}, got {value!r}"
    if "type" in schema:
        allowed = schema["type"] if isinstance(schema["type"], list) else [schema["type"]]
        if not any(_JSON_TYPES[name](value) for name in allowed):
            return f"{_field(where)} must be {' or '.join(allowed)}, got {_json_type(value)}"
    if _JSON_TYPES["number"](value):
        if isinstance(value, float) and not math.isfinite(value):
            return f"{_field(where)} must be finite, got {value!r}"
        if "minimum" in schema and value < schema["minimum"]:
            return f"{_field(where)} must be >= {schema['minimum']}, got {value!r}"
        if "maximum" in schema and value > schema["maximum"]:
            return f"{_field(where)} must be <= {schema['maximum']}, got {value!r}"
        if "exclusiveMinimum" in schema and value <= schema["exclusiveMinimum"]:
            return f"{_field(where)} must be > {schema['exclusiveMinimum']}, got {value!r}"
    if isinstance(value, list):
        if "minItems" in schema and len(value) < schema["minItems"]:
            return (f"{_field(where)} needs at least {schema['minItems']} entries, "
                    f"got {len(value)}")
        if "maxItems" in schema and len(value) > schema["maxItems"]:
            return (f"{_field(where)} allows at most {schema['maxItems']} entries, "
                    f"got {len(value)}")
        if "items" in schema:
            parts = _parts(where)
            for index, entry in enumerate(value):
                problem = _problem(entry, schema["items"], (*parts, index))
                if problem:
                    return problem
    if isinstance(value, dict):
        if "maxProperties" in schema and len(value) > schema["maxProperties"]:
            return (f"{_field(where)} allows at most {schema['maxProperties']} fields, "
                    f"got {len(value)}")
        for name in schema.get("required", ()):
            if name not in value:
                return f"missing field {_path((*_parts(where), name))!r}"
        properties = schema.get("properties", {})
        extra_schema = schema.get("additionalProperties")
        parts = _parts(where)
        for name, entry in value.items():
            entry_schema = properties.get(name, extra_schema)
            if entry_schema is not None:
                problem = _problem(entry, entry_schema, (*parts, name))
                if problem:
                    return problem
    return None


def _compile(schema: Mapping[str, Any]) -> Callable[[Any], bool]:
    """A check that is True exactly when `_problem(value, schema)` is None, without building
    reasons or paths: the fast path for valid payloads (the reason is found only on failure)."""
    constant = schema.get("const", _NO_CONSTANT)
    constant_type = None if constant is _NO_CONSTANT else _json_type(constant)
    names = schema.get("type", [])
    tests = [_JSON_TYPES[name] for name in (names if isinstance(names, list) else [names])]
    type_ok = tests[0] if len(tests) == 1 else (
        (lambda value: any(test(value) for test in tests)) if tests else None)
    minimum = schema.get("minimum", -math.inf)
    maximum = schema.get("maximum", math.inf)
    above = schema.get("exclusiveMinimum", -math.inf)
    bounded = any(key in schema for key in ("minimum", "maximum", "exclusiveMinimum"))
    is_number = _JSON_TYPES["number"]
    items = _compile(schema["items"]) if "items" in schema else None
    least, most = schema.get("minItems", 0), schema.get("maxItems", math.inf)
    required = tuple(schema.get("required", ()))
    properties = {name: _compile(entry) for name, entry in schema.get("properties", {}).items()}
    extra = (_compile(schema["additionalProperties"])
             if isinstance(schema.get("additionalProperties"), Mapping) else None)
    most_fields = schema.get("maxProperties", math.inf)
    check_object = bool(required or properties or extra or "maxProperties" in schema)

    def check(value: Any) -> bool:
        if constant_type is not None and not (
                value == constant and _json_type(value) == constant_type):
            return False
        if type_ok is not None and not type_ok(value):
            return False
        if isinstance(value, float) and not math.isfinite(value):
            return False
        if bounded and is_number(value) and not (
                minimum <= value <= maximum and value > above):
            return False
        if isinstance(value, list):
            if not least <= len(value) <= most:
                return False
            if items is not None:
                for entry in value:
                    if not items(entry):
                        return False
        elif check_object and isinstance(value, dict):
            if len(value) > most_fields:
                return False
            for name in required:
                if name not in value:
                    return False
            for name, entry in value.items():
                entry_check = properties.get(name, extra)
                if entry_check is not None and not entry_check(entry):
                    return False
        return True

    return check


_NO_CONSTANT = object()


def _parts(where: str | tuple) -> tuple:
    return (where,) if isinstance(where, str) and where else where or ()


def _path(parts: tuple) -> str:
    """`active[1].t_int` from ('active', 1, 't_int')."""
    text = ""
    for part in parts:
        if isinstance(part, int):
            text += f"[{part}]"
        else:
            text += f".{part}" if text else part
    return text


def _field(where: str | tuple) -> str:
    path = _path(_parts(where))
    return f"field {path!r}" if path else "payload"


def _schema(kind: str) -> dict[str, Any]:
    try:
        return SCHEMAS[kind]
    except KeyError:
        raise ValueError(f"unknown payload kind {kind!r} (known: {', '.join(KINDS)})") from None


def validate(kind: str, payload: Any) -> dict[str, Any]:
    """Return `payload` if it is a valid `kind` payload, else raise BadPayload."""
    schema = _schema(kind)
    if _version_problem(payload) is None and _CHECKS[kind](payload):
        return payload
    problem = _version_problem(payload) or _problem(payload, schema, "")
    if problem:
        raise BadPayload(kind, problem)
    return payload


def _version_problem(payload: Any) -> str | None:
    """Why `payload` is not a JSON object of this wire version, or None."""
    if not isinstance(payload, dict):
        return f"expected a JSON object, got {_json_type(payload)}"
    if "v" not in payload:
        return "missing field 'v' (the wire version)"
    if payload["v"] != WIRE_VERSION or _json_type(payload["v"]) != "integer":
        return f"unsupported version {payload['v']!r} (this build speaks v{WIRE_VERSION})"
    return None


# The Python types that plainly hold each JSON type; anything else (3.0 as an integer, a bool
# where a number is asked) is judged by `_problem`.
_PLAIN_TYPES: dict[str, tuple[type, ...]] = {
    "object": (dict,), "array": (list,), "string": (str,), "boolean": (bool,),
    "integer": (int,), "number": (int, float), "null": (type(None),),
}


@dataclass(frozen=True)
class _TopLevelField:
    """One top-level field of a kind with its JSON type, ready for a quick isinstance check."""

    name: str
    schema: dict[str, Any]
    plain_types: tuple[type, ...]
    takes_bool: bool
    required: bool


def _top_level_fields(schema: Mapping[str, Any]) -> tuple[_TopLevelField, ...]:
    fields = []
    for name, field_schema in schema["properties"].items():
        if "type" not in field_schema:
            continue  # "v", checked by _version_problem
        allowed = field_schema["type"] if isinstance(field_schema["type"], list) \
            else [field_schema["type"]]
        plain = tuple(python_type for json_type in allowed
                      for python_type in _PLAIN_TYPES[json_type])
        fields.append(_TopLevelField(name, {"type": allowed}, plain, "boolean" in allowed,
                                     name in schema["required"]))
    return tuple(fields)


_TOP_LEVEL_FIELDS = {kind: _top_level_fields(schema) for kind, schema in SCHEMAS.items()}
_CHECKS = {kind: _compile(schema) for kind, schema in SCHEMAS.items()}


def _top_level_problem(payload: dict[str, Any], kind: str) -> str | None:
    """The first top-level field of `payload` that is missing, of the wrong JSON type or not
    finite; nested values are not looked at."""
    for field in _TOP_LEVEL_FIELDS[kind]:
        if field.name not in payload:
            if not field.required:
                continue
            return f"missing field {field.name!r}"
        value = payload[field.name]
        plain = isinstance(value, field.plain_types) and (
            field.takes_bool or value.__class__ is not bool)
        if not plain or (value.__class__ is float and not math.isfinite(value)):
            problem = _problem(value, field.schema, field.name)
            if problem:
                return problem
    return None


def _refuse_constant(name: str) -> float:
    raise ValueError(f"non-standard JSON number {name}")


def decode(kind: str, data: bytes | bytearray | memoryview | str) -> dict[str, Any]:
    """Parse and validate one `kind` payload from the wire; raise BadPayload saying why not.

    Accepts anything `bytes()` accepts, including a `zenoh.ZBytes`.
    """
    _schema(kind)
    if isinstance(data, str):
        text = data
    else:
        try:
            text = bytes(data).decode("utf-8")
        except UnicodeDecodeError as error:
            raise BadPayload(kind, f"not UTF-8 text ({error.reason} at byte {error.start})") \
                from None
    try:
        payload = json.loads(text, parse_constant=_refuse_constant)
    except ValueError as error:
        raise BadPayload(kind, f"not JSON ({error})") from None
    except RecursionError:
        raise BadPayload(kind, "JSON nested too deeply") from None
    return validate(kind, payload)


def encode(kind: str, payload: Mapping[str, Any], strict: bool = False) -> bytes:
    """Serialise one of our payloads (compact UTF-8 JSON); raise BadPayload if it is wrong.

    Checks the version and the top-level fields (present, of their JSON type, finite), and,
    through the JSON writer, that no number anywhere is NaN or infinite. `strict=True` checks
    the whole schema as `decode` does, at several times the cost (a plan with ten
    activations: ~7x).
    """
    schema = _schema(kind)
    payload = dict(payload)
    problem = _version_problem(payload) or (
        _problem(payload, schema, "") if strict else _top_level_problem(payload, kind))
    if problem:
        raise BadPayload(kind, problem)
    try:
        return json.dumps(payload, separators=(",", ":"), allow_nan=False).encode("utf-8")
    except (TypeError, ValueError) as error:  # a value JSON cannot hold, NaN, infinity
        raise BadPayload(kind, str(error)) from None


# --- builders --------------------------------------------------------------------------------


def _end_to_wire(value: float) -> float | None:
    return None if math.isinf(value) else float(value)


def _end_from_wire(value: float | None) -> float:
    return math.inf if value is None else float(value)


def event_payload(value: bool) -> dict[str, Any]:
    return {"v": WIRE_VERSION, "value": bool(value)}


def events_payload(t_s: float, values: Mapping[str, bool]) -> dict[str, Any]:
    return {"v": WIRE_VERSION, "t": float(t_s),
            "values": {name: bool(value) for name, value in values.items()}}


def activation_to_payload(activation: Activation) -> dict[str, Any]:
    return {
        "prop": activation.prop,
        "item": activation.item,
        "robot": activation.robot,
        "t_int": float(activation.t_int),
        "a": float(activation.a),
        "b": _end_to_wire(activation.b),
        "h0": float(activation.h0),
    }


def activation_from_payload(entry: Mapping[str, Any]) -> Activation:
    return Activation(
        prop=entry["prop"],
        item=entry["item"],
        robot=entry["robot"],
        t_int=float(entry["t_int"]),
        a=float(entry["a"]),
        b=_end_from_wire(entry["b"]),
        h0=float(entry["h0"]),
    )


def plan_payload(
    t_s: float, seq: int, state: Sequence[int], next_state: Sequence[int],
    active: Sequence[Activation], *, encoded_active: list[dict[str, Any]] | None = None,
    echo: Mapping[str, tuple[float, float]] | None = None,
) -> dict[str, Any]:
    """The plan broadcast: the joint automaton `state`, the chosen `next_state` (one entry per
    component automaton), and the active CBFs. `encoded_active`, if given, is `active`
    already encoded (a heartbeat re-sends the same hundreds of activations). `echo`: per
    robot, (t of its last state, base mission time it arrived) in s."""
    if encoded_active is None:
        encoded_active = [activation_to_payload(activation) for activation in active]
    payload = {
        "v": WIRE_VERSION,
        "t": float(t_s),
        "seq": int(seq),
        "state": [int(value) for value in state],
        "next": [int(value) for value in next_state],
        "active": encoded_active,
    }
    if echo:
        payload["echo"] = {robot: [float(sent), float(received)]
                           for robot, (sent, received) in echo.items()}
    return payload


@dataclass(frozen=True)
class PlanBounds:
    """What a plan of one mission may switch on: each (proposition, item, robot) of the
    mission at most once, so at most propositions x robots activations.

    A schema-valid plan can still carry thousands of activations (each one a QP row on the
    robot); `problem` refuses it in O(1) by its length before looking at any entry.
    """

    pairs: frozenset[tuple[str, str, str]]

    @classmethod
    def of(cls, propositions: Sequence[Proposition]) -> PlanBounds:
        return cls(frozenset((prop.name, prop.item, robot)
                             for prop in propositions for robot in prop.robots))

    def problem(self, payload: Mapping[str, Any]) -> str | None:
        """Why a (decoded) plan payload is not a plan of this mission, or None."""
        active = payload["active"]
        if len(active) > len(self.pairs):
            return (f"activates {len(active)} CBFs; the mission has at most "
                    f"{len(self.pairs)} (propositions x robots)")
        seen: set[tuple[str, str, str]] = set()
        for entry in active:
            pair = (entry["prop"], entry["item"], entry["robot"])
            if pair not in self.pairs:
                return (f"activates {pair[0]} of {pair[1]} for {pair[2]}, which the mission "
                        "does not have: is the base station running another mission?")
            if pair in seen:
                return f"activates {pair[0]} for {pair[2]} twice"
            seen.add(pair)
        return None


def plan_activations(payload: Mapping[str, Any]) -> tuple[Activation, ...]:
    """The activations of a (decoded) plan payload."""
    return tuple(activation_from_payload(entry) for entry in payload["active"])


def robot_state_payload(
    t_s: float,
    x_m: float,
    y_m: float,
    theta_rad: float,
    mode: str,
    battery: float | None,
    feedback: Sequence[Mapping[str, Any]] = (),
    session_id: str | None = None,
) -> dict[str, Any]:
    """A robot's state; `battery` is the charge fraction 0..1, None if unknown; `session_id`
    the agent's Zenoh session, for the base station to check it is the robot's live one."""
    payload = {
        "v": WIRE_VERSION,
        "t": float(t_s),
        "x": float(x_m),
        "y": float(y_m),
        "theta": float(theta_rad),
        "mode": mode,
        "battery": None if battery is None else float(battery),
        "feedback": [dict(entry) for entry in feedback],
    }
    if session_id is not None:
        payload["session"] = session_id
    return payload


def mocap_payload(t_s: float, x_m: float, y_m: float, theta_rad: float) -> dict[str, Any]:
    return {"v": WIRE_VERSION, "t": float(t_s), "x": float(x_m), "y": float(y_m),
            "theta": float(theta_rad)}


def set_pose_payload(x_m: float, y_m: float, theta_rad: float) -> dict[str, Any]:
    return {"v": WIRE_VERSION, "x": float(x_m), "y": float(y_m), "theta": float(theta_rad)}


def truth_payload(t_s: float, x_m: float, y_m: float, theta_rad: float) -> dict[str, Any]:
    """A simulated robot's true pose at mission time t_s."""
    return {"v": WIRE_VERSION, "t": float(t_s), "x": float(x_m), "y": float(y_m),
            "theta": float(theta_rad)}


def feedback_payload(
    t_s: float, kind: FeedbackKind, items: Sequence[str], message: str
) -> dict[str, Any]:
    return {"v": WIRE_VERSION, "t": float(t_s), "kind": kind.value, "items": list(items),
            "message": message}


def feedback_from_record(record: FeedbackRecord) -> dict[str, Any]:
    """The wire payload of a feedback record from the planner or a controller."""
    return {"v": WIRE_VERSION, **record.to_dict()}


def estop_payload(stop: bool, by: str | None = None) -> dict[str, Any]:
    """An operator's estop (True) or resume (False); `by` names who sends it."""
    payload: dict[str, Any] = {"v": WIRE_VERSION, "stop": bool(stop)}
    if by is not None:
        payload["by"] = by
    return payload


def estop_state_payload(stop: bool, seq: int, since_ns: int | None,
                        by: str | None) -> dict[str, Any]:
    """The base station's broadcast of the fleet's estop latch (see the `estop_state` schema)."""
    return {"v": WIRE_VERSION, "stop": bool(stop), "seq": int(seq),
            "since": None if since_ns is None else int(since_ns), "by": by}


def mission_payload(
    mission: Mission,
    propositions: Sequence[Proposition],
    t0_ns: int,
    rate_hz: float,
    abstraction: Abstraction | None = None,
) -> dict[str, Any]:
    """The mission as the base station serves it; `t0_ns` is mission start (Unix ns).

    Each proposition carries its predicates' text, looked up in `abstraction` (the one the
    propositions come from); without it the mission is abstracted again (about 1 ms).
    """
    if abstraction is None and propositions:
        abstraction = abstract(mission)
    return {
        "v": WIRE_VERSION,
        "name": mission.name,
        "t0": int(t0_ns),
        "source": mission.source_text,
        "source_path": mission.source_path,
        "robots": [
            {
                "id": robot.name,
                "model": robot.model,
                "start": [float(value) for value in robot.start],
                "max_speed": None if robot.max_speed is None
                else [float(value) for value in robot.max_speed],
            }
            for robot in mission.robots
        ],
        "events": list(mission.events),
        "items": [{"name": item.name, "text": item.text} for item in mission.spec.items],
        "propositions": [
            {
                "name": proposition.name,
                "item": proposition.item,
                "kind": proposition.kind,
                "a": float(proposition.a),
                "b": _end_to_wire(proposition.b),
                "robots": list(proposition.robots),
                "predicate": abstraction.predicate_text(proposition),
            }
            for proposition in propositions
        ],
        "rate_hz": float(rate_hz),
    }


def mission_from_payload(payload: Mapping[str, Any]) -> Mission:
    """The Mission of a (decoded) mission payload, parsed from its source text.

    Parsing the text, not trusting the structured fields, keeps one parser the authority;
    errors point into `source_path` as the base station loaded it.
    """
    return parse_mission_text(payload["source"], payload["source_path"])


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
               ) -> dict[str, Any] | None:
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

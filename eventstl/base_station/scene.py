"""What a run looks like in Foxglove, from the run's payloads alone (no transport).

`SceneFeed` follows the payloads the base station sends and receives (mission, robot states,
plans, events, feedback) and turns them into Foxglove messages, encoded once, for both the run
log and the live WebSocket server (`foxglove_out.FoxgloveTee`):

- `/scene` (`foxglove.SceneUpdate`, on every plan): each robot's body disk with its heading,
  in the robot's own frame; each goal disk and half-plane of the mission's propositions, and
  the separation of each active HOLD item between its two robots, coloured by state (grey
  inactive, blue active, green met, red violated);
- `/tf` (`foxglove.FrameTransforms`, on every robot state): `world` -> robot id;
- `/log` (`foxglove.Log`, on every feedback record);
- `/status` (JSON, on every plan and events broadcast): the automaton's joint state, each
  event, each proposition's h (its robustness now, m or rad) and state, for plots and
  state-transition panels.

A proposition is met once its h >= 0 (REACH) or held through its window (HOLD), violated when a
REACH deadline passes unmet or a HOLD's h < 0 inside its window. The plan dropping a
proposition means the automaton moved past it: met, unless a REACH deadline had passed (the
poses here lag the planner's by up to one state, so the drop is the surer sign). The last
outcome stays shown until the proposition is activated again.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from enum import Enum
from typing import Any

import msgspec
import numpy as np
from foxglove import Schema
from foxglove.messages import (
    ArrowPrimitive,
    Color,
    CubePrimitive,
    CylinderPrimitive,
    FrameTransform,
    FrameTransforms,
    LinePrimitive,
    Log,
    LogLevel,
    Point3,
    Pose,
    Quaternion,
    SceneEntity,
    SceneUpdate,
    TextPrimitive,
    Timestamp,
    Vector3,
)

from eventstl.base_station.core import CompiledMission
from eventstl.feedback import VIOLATION_KINDS, FeedbackKind
from eventstl.geometry import CREATE2_BODY_RADIUS_M, Disk
from eventstl.spec.abstraction import HOLD, REACH, Proposition
from eventstl.spec.ast import Num, Predicate, StateVar
from eventstl.spec.predicates import LARGEST_VALUE, Separation
from eventstl.wire.messages import (
    ActivationPayload,
    FeedbackPayload,
    PlanPayload,
    RobotStatePayload,
)

SCENE_TOPIC = "/scene"
TF_TOPIC = "/tf"
LOG_TOPIC = "/log"
STATUS_TOPIC = "/status"
WORLD_FRAME = "world"

"""A Create 2 is 34 cm across."""
ROBOT_HEIGHT_M = 0.09
REGION_HEIGHT_M = 0.01
HALF_PLANE_MARGIN_M = 2.0
"""How far past the mission's starts and goals a half-plane is drawn."""
LINE_WIDTH_M = 0.03
LABEL_SIZE_M = 0.15

INFO_FEEDBACK = frozenset({FeedbackKind.ROBOT_REJOINED})


class RegionState(Enum):
    """How a proposition stands now, as drawn and as plotted."""

    INACTIVE = "inactive"
    ACTIVE = "active"
    MET = "met"
    VIOLATED = "violated"


STATE_RGBA = {
    RegionState.INACTIVE: (0.6, 0.6, 0.6, 0.25),
    RegionState.ACTIVE: (0.15, 0.45, 0.95, 0.45),
    RegionState.MET: (0.1, 0.75, 0.25, 0.45),
    RegionState.VIOLATED: (0.9, 0.15, 0.1, 0.6),
}
"""Fill colours (red, green, blue, alpha in 0-1) of regions by state; lines are opaque."""
_ROBOT_RGBA = (0.95, 0.95, 0.95, 1.0)
_HEADING_RGBA = (0.1, 0.1, 0.1, 1.0)
_TEXT_RGBA = (1.0, 1.0, 1.0, 1.0)


def _colour(rgba: tuple[float, float, float, float], alpha: float | None = None) -> Color:
    r, g, b, a = rgba
    return Color(r=r, g=g, b=b, a=a if alpha is None else alpha)

STATUS_SCHEMA: dict[str, Any] = {
    "title": "eventstl.status",
    "description": "The automaton state, events and each proposition's robustness, for plots.",
    "type": "object",
    "properties": {
        "t": {"type": "number", "description": "mission time, s since t0"},
        "seq": {"type": "integer"},
        "state": {"type": "array", "items": {"type": "integer"}},
        "next": {"type": "array", "items": {"type": "integer"}},
        "active_items": {"type": "array", "items": {"type": "string"}},
        "events": {"type": "object", "additionalProperties": {"type": "boolean"}},
        "h": {"type": "object", "additionalProperties": {"type": "number"},
              "description": "each proposition's h at the robots' poses (m or rad)"},
        "props": {"type": "object",
                  "additionalProperties": {"enum": [state.value for state in RegionState]}},
        "active": {"type": "string",
                   "description": "the active items joined by ', ' (one value per set, for "
                   "state-transition panels); empty when none"},
        "events_on": {"type": "string", "description": "the events that hold, joined by ', '"},
        "min_h_active": {"type": ["number", "null"],
                         "description": "the least h of the active propositions: how close "
                         "the run is to its current goals (m or rad); null when none is active"},
    },
    "required": ["t", "seq", "state", "next", "active_items", "events", "h", "props", "active",
                 "events_on", "min_h_active"],
}


@dataclass(frozen=True)
class FoxgloveMessage:
    """One encoded message on one Foxglove channel (`data` is `schema`'s encoding)."""

    topic: str
    schema: Schema
    message_encoding: str
    data: bytes
    log_time_ns: int


@dataclass(frozen=True)
class HalfPlane:
    """`ROBOT.axis > bound` (`above`) or `< bound` (m)."""

    robot: str
    axis: str
    bound: float
    above: bool


def half_plane(predicate: Predicate) -> HalfPlane | None:
    """Recognise `R.x op number`, `R.y op number` and their mirrored and negated forms."""
    if isinstance(predicate.lhs, StateVar) and isinstance(predicate.rhs, Num):
        var, bound, above = predicate.lhs, predicate.rhs.value, predicate.op in (">", ">=")
    elif isinstance(predicate.rhs, StateVar) and isinstance(predicate.lhs, Num):
        var, bound, above = predicate.rhs, predicate.lhs.value, predicate.op in ("<", "<=")
    else:
        return None
    if var.field not in ("x", "y"):
        return None
    return HalfPlane(var.robot, var.field, bound, above != predicate.negated)


def _protobuf(message: Any, topic: str, log_time_ns: int) -> FoxgloveMessage:
    return FoxgloveMessage(topic, type(message).get_schema(), "protobuf", message.encode(),
                           log_time_ns)


_STATUS_SCHEMA = Schema(name="eventstl.status", encoding="jsonschema",
                        data=json.dumps(STATUS_SCHEMA).encode("utf-8"))


def _yaw(theta_rad: float) -> Quaternion:
    return Quaternion(x=0.0, y=0.0, z=math.sin(theta_rad / 2), w=math.cos(theta_rad / 2))


def _pose(x_m: float, y_m: float, z_m: float = 0.0, theta_rad: float = 0.0) -> Pose:
    return Pose(position=Vector3(x=x_m, y=y_m, z=z_m), orientation=_yaw(theta_rad))


def _stamp(log_time_ns: int) -> Timestamp:
    return Timestamp(sec=log_time_ns // 1_000_000_000, nsec=log_time_ns % 1_000_000_000)


def _label(text: str, x_m: float, y_m: float) -> TextPrimitive:
    return TextPrimitive(pose=_pose(x_m, y_m, 0.2), billboard=True, font_size=LABEL_SIZE_M,
                         color=_colour(_TEXT_RGBA), text=text)


class SceneFeed:
    """Follows one run's payloads and says what Foxglove should show (see the module doc).

    Not thread-safe: the caller serialises `observe` (FoxgloveTee holds a lock).
    """

    def __init__(self, compiled: CompiledMission) -> None:
        self.mission = compiled.mission
        self.abstraction = compiled.abstraction
        self._robots = self.mission.robot_names
        self._index = {name: k for k, name in enumerate(self._robots)}
        self.poses = np.array([value for robot in self.mission.robots for value in robot.start],
                              dtype=float)
        self.events = {name: False for name in self.mission.events}
        self._props = [prop for prop in self.abstraction.propositions
                       if prop.kind in (REACH, HOLD)]
        self._activation_of: dict[str, tuple[float, ActivationPayload]] = {}
        self._outcome: dict[str, tuple[float, RegionState]] = {}
        self._extent = self._scene_extent()
        self.t0_ns = 0

    def _scene_extent(self) -> tuple[float, float, float, float]:
        """(x min, x max, y min, y max), m: the starts and goal disks, plus a margin."""
        xs = [robot.start[0] for robot in self.mission.robots]
        ys = [robot.start[1] for robot in self.mission.robots]
        for predicate in self.abstraction.predicates:
            if isinstance(predicate.shape, Disk):
                (cx, cy), r = predicate.shape.center, predicate.shape.radius
                xs.extend((cx - r, cx + r))
                ys.extend((cy - r, cy + r))
            plane = half_plane(predicate.predicate)
            if plane is not None:
                (xs if plane.axis == "x" else ys).append(plane.bound)
        return (min(xs) - HALF_PLANE_MARGIN_M, max(xs) + HALF_PLANE_MARGIN_M,
                min(ys) - HALF_PLANE_MARGIN_M, max(ys) + HALF_PLANE_MARGIN_M)

    def channels(self) -> list[tuple[str, Schema, str]]:
        """(topic, schema, message encoding) of every channel `observe` may bring."""
        return [(SCENE_TOPIC, SceneUpdate.get_schema(), "protobuf"),
                (TF_TOPIC, FrameTransforms.get_schema(), "protobuf"),
                (LOG_TOPIC, Log.get_schema(), "protobuf"),
                (STATUS_TOPIC, _STATUS_SCHEMA, "json")]

    # ---- payloads in ---------------------------------------------------------------------------

    def observe(self, kind: str, payload: msgspec.Struct, log_time_ns: int,
                robot: str | None = None) -> list[FoxgloveMessage]:
        """The Foxglove messages one logged payload of `kind` brings (`robot` for
        robot_state); payloads are ones the wire already validated."""
        if kind == "mission":
            self.t0_ns = int(payload.t0)
            return [self._scene(0.0, log_time_ns)]
        if kind == "robot_state":
            return self._robot_state(robot, payload, log_time_ns)
        if kind == "plan":
            self._plan(payload)
            return [self._scene(float(payload.t), log_time_ns),
                    self._status(payload, log_time_ns)]
        if kind == "events":
            self.events.update({name: bool(value) for name, value in payload.values.items()
                                if name in self.events})
            return []
        if kind == "feedback":
            return [self._log(payload, log_time_ns)]
        return []

    def _robot_state(self, robot: str | None, payload: RobotStatePayload,
                     log_time_ns: int) -> list[FoxgloveMessage]:
        index = self._index.get(robot) if robot is not None else None
        if index is None:
            return []
        self.poses[3 * index:3 * index + 3] = (payload.x, payload.y, payload.theta)
        transform = FrameTransform(
            timestamp=_stamp(log_time_ns), parent_frame_id=WORLD_FRAME, child_frame_id=robot,
            translation=Vector3(x=payload.x, y=payload.y, z=0.0),
            rotation=_yaw(payload.theta),
        )
        return [_protobuf(FrameTransforms(transforms=[transform]), TF_TOPIC, log_time_ns)]

    def _plan(self, payload: PlanPayload) -> None:
        """Keep one activation per proposition. One that (re)appears clears the last outcome;
        one the plan drops gets its outcome (module doc)."""
        t = float(payload.t)
        activations: dict[str, tuple[float, ActivationPayload]] = {}
        for entry in payload.active:
            activations.setdefault(entry.prop, (float(entry.t_int), entry))
        for prop in activations.keys() - self._activation_of.keys():
            self._outcome.pop(prop, None)
        for prop in self._activation_of.keys() - activations.keys():
            t_int, entry = self._activation_of[prop]
            if self._outcome.get(prop, (None,))[0] != t_int:
                late = entry.b is not None and t > t_int + float(entry.b)
                reach = self.abstraction.proposition(prop).kind == REACH
                self._outcome[prop] = (t_int, RegionState.VIOLATED if reach and late
                                       else RegionState.MET)
        self._activation_of = activations

    # ---- state ---------------------------------------------------------------------------------

    def h(self, prop: Proposition) -> float:
        """The proposition's h at the current poses: its predicates' minimum (m or rad)."""
        return min(self.abstraction.predicates[index].value(self.poses)
                   for index in prop.predicates)

    def state(self, prop: Proposition, t: float) -> RegionState:
        """The proposition's state at mission time t (s); latches outcomes (module doc)."""
        active = self._activation_of.get(prop.name)
        if active is None:
            outcome = self._outcome.get(prop.name)
            return RegionState.INACTIVE if outcome is None else outcome[1]
        t_int, entry = active
        outcome = self._outcome.get(prop.name)
        if outcome is not None:
            return outcome[1]
        end = math.inf if entry.b is None else t_int + float(entry.b)
        h = self.h(prop)
        if prop.kind == REACH:
            state = (RegionState.MET if h >= 0.0 else
                     RegionState.VIOLATED if t > end else RegionState.ACTIVE)
        elif t >= t_int + float(entry.a) and h < 0.0:
            state = RegionState.VIOLATED
        else:
            state = RegionState.MET if t > end else RegionState.ACTIVE
        if state in (RegionState.MET, RegionState.VIOLATED):
            self._outcome[prop.name] = (t_int, state)
        return state

    # ---- messages out --------------------------------------------------------------------------

    def _scene(self, t: float, log_time_ns: int) -> FoxgloveMessage:
        stamp = _stamp(log_time_ns)
        entities = [self._robot_entity(robot, stamp) for robot in self._robots]
        for prop in self._props:
            state = self.state(prop, t)
            entities.extend(self._prop_entities(prop, state, stamp))
        return _protobuf(SceneUpdate(entities=entities), SCENE_TOPIC, log_time_ns)

    def _robot_entity(self, robot: str, stamp: Timestamp) -> SceneEntity:
        """The body in the robot's own frame, so it moves with `/tf` between scene updates."""
        body = CylinderPrimitive(
            pose=_pose(0.0, 0.0, ROBOT_HEIGHT_M / 2),
            size=Vector3(x=2 * CREATE2_BODY_RADIUS_M, y=2 * CREATE2_BODY_RADIUS_M,
                         z=ROBOT_HEIGHT_M),
            bottom_scale=1.0, top_scale=1.0, color=_colour(_ROBOT_RGBA),
        )
        heading = ArrowPrimitive(
            pose=_pose(0.0, 0.0, ROBOT_HEIGHT_M + 0.01), shaft_length=0.7 * CREATE2_BODY_RADIUS_M,
            shaft_diameter=0.03, head_length=0.3 * CREATE2_BODY_RADIUS_M, head_diameter=0.08,
            color=_colour(_HEADING_RGBA),
        )
        return SceneEntity(timestamp=stamp, frame_id=robot, id=f"robot/{robot}",
                           frame_locked=True, cylinders=[body], arrows=[heading],
                           texts=[_label(robot, 0.0, 0.0)])

    def _prop_entities(self, prop: Proposition, state: RegionState,
                       stamp: Timestamp) -> list[SceneEntity]:
        rgba = STATE_RGBA[state]
        colour = _colour(rgba)
        entities = []
        for number, index in enumerate(prop.predicates):
            predicate = self.abstraction.predicates[index]
            entity_id = f"prop/{prop.name}/{number}"
            text = f"{prop.item}: {state.value}"
            cylinders, cubes, lines, texts = [], [], [], []
            shape, plane = predicate.shape, half_plane(predicate.predicate)
            if isinstance(shape, Disk):
                (cx, cy), r = shape.center, shape.radius
                cylinders.append(CylinderPrimitive(
                    pose=_pose(cx, cy, REGION_HEIGHT_M / 2),
                    size=Vector3(x=2 * r, y=2 * r, z=REGION_HEIGHT_M),
                    bottom_scale=1.0, top_scale=1.0, color=colour))
                texts.append(_label(text, cx, cy + r))
            elif isinstance(shape, Separation):
                # Inactive: the entity stays, empty, so the last line drawn goes away.
                if prop.kind == HOLD and state is not RegionState.INACTIVE:
                    lines, texts = self._separation(shape, prop, rgba)
            elif plane is not None:
                cubes.append(self._half_plane_cube(plane, colour))
                texts.append(_label(f"{text} ({predicate.predicate.text})",
                                    *self._half_plane_anchor(plane)))
            else:
                continue
            entities.append(SceneEntity(timestamp=stamp, frame_id=WORLD_FRAME, id=entity_id,
                                        cylinders=cylinders, cubes=cubes, lines=lines,
                                        texts=texts))
        return entities

    def _separation(self, shape: Separation, prop: Proposition,
                    rgba: tuple[float, float, float, float]
                    ) -> tuple[list[LinePrimitive], list[TextPrimitive]]:
        """A line between the two robots, labelled with their distance and the bound (m)."""
        (ax, ay), (bx, by) = (self.poses[3 * self._index[name]:3 * self._index[name] + 2]
                              for name in shape.robots)
        line = LinePrimitive(
            thickness=LINE_WIDTH_M, color=_colour(rgba, alpha=1.0),
            points=[Point3(x=ax, y=ay, z=0.05), Point3(x=bx, y=by, z=0.05)])
        gap_m = math.hypot(bx - ax, by - ay)
        label = _label(f"{prop.item}: {gap_m:.2f} m (> {shape.distance:g})",
                       (ax + bx) / 2, (ay + by) / 2)
        return [line], [label]

    def _half_plane_cube(self, plane: HalfPlane, colour: Color) -> CubePrimitive:
        """The half-plane, clipped to the scene's extent, as a flat box."""
        x_min, x_max, y_min, y_max = self._extent
        low, high = (x_min, x_max) if plane.axis == "x" else (y_min, y_max)
        low, high = (plane.bound, max(high, plane.bound)) if plane.above else \
            (min(low, plane.bound), plane.bound)
        middle, length = (low + high) / 2, high - low
        if plane.axis == "x":
            centre, size = (middle, (y_min + y_max) / 2), (length, y_max - y_min)
        else:
            centre, size = ((x_min + x_max) / 2, middle), (x_max - x_min, length)
        return CubePrimitive(pose=_pose(*centre, REGION_HEIGHT_M / 2),
                             size=Vector3(x=size[0], y=size[1], z=REGION_HEIGHT_M),
                             color=colour)

    def _half_plane_anchor(self, plane: HalfPlane) -> tuple[float, float]:
        x_min, x_max, y_min, y_max = self._extent
        if plane.axis == "x":
            return plane.bound, (y_min + y_max) / 2
        return (x_min + x_max) / 2, plane.bound

    def _status(self, payload: PlanPayload, log_time_ns: int) -> FoxgloveMessage:
        t = float(payload.t)
        items = [item.name for item in self.mission.spec.items
                 if item.name in {entry.item for entry in payload.active}]
        h = _robustness({prop.name: self.h(prop) for prop in self._props})
        active_h = [h[name] for name in self._activation_of if name in h]
        status = {
            "t": t,
            "seq": payload.seq,
            "state": payload.state,
            "next": payload.next,
            "active_items": items,
            "events": dict(self.events),
            "h": h,
            "props": {prop.name: self.state(prop, t).value for prop in self._props},
            "active": ", ".join(items),
            "events_on": ", ".join(name for name, on in self.events.items() if on),
            "min_h_active": min(active_h, default=None),
        }
        return FoxgloveMessage(STATUS_TOPIC, _STATUS_SCHEMA, "json",
                               json.dumps(status).encode("utf-8"), log_time_ns)

    def _log(self, payload: FeedbackPayload, log_time_ns: int) -> FoxgloveMessage:
        kind = payload.kind
        level = (LogLevel.Error if kind in VIOLATION_KINDS else
                 LogLevel.Info if kind in INFO_FEEDBACK else LogLevel.Warning)
        items = ", ".join(payload.items)
        message = f"[{kind}]{' ' + items + ':' if items else ''} {payload.message}"
        return _protobuf(Log(timestamp=_stamp(log_time_ns), level=level, message=message,
                             name="eventstl"), LOG_TOPIC, log_time_ns)


def _robustness(values: dict[str, float]) -> dict[str, float]:
    """h as JSON allows it (no inf, no NaN): clipped to +-LARGEST_VALUE, NaN left out."""
    return {name: float(np.clip(value, -LARGEST_VALUE, LARGEST_VALUE))
            for name, value in values.items() if not math.isnan(value)}

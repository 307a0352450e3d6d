"""Mission file (YAML) -> validated `Mission`, every error at its file:line:col.

The file (docs/architecture.md) is a mapping with these keys:

    name:    text (required)
    events:  list of event names (optional; default: no events)
    robots:  mapping robot id -> {model, start, max_speed} (required, at least one robot)
               model:     create2 | holonomic
               start:     [x m, y m, theta rad]
               max_speed: [vx m/s, vy m/s, omega rad/s], each > 0; required for holonomic
                          robots, refused for create2 (its wheels bound it)
    groups:  (optional) mapping group name -> list of robot ids, for separated(GROUP, d)
    spec:    the Event-based STL spec, one item per line (required; any YAML string: a
             literal block `spec: |` reads best, quoted and folded ones load as YAML reads
             them, with every character's file position found by `char_positions`)
    sim:     (optional) duration s (default 30), rate_hz (default 10, at most 1000, at
             least two samples over the duration),
             events: list of {t: s, NAME: true|false, ...} in time order, 0 <= t <= duration
             (default: no scheduled changes), battery: mapping robot id -> start charge
             0..1 in both simulators (default 0.9 each)

Robot ids, event names and group names are identifiers that are not words of the spec
language (F, G, U, pi, dist, abs, sqrt, sin, cos, min, max, separated) and differ from each
other; no event may be called `t` (the time key of sim events). Unknown keys, duplicate
keys, wrong types and missing fields are errors. PyYAML composes the file into nodes (never
into Python objects first), so every value keeps its line and column. Parsing is a pure
function of the text: a robot re-parsing `Mission.source_text` gets the same mission.
"""

from __future__ import annotations

import bisect
import math
import re
from pathlib import Path

import yaml
from yaml.constructor import SafeConstructor
from yaml.nodes import MappingNode, Node, ScalarNode, SequenceNode

from eventstl.geometry import CREATE2_MAX_WHEEL_SPEED_M_S
from eventstl.spec.ast import (
    Mission,
    RobotGroup,
    RobotSpec,
    ScheduledEvent,
    SimSettings,
    Spec,
)
from eventstl.spec.errors import MissionError
from eventstl.spec.limits import MAX_SIM_RATE_HZ
from eventstl.spec.parser import RESERVED_NAMES, is_identifier, parse_spec, split_lines

DEFAULT_SIM_DURATION_S = 30.0
DEFAULT_SIM_RATE_HZ = 10.0
MODELS = ("create2", "holonomic")

_TOP_KEYS = ("name", "events", "robots", "groups", "spec", "sim")
_ROBOT_KEYS = ("model", "start", "max_speed")
_SIM_KEYS = ("duration", "rate_hz", "events", "battery")
_YAML12_FLOAT = re.compile(r"[-+]?(\.[0-9]+|[0-9]+(\.[0-9]*)?)([eE][-+]?[0-9]+)?\Z")
_ADDED_BY_QUOTING = frozenset(" \t\r\n\\'\"")
"""What quotes, escapes and folds put between a spread spec's characters in the file."""
_ESCAPE_LENGTH = 10  # an escape (\u00e9) is at most this long in the file
_TAG = "tag:yaml.org,2002:"
_SCALAR_TAGS = {_TAG + kind for kind in ("str", "int", "float", "bool", "null")}


def load_mission(path: str | Path) -> Mission:
    """Read and validate a mission file; unreadable or non-UTF-8 files are MissionErrors."""
    path_text = str(path)
    try:
        data = Path(path).read_bytes()
    except OSError as failure:
        reason = failure.strerror or str(failure)
        raise MissionError(f"cannot read mission file: {reason}", path_text) from None
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as failure:
        line, col = _line_col(data[: failure.start].decode("utf-8", errors="replace"))
        raise MissionError("the mission file is not UTF-8 text", path_text, line, col) from None
    return parse_mission_text(text, path_text)


def parse_mission_text(text: str, path: str = "<string>") -> Mission:
    """Validate mission text; `path` is only used in error messages and `source_path`."""
    root = _compose(text, path)
    return _Reader(text, path).mission(root)


def _line_col(prefix: str) -> tuple[int, int]:
    """1-based line and column just after `prefix`, counting lines as YAML does."""
    lines = split_lines(prefix)
    return len(lines), len(lines[-1]) + 1


def _compose(text: str, path: str) -> Node:
    try:
        root = yaml.compose(text, Loader=yaml.SafeLoader)
    except yaml.MarkedYAMLError as failure:
        mark = failure.problem_mark or failure.context_mark
        problem = failure.problem or failure.context or "invalid YAML"
        message = f"invalid YAML: {problem}"
        if failure.context and failure.problem:
            message += f" ({failure.context})"
        if mark is None:
            raise MissionError(message, path) from None
        raise MissionError(message, path, mark.line + 1, mark.column + 1) from None
    except yaml.reader.ReaderError as failure:
        line, col = _line_col(text[: failure.position])
        character = f"U+{failure.character:04X}" if isinstance(failure.character, int) else "?"
        raise MissionError(
            f"invalid YAML: character {character} is not allowed", path, line, col
        ) from None
    except yaml.YAMLError as failure:
        raise MissionError(f"invalid YAML: {failure}", path) from None
    except RecursionError:
        raise MissionError("invalid YAML: nested too deeply", path) from None
    if root is None:
        raise MissionError("the mission file is empty; it needs name, robots and spec", path, 1, 1)
    return root


def _describe(node: Node) -> str:
    if isinstance(node, ScalarNode):
        return f"'{node.value}'" if node.value else "nothing"
    if isinstance(node, SequenceNode):
        return "a list"
    return "a mapping"


class _Reader:
    """Walks the composed YAML nodes of one mission file."""

    def __init__(self, text: str, path: str) -> None:
        self.text = text
        self.path = path
        self.constructor = SafeConstructor()

    def error(self, node: Node, message: str) -> MissionError:
        mark = node.start_mark
        return MissionError(message, self.path, mark.line + 1, mark.column + 1)

    # --- generic node readers ------------------------------------------------------------

    def mapping(
        self, node: Node, what: str, allowed: tuple[str, ...] | None
    ) -> dict[str, tuple[Node, Node]]:
        """Key -> (key node, value node); keys are the raw key text, in file order."""
        if not isinstance(node, MappingNode):
            raise self.error(node, f"{what} must be a mapping, got {_describe(node)}")
        entries: dict[str, tuple[Node, Node]] = {}
        for key_node, value_node in node.value:
            if not isinstance(key_node, ScalarNode):
                raise self.error(
                    key_node, f"keys of {what} must be names, got {_describe(key_node)}"
                )
            key = key_node.value
            if key in entries:
                first = entries[key][0].start_mark.line + 1
                raise self.error(
                    key_node, f"duplicate key '{key}' in {what} (first at line {first})"
                )
            if allowed is not None and key not in allowed:
                raise self.error(
                    key_node, f"unknown key '{key}' in {what} (allowed: {', '.join(allowed)})"
                )
            entries[key] = (key_node, value_node)
        return entries

    def require(
        self, node: Node, entries: dict[str, tuple[Node, Node]], what: str, keys: tuple[str, ...]
    ) -> None:
        for key in keys:
            if key not in entries:
                raise self.error(node, f"{what} is missing '{key}'")

    def scalar(self, node: Node, what: str) -> object:
        if not isinstance(node, ScalarNode):
            raise self.error(node, f"{what} must be a single value, got {_describe(node)}")
        if node.tag not in _SCALAR_TAGS:
            raise self.error(node, f"{what}: unsupported YAML tag {node.tag}")
        try:
            return self.constructor.construct_object(node)
        except (yaml.YAMLError, ValueError, KeyError, TypeError):
            raise self.error(node, f"{what}: invalid value {_describe(node)}") from None

    def text_value(self, node: Node, what: str) -> str:
        value = self.scalar(node, what)
        if not isinstance(value, str):
            raise self.error(node, f"{what} must be text, got {_describe(node)}; quote it")
        return value

    def number(self, node: Node, what: str) -> float:
        value = self.scalar(node, what)
        if isinstance(value, str) and node.style is None and _YAML12_FLOAT.match(value):
            value = float(value)  # `1e7`: a number in YAML 1.2, text to PyYAML's YAML 1.1
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise self.error(node, f"{what} must be a number, got {_describe(node)}")
        try:
            number = float(value)
        except OverflowError:
            raise self.error(node, f"{what} is too large") from None
        if not math.isfinite(number):
            raise self.error(node, f"{what} must be a finite number, got {_describe(node)}")
        return number

    def numbers(self, node: Node, what: str, labels: tuple[str, ...]) -> tuple[float, ...]:
        layout = f"[{', '.join(labels)}]"
        if not isinstance(node, SequenceNode):
            raise self.error(node, f"{what} must be a list {layout}, got {_describe(node)}")
        if len(node.value) != len(labels):
            raise self.error(
                node, f"{what} must be {layout} ({len(labels)} numbers), got {len(node.value)}"
            )
        return tuple(
            self.number(item, f"{what} {label}")
            for item, label in zip(node.value, labels, strict=True)
        )

    def name(self, node: Node, what: str) -> str:
        if not isinstance(node, ScalarNode):
            raise self.error(node, f"{what} must be a name, got {_describe(node)}")
        name = node.value
        if not is_identifier(name):
            raise self.error(
                node,
                f"{what} '{name}' is not a name: use ASCII letters, digits and _, not starting "
                "with a digit",
            )
        if name in RESERVED_NAMES:
            raise self.error(node, f"{what} '{name}' is a reserved word of the spec language")
        return name

    def boolean(self, node: Node, what: str) -> bool:
        value = self.scalar(node, what)
        if not isinstance(value, bool):
            raise self.error(node, f"{what} must be true or false, got {_describe(node)}")
        return value

    # --- the mission -----------------------------------------------------------------------

    def mission(self, root: Node) -> Mission:
        what = "the mission file"
        top = self.mapping(root, what, _TOP_KEYS)
        # Check what is there top-down before what is missing, so errors come in file order.
        name = self.text_value(top["name"][1], "name") if "name" in top else ""
        events = self.events(top["events"][1]) if "events" in top else ()
        robots = self.robots(top["robots"][1], events) if "robots" in top else ()
        self.require(root, top, what, ("name", "robots", "spec"))
        robot_names = tuple(robot.name for robot in robots)
        groups = self.groups(top["groups"][1], robot_names, events) if "groups" in top else ()
        spec = self.spec(top["spec"][1], robot_names, events, groups)
        sim = self.sim(top["sim"][1], events, robot_names) if "sim" in top else _default_sim()
        return Mission(
            name=name,
            events=events,
            robots=robots,
            spec=spec,
            sim=sim,
            source_path=self.path,
            source_text=self.text,
        )

    def events(self, node: Node) -> tuple[str, ...]:
        if not isinstance(node, SequenceNode):
            raise self.error(
                node,
                f"events must be a list of names, as in events: [alarm], got {_describe(node)}",
            )
        names: list[str] = []
        for item in node.value:
            event = self.name(item, "event")
            if event == "t":
                raise self.error(item, "event name 't' is taken: sim events use t for the time")
            if event in names:
                raise self.error(item, f"event '{event}' is listed twice")
            names.append(event)
        return tuple(names)

    def robots(self, node: Node, events: tuple[str, ...]) -> tuple[RobotSpec, ...]:
        entries = self.mapping(node, "robots", None)
        if not entries:
            raise self.error(node, "robots must list at least one robot")
        robots = []
        for key_node, value_node in entries.values():
            name = self.name(key_node, "robot id")
            if name in events:
                raise self.error(key_node, f"robot id '{name}' is also an event name")
            robots.append(self.robot(name, value_node))
        return tuple(robots)

    def robot(self, name: str, node: Node) -> RobotSpec:
        what = f"robot {name}"
        fields = self.mapping(node, what, _ROBOT_KEYS)
        model = self.model(fields["model"][1], what) if "model" in fields else None
        start = None
        if "start" in fields:
            start = self.numbers(fields["start"][1], f"{what} start", ("x", "y", "theta"))
        self.require(node, fields, what, ("model", "start"))
        max_speed = None
        if model == "holonomic":
            if "max_speed" not in fields:
                raise self.error(node, f"{what} is holonomic and needs max_speed: [vx, vy, omega]")
            speed_node = fields["max_speed"][1]
            max_speed = self.numbers(speed_node, f"{what} max_speed", ("vx", "vy", "omega"))
            if min(max_speed) <= 0:
                raise self.error(speed_node, f"{what} max_speed must be > 0 in every component")
        elif "max_speed" in fields:
            raise self.error(
                fields["max_speed"][0],
                f"{what} is a create2, limited by its wheels ({CREATE2_MAX_WHEEL_SPEED_M_S:g} "
                "m/s each); max_speed is only for holonomic robots",
            )
        return RobotSpec(name=name, model=model, start=start, max_speed=max_speed)

    def groups(
        self, node: Node, robots: tuple[str, ...], events: tuple[str, ...]
    ) -> tuple[RobotGroup, ...]:
        entries = self.mapping(node, "groups", None)
        groups = []
        for key_node, value_node in entries.values():
            name = self.name(key_node, "group name")
            if name in robots or name in events:
                kind = "a robot id" if name in robots else "an event name"
                raise self.error(key_node, f"group name '{name}' is also {kind}")
            if not isinstance(value_node, SequenceNode):
                raise self.error(
                    value_node,
                    f"group {name} must be a list of robot ids, as in {name}: [r1, r2], got "
                    f"{_describe(value_node)}",
                )
            if not value_node.value:
                raise self.error(value_node, f"group {name} lists no robots")
            members: list[str] = []
            for member_node in value_node.value:
                member = self.name(member_node, f"a robot of group {name}")
                if member not in robots:
                    raise self.error(
                        member_node,
                        f"unknown robot '{member}' in group {name} (robots: {', '.join(robots)})",
                    )
                if member in members:
                    raise self.error(member_node, f"robot {member} is listed twice in group {name}")
                members.append(member)
            groups.append(RobotGroup(name, tuple(members)))
        return tuple(groups)

    def model(self, node: Node, what: str) -> str:
        model = self.text_value(node, f"{what} model")
        if model not in MODELS:
            raise self.error(node, f"unknown model '{model}' (models: {', '.join(MODELS)})")
        return model

    def spec(
        self,
        node: Node,
        robots: tuple[str, ...],
        events: tuple[str, ...],
        groups: tuple[RobotGroup, ...],
    ) -> Spec:
        text = self.text_value(node, "spec")
        if node.style == "|":
            first_line, first_col = self.block_origin(node)
            spec = parse_spec(text, self.path, first_line, first_col, robots, events, groups)
        else:
            spec = self.spread_spec(node, text, robots, events, groups)
        if not spec.items:
            raise self.error(node, "spec has no items")
        return spec

    def spread_spec(
        self,
        node: ScalarNode,
        text: str,
        robots: tuple[str, ...],
        events: tuple[str, ...],
        groups: tuple[RobotGroup, ...],
    ) -> Spec:
        """A spec in any other style (plain, quoted as `yaml.safe_dump` writes it, folded
        `>`), on one file line or several: its lines are what YAML made of them."""
        positions = self.char_positions(node)
        try:
            return parse_spec(text, self.path, robots=robots, events=events, groups=groups,
                              char_positions=positions)
        except MissionError as failure:
            joined = any(line and line[0][0] != line[-1][0] for line in positions)
            if node.style not in (None, ">") or not joined:
                raise
            hint = ("; note that YAML folded this spec, joining file lines into one item: write "
                    "it as a literal block (spec: |) for one item per line")
            raise MissionError(failure.message + hint, failure.path, failure.line,
                               failure.col) from None

    def block_origin(self, node: ScalarNode) -> tuple[int, int]:
        """File line and column of a literal block's first character (see parse_spec)."""
        mark = node.start_mark
        first_line = mark.line + 2  # the line after the `|` indicator, 1-based
        source_lines = split_lines(self.text)
        for offset, text_line in enumerate(split_lines(node.value)):
            source_index = first_line - 1 + offset
            if text_line.strip() and source_index < len(source_lines):
                source_line = source_lines[source_index]
                if source_line.endswith(text_line):
                    return first_line, len(source_line) - len(text_line) + 1
                break
        return first_line, mark.column + 1

    def char_positions(self, node: ScalarNode) -> list[list[tuple[int, int]]]:
        """File (line, col) of every character of each line of a spec that is not a literal
        block, by walking the value and its source together: a value character is the
        next matching source character past what quoting and folding add (quotes,
        backslashes, line breaks, indentation). Escapes that change a character (\\t,
        \\u00e9) leave it at the nearest place found, so positions stay as exact as the
        style allows. PyYAML's values break lines with single characters."""
        start = node.start_mark.index
        source = self.text[start:node.end_mark.index]
        cursor = 0
        places: list[int] = []
        for char in node.value:
            if char == "\n" and source.startswith("\\n", cursor):  # an escaped line break
                places.append(start + cursor)
                cursor += 2
                continue
            found = cursor
            while (found < len(source) and source[found] != char
                   and source[found] in _ADDED_BY_QUOTING):
                found += 1
            if not (found < len(source) and source[found] == char):
                nearby = source.find(char, cursor, cursor + _ESCAPE_LENGTH)
                found = nearby if nearby >= 0 else cursor
            places.append(start + min(found, len(source) - 1))
            cursor = min(found + 1, len(source))
        starts = _line_starts(self.text)
        positions: list[list[tuple[int, int]]] = []
        offset = 0
        for line in split_lines(node.value):
            positions.append([_file_position(places[offset + k], starts)
                              for k in range(len(line))])
            offset += len(line) + 1
        return positions

    def sim(self, node: Node, events: tuple[str, ...], robots: tuple[str, ...]) -> SimSettings:
        fields = self.mapping(node, "sim", _SIM_KEYS)
        duration = DEFAULT_SIM_DURATION_S
        if "duration" in fields:
            duration_node = fields["duration"][1]
            duration = self.number(duration_node, "sim duration")
            if duration <= 0:
                raise self.error(duration_node, "sim duration must be > 0 s")
        rate = DEFAULT_SIM_RATE_HZ
        if "rate_hz" in fields:
            rate_node = fields["rate_hz"][1]
            rate = self.number(rate_node, "sim rate_hz")
            if not 0 < rate <= MAX_SIM_RATE_HZ:
                raise self.error(
                    rate_node, f"sim rate_hz must be > 0 and at most {MAX_SIM_RATE_HZ:g}"
                )
        if duration * rate < 1.0:
            where = fields["rate_hz"][1] if "rate_hz" in fields else fields["duration"][1]
            raise self.error(
                where,
                f"sim rate_hz {rate:g} over the {duration:g} s duration gives a single sample; "
                f"a run needs at least {1.0 / duration:g} Hz (two samples, at 0 and at the end)",
            )
        changes: tuple[ScheduledEvent, ...] = ()
        if "events" in fields:
            changes = self.scheduled_events(fields["events"][1], events, duration)
        battery = self.battery(fields["battery"][1], robots) if "battery" in fields else ()
        return SimSettings(duration_s=duration, rate_hz=rate, events=changes, battery=battery)

    def battery(self, node: Node, robots: tuple[str, ...]) -> tuple[tuple[str, float], ...]:
        """`sim: battery: {r1: 0.21}`: start charges, fraction 0..1, of named robots."""
        starts = []
        for key, (key_node, value_node) in self.mapping(node, "sim battery", None).items():
            if key not in robots:
                raise self.error(
                    key_node, f"unknown robot '{key}' in sim battery (robots: {', '.join(robots)})"
                )
            charge = self.number(value_node, f"sim battery of {key}")
            if not 0.0 <= charge <= 1.0:
                raise self.error(
                    value_node,
                    f"sim battery of {key} is a charge fraction in [0, 1], got {charge:g}",
                )
            starts.append((key, charge))
        return tuple(starts)

    def scheduled_events(
        self, node: Node, events: tuple[str, ...], duration: float
    ) -> tuple[ScheduledEvent, ...]:
        if not isinstance(node, SequenceNode):
            raise self.error(
                node,
                f"sim events must be a list like [{{t: 17.0, alarm: true}}], got {_describe(node)}",
            )
        changes: list[ScheduledEvent] = []
        for entry in node.value:
            fields = self.mapping(entry, "a sim event", None)
            self.require(entry, fields, "a sim event", ("t",))
            t_node = fields["t"][1]
            t = self.number(t_node, "sim event t")
            if not 0 <= t <= duration:
                raise self.error(t_node, f"sim event t must be in [0, {duration:g}] s, got {t:g}")
            if changes and t < changes[-1].t:
                raise self.error(
                    t_node,
                    f"sim events must be in time order: t={t:g} comes after t={changes[-1].t:g}",
                )
            values = []
            for key, (key_node, value_node) in fields.items():
                if key == "t":
                    continue
                if key not in events:
                    listed = (
                        f"events: {', '.join(events)}" if events else "the mission has no events"
                    )
                    raise self.error(key_node, f"unknown event '{key}' ({listed})")
                values.append((key, self.boolean(value_node, f"event {key}")))
            if not values:
                raise self.error(
                    entry, "a sim event needs at least one event, as in {t: 5, alarm: true}"
                )
            changes.append(ScheduledEvent(t=t, values=tuple(values)))
        return tuple(changes)


def _line_starts(text: str) -> list[int]:
    """Index of the first character of each line, counting lines as YAML does."""
    starts, index = [0], 0
    for line in split_lines(text)[:-1]:
        index += len(line)
        index += 2 if text.startswith("\r\n", index) else 1
        starts.append(index)
    return starts


def _file_position(index: int, starts: list[int]) -> tuple[int, int]:
    """1-based (line, col) of the file's character `index`, given its line starts."""
    line = bisect.bisect_right(starts, index)
    return line, index - starts[line - 1] + 1


def _default_sim() -> SimSettings:
    return SimSettings(duration_s=DEFAULT_SIM_DURATION_S, rate_hz=DEFAULT_SIM_RATE_HZ, events=())

"""Zenoh key expressions of the wire table (docs/architecture.md, "Wire"), one place for all.

Every key lives under `eventstl/{fleet}/`, so several fleets can share one Zenoh network.
Ids (fleet, robot, event, role) become single key chunks and are checked here, because a `/`
or `*` in a robot name would silently make a key match other robots' traffic.
"""

from __future__ import annotations

from dataclasses import dataclass

from eventstl.spec.errors import MissionError

ROOT = "eventstl"
DEFAULT_FLEET = "default"
DEFAULT_ENDPOINT = "tcp/127.0.0.1:7447"
DEFAULT_SECURE_ENDPOINT = "tls/127.0.0.1:7447"

# Characters Zenoh gives a meaning to inside key expressions (or reserves).
FORBIDDEN_CHUNK_CHARACTERS = "/*?#$"

ROLE_ROBOT = "robot"
ROLE_BASE = "base"
ROLE_WORLD = "world"
"""The full-stack simulation's world process (simulated Creates and motion capture)."""


def check_chunk(name: str, what: str = "id") -> str:
    """Return `name` if it can be one key chunk, else raise MissionError saying why."""
    if not isinstance(name, str) or name == "":
        raise MissionError(f"{what} must be a non-empty string, got {name!r}")
    bad = sorted({char for char in name if char in FORBIDDEN_CHUNK_CHARACTERS})
    if bad:
        shown = " ".join(repr(char) for char in bad)
        raise MissionError(
            f"{what} {name!r} cannot be used in a Zenoh key: it contains {shown} "
            f"(none of {' '.join(FORBIDDEN_CHUNK_CHARACTERS)} is allowed)"
        )
    return name


@dataclass(frozen=True)
class FleetKeys:
    """The keys of one fleet.

    `FleetKeys("lab").robot_state("r1")` is `eventstl/lab/robot/r1/state`; the `any_*`
    properties are the wildcard expressions a subscriber to a whole family uses.
    """

    fleet: str = DEFAULT_FLEET

    def __post_init__(self) -> None:
        check_chunk(self.fleet, "fleet name")

    @property
    def prefix(self) -> str:
        return f"{ROOT}/{self.fleet}"

    @property
    def mission(self) -> str:
        """The base station's queryable with the compiled mission."""
        return f"{self.prefix}/mission"

    def event(self, name: str) -> str:
        """Where the CLI, sensors and the simulator set one environment event."""
        return f"{self.prefix}/event/{check_chunk(name, 'event name')}"

    @property
    def any_event(self) -> str:
        return f"{self.prefix}/event/*"

    @property
    def events(self) -> str:
        """The base station's broadcast of every event's current value."""
        return f"{self.prefix}/events"

    @property
    def plan(self) -> str:
        return f"{self.prefix}/plan"

    def robot_state(self, robot_id: str) -> str:
        return f"{self.prefix}/robot/{check_chunk(robot_id, 'robot id')}/state"

    def robot_pose(self, robot_id: str) -> str:
        """An operator's measured pose of one robot, for its odometry (`eventstl pose`)."""
        return f"{self.prefix}/robot/{check_chunk(robot_id, 'robot id')}/pose"

    @property
    def any_robot_state(self) -> str:
        return f"{self.prefix}/robot/*/state"

    def mocap(self, robot_id: str) -> str:
        return f"{self.prefix}/mocap/{check_chunk(robot_id, 'robot id')}"

    @property
    def any_mocap(self) -> str:
        return f"{self.prefix}/mocap/*"

    def sim_truth(self, robot_id: str) -> str:
        """A simulated robot's true pose, from the world process (simulations only)."""
        return f"{self.prefix}/sim/{check_chunk(robot_id, 'robot id')}/truth"

    @property
    def any_sim_truth(self) -> str:
        return f"{self.prefix}/sim/*/truth"

    @property
    def feedback(self) -> str:
        """The base station's run-time feedback (the planner's and its own)."""
        return f"{self.prefix}/feedback"

    def robot_feedback(self, robot_id: str) -> str:
        """One agent's feedback: a key per robot, so the router's access control can keep a
        robot from speaking for another."""
        return f"{self.prefix}/robot/{check_chunk(robot_id, 'robot id')}/feedback"

    @property
    def any_robot_feedback(self) -> str:
        return f"{self.prefix}/robot/*/feedback"

    @property
    def all_feedback(self) -> tuple[str, ...]:
        """Every feedback key: the base station's and every agent's (a tool listens to both)."""
        return (self.feedback, self.any_robot_feedback)

    @property
    def estop(self) -> str:
        """Operators' estop and resume commands (the agents and the base station follow them)."""
        return f"{self.prefix}/estop"

    @property
    def estop_state(self) -> str:
        """The base station's broadcast of the fleet's estop latch, on change and at 1 Hz."""
        return f"{self.prefix}/estop/state"

    def alive(self, role: str, node_id: str, session_id: str | None = None) -> str:
        """Liveliness token of one process, e.g. `alive("robot", "r1")`; with its Zenoh
        `session_id` (`alive/robot/r1/<zid>`), so two processes claiming one id are told apart."""
        key = f"{self.prefix}/alive/{check_chunk(role, 'role')}/{check_chunk(node_id, 'node id')}"
        return key if session_id is None else f"{key}/{check_chunk(session_id, 'session id')}"

    def any_alive(self, role: str) -> str:
        """Every token of `role`, with or without a session id."""
        return f"{self.prefix}/alive/{check_chunk(role, 'role')}/**"

    def alive_session(self, key: str, role: str) -> tuple[str | None, str]:
        """(node id, session id) of an `alive/{role}/...` token; the session id is "" for a
        token without one, the node id None for a key elsewhere."""
        node = self.chunk_after(key, f"alive/{role}")
        if node is None:
            return None, ""
        return node, self.chunk_after(key, f"alive/{role}/{node}") or ""

    def chunk_after(self, key: str, section: str) -> str | None:
        """The chunk right after `{prefix}/{section}/` in `key`, or None if `key` is elsewhere.

        Names the robot of a `robot/{id}/state` sample (section "robot"), the event of an
        `event/{name}` sample ("event"), the node of an `alive/{role}/{id}` token ("alive/robot").
        """
        head = f"{self.prefix}/{section}/"
        if not key.startswith(head):
            return None
        rest = key[len(head):]
        chunk = rest.split("/", 1)[0]
        return chunk or None

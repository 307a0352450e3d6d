"""Following the fleet over real Zenoh: liveliness tokens with their history, and broadcasts."""

from __future__ import annotations

import threading

from eventstl.wire.keys import ROLE_BASE, ROLE_ROBOT, FleetKeys
from eventstl.wire.messages import DropCounter, events_payload, robot_state_payload
from eventstl.wire.session import put_json
from eventstl.wire.watch import declare_alive_subscriber, declare_fleet_watch

KEYS = FleetKeys("watch-test")


def test_tokens_up_before_and_coming_and_going_after_are_reported(zenoh_client, wait_until):
    robot, tool = zenoh_client(), zenoh_client()
    early = robot.liveliness().declare_token(KEYS.alive(ROLE_ROBOT, "r1", str(robot.info.zid())))
    changes: list[tuple[str, bool]] = []
    lock = threading.Lock()

    def on_change(node: str, alive: bool) -> None:
        with lock:
            changes.append((node, alive))

    subscriber = declare_alive_subscriber(tool, KEYS, ROLE_ROBOT, on_change)
    assert wait_until(lambda: ("r1", True) in changes)  # the history: up before we asked
    late = robot.liveliness().declare_token(KEYS.alive(ROLE_ROBOT, "r2"))
    assert wait_until(lambda: ("r2", True) in changes)
    early.undeclare()
    assert wait_until(lambda: ("r1", False) in changes)
    base = robot.liveliness().declare_token(KEYS.alive(ROLE_BASE, "b1"))
    late.undeclare()
    assert wait_until(lambda: ("r2", False) in changes)
    with lock:
        assert all(node in ("r1", "r2") for node, _ in changes)  # a base is another role
    base.undeclare()
    subscriber.undeclare()


def test_the_fleet_watch_names_the_robot_of_a_state_and_counts_bad_payloads(
        zenoh_client, wait_until):
    fleet, tool = zenoh_client(), zenoh_client()
    seen: dict[str, list] = {"robot": [], "base": [], "state": [], "events": []}
    drops = DropCounter()
    declared = declare_fleet_watch(
        tool, KEYS, drops,
        robot_token=lambda node, alive: seen["robot"].append((node, alive)),
        base_token=lambda node, alive: seen["base"].append((node, alive)),
        state=lambda robot, payload: seen["state"].append((robot, payload.x)),
        plan=lambda payload: None,
        events=lambda payload: seen["events"].append(payload.values),
    )
    token = fleet.liveliness().declare_token(KEYS.alive(ROLE_BASE, "b1"))
    assert wait_until(lambda: ("b1", True) in seen["base"])
    state = robot_state_payload(1.0, 0.5, 0.0, 0.0, "run", 0.9)
    assert wait_until(lambda: put_json(fleet, KEYS.robot_state("r3"), "robot_state", state)
                      or seen["state"])
    assert seen["state"][0] == ("r3", 0.5)
    assert wait_until(lambda: put_json(fleet, KEYS.events, "events",
                                       events_payload(1.0, {"alarm": True})) or seen["events"])
    assert seen["events"][0] == {"alarm": True}
    fleet.put(KEYS.robot_state("r3"), b"not json")
    assert wait_until(lambda: drops.total == 1)
    assert seen["robot"] == []
    token.undeclare()
    for subscriber in declared:
        subscriber.undeclare()

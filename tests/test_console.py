"""`eventstl console`: its state alone, then its screen driven by textual's pilot against a real
base station and robot (the e2e fleet: `eventstl base` and `eventstl robot r1` as processes over
Zenoh, r1 driving a simulated Create 2 whose wheels say what happened)."""

from __future__ import annotations

import asyncio
import time

import pytest
from test_e2e_fleet import KEYS, Fleet

from eventstl.cli.console_app import ConsoleApp, ConsoleLink, _banner
from eventstl.cli.console_state import ConsoleState, StopState
from eventstl.spec.mission import parse_mission_text
from eventstl.wire.messages import (
    EstopStatePayload,
    RobotStatePayload,
    estop_state_payload,
    plan_payload,
    robot_state_payload,
)
from eventstl.wire.mission import mission_payload
from eventstl.wire.session import open_session

MISSION = mission_payload(parse_mission_text(
    "name: m\nevents: [go, alarm]\nrobots:\n  r1: {model: create2, start: [0, 0, 0]}\n"
    "  r2: {model: create2, start: [1, 0, 0]}\nspec: |\n  F[0,5] dist(r1, [1, 0]) < 0.5\n"),
    (), 0, 10.0)


def state(mode: str, t: float = 1.0) -> RobotStatePayload:
    return robot_state_payload(t, 1.0, 2.0, 0.5, mode, 0.8)


def estop_state(stop: bool, seq: int, by: str | None = "alice") -> EstopStatePayload:
    return estop_state_payload(stop, seq, 1_700_000_000_000_000_000, by)


def test_an_estop_is_confirmed_by_the_base_stations_broadcast_not_by_the_request() -> None:
    console = ConsoleState()
    console.on_mission(MISSION)
    console.on_base_token(True)
    for robot in ("r1", "r2"):
        console.on_robot_token(robot, True)
        console.on_state(robot, state("ok"), now_s=10.0)
    console.on_estop_state(estop_state(False, 0, None))
    assert console.snapshot(10.1).stop is StopState.RUNNING
    console.requested_stop(True)
    console.on_estop_state(estop_state(False, 0, None))  # a heartbeat sent before the estop
    console.on_state("r1", state("estop"), now_s=10.2)
    assert console.snapshot(10.3).stop is StopState.SENT  # r1 holds, but the base has not said
    console.on_estop_state(estop_state(True, 1))
    view = console.snapshot(10.3)
    assert view.stop is StopState.CONFIRMED and view.robots_held == 1
    assert _banner(view)[0].startswith("ESTOP by alice at ")
    assert "confirmed by the base station: 1 of 2 robots hold" in _banner(view)[0]
    console.requested_stop(False)
    console.on_estop_state(estop_state(True, 1))  # sent before the base heard the resume
    assert console.snapshot(10.4).stop is StopState.RESUME_SENT
    console.on_estop_state(estop_state(False, 2, "bob"))
    assert console.snapshot(10.6).stop is StopState.RUNNING


def test_an_estop_someone_else_sent_shows_as_the_fleets() -> None:
    console = ConsoleState()
    console.on_estop_state(estop_state(True, 4, by=None))
    view = console.snapshot(1.0)
    assert view.stop is StopState.CONFIRMED
    assert _banner(view)[0].startswith("NO BASE STATION")  # losses first
    console.on_mission(MISSION)
    console.on_base_token(True)
    assert console.snapshot(1.0).stop is StopState.CONFIRMED


def test_silent_or_departed_robots_and_base_are_lost() -> None:
    console = ConsoleState(lost_after_s=1.0)
    console.on_mission(MISSION)
    console.on_base_token(True)
    console.on_plan(plan_payload(1.0, 0, [0], [0], ()), now_s=5.0)
    console.on_robot_token("r1", True)
    console.on_state("r1", state("ok"), now_s=5.0)
    view = console.snapshot(5.5)
    assert view.lost_robots == ("r2",), "r2 never showed up"
    assert not view.base_lost
    view = console.snapshot(6.2)
    assert view.lost_robots == ("r1", "r2") and view.base_lost
    assert _banner(view)[0].startswith("BASE STATION LOST")
    console.on_plan(plan_payload(2.0, 0, [0], [0], ()), now_s=6.2)
    assert _banner(console.snapshot(6.3))[0] == "ROBOT LOST: r1, r2"
    assert console.snapshot(6.3).event_keys == (("1", "go"), ("2", "alarm"))


def _until(condition, timeout_s: float = 20.0):
    """An awaitable that polls `condition` on the app's loop until it holds or time is up."""

    async def wait(pilot) -> bool:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if condition():
                return True
            await pilot.pause(0.05)
        return bool(condition())

    return wait


@pytest.mark.e2e
def test_the_console_toggles_an_event_and_its_estop_is_confirmed(tmp_path, wait_until) -> None:
    fleet = Fleet(tmp_path, wait_until)
    try:
        fleet.start()
        session = open_session("client", connect=fleet.endpoint)
        link = ConsoleLink(session, KEYS, ConsoleState(), operator="tester")

        async def drive() -> None:
            app = ConsoleApp(link)
            async with app.run_test(size=(110, 32)) as pilot:
                assert await _until(lambda: app.view().mission is not None)(pilot), \
                    "the console fetched the mission"
                assert await _until(lambda: "running" in _banner(app.view())[0])(pilot), \
                    _banner(app.view())
                # key 1 is the mission's first event, go: the base confirms, r1 drives
                await pilot.press("1")
                assert await _until(lambda: app.view().events.get("go"))(pilot), fleet.logs()
                assert await _until(fleet.moving)(pilot), fleet.logs()
                # estop: the wheels stop, and the banner says so once the base broadcasts it
                await pilot.press("s")
                assert await _until(fleet.stopped, timeout_s=3.0)(pilot), fleet.logs()
                assert await _until(lambda: app.view().stop is StopState.CONFIRMED)(pilot)
                assert app.view().estop.by == "tester" and app.view().estop.seq == 1
                assert await _until(lambda: app.view().robots_held == 1)(pilot)
                assert _banner(app.view())[0].startswith("ESTOP by tester at ")
                # resume asks first: n keeps the stop, r then y releases it
                await pilot.press("r")
                await pilot.press("n")
                assert fleet.stays_stopped(0.5)
                assert app.view().stop is StopState.CONFIRMED
                await pilot.press("r")
                await pilot.press("y")
                assert await _until(fleet.moving)(pilot), fleet.logs()
                assert await _until(lambda: app.view().stop is StopState.RUNNING)(pilot)
                assert (app.view().estop.stop, app.view().estop.seq) == (False, 2)
                # the robot dies: the banner on the screen says it is lost
                fleet.kill_robot()
                shown = lambda: str(app.query_one("#banner").render())  # noqa: E731
                assert await _until(lambda: shown() == "ROBOT LOST: r1")(pilot), shown()

        try:
            asyncio.run(drive())
        finally:
            link.close()
            session.close()
    finally:
        fleet.close()

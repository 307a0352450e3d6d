"""The operator console's screen (textual) and its Zenoh link, for `eventstl console`.

The fleet table (poses, modes, battery), the plan and its active items, the events and the
feedback as it arrives; one key per event (1-9) toggles it, `s` sends an estop (latched in
every agent; the banner says when the base station's broadcast confirms it, and how many robots
report they hold), `r` asks before it resumes;
a banner says when the base station or a robot is lost. The console keeps one Zenoh session
open, so a key press is one put: it reaches the robots as fast as the message itself, with no
process start-up.
"""

from __future__ import annotations

import threading
import time
from typing import Any

import zenoh
from rich.text import Text
from textual.app import App, ComposeResult
from textual.binding import Binding
from textual.containers import Vertical
from textual.screen import ModalScreen
from textual.widgets import DataTable, Footer, RichLog, Static

from eventstl.cli.console_state import (
    EVENT_KEYS,
    ConsoleState,
    ConsoleView,
    StopState,
    estop_origin,
)
from eventstl.wire.keys import FleetKeys
from eventstl.wire.messages import DropCounter, estop_payload, event_payload
from eventstl.wire.session import declare_json_subscriber, fetch_mission, put_json
from eventstl.wire.watch import declare_fleet_watch

REFRESH_S = 0.2
_ROBOT_COLUMNS = ("robot", "alive", "x m", "y m", "theta rad", "mode", "battery", "last seen")


class ConsoleLink:
    """The console on the network: what the fleet broadcasts goes into `state`; the keys'
    commands go out as puts on the open session."""

    def __init__(self, session: zenoh.Session, keys: FleetKeys, state: ConsoleState,
                 operator: str | None = None) -> None:
        self._session = session
        self._operator = operator
        self._keys = keys
        self.state = state
        self.drops = DropCounter()
        self._stop = threading.Event()
        self._declared = [
            *declare_fleet_watch(
                session, keys, self.drops,
                robot_token=state.on_robot_token,
                base_token=lambda _base, alive: state.on_base_token(alive),
                state=lambda robot, payload: state.on_state(robot, payload, time.monotonic()),
                plan=lambda payload: state.on_plan(payload, time.monotonic()),
                events=state.on_events,
            ),
            *(declare_json_subscriber(session, key, "feedback",
                                      lambda _key, payload: state.on_feedback(payload),
                                      self.drops) for key in keys.all_feedback),
            declare_json_subscriber(session, keys.estop_state, "estop_state",
                                    lambda _key, payload: state.on_estop_state(payload),
                                    self.drops),
        ]
        self._mission = threading.Thread(target=self._fetch_mission, daemon=True)
        self._mission.start()

    def _fetch_mission(self) -> None:
        mission = fetch_mission(self._session, self._keys, self._stop)
        if mission is not None:
            self.state.on_mission(mission)

    def set_event(self, name: str, value: bool) -> None:
        put_json(self._session, self._keys.event(name), "event", event_payload(value))

    def send_stop(self, stop: bool) -> None:
        """Estop (True) or resume (False) every robot of the fleet."""
        self.state.requested_stop(stop)  # before the put: the confirmation may come at once
        put_json(self._session, self._keys.estop, "estop", estop_payload(stop, self._operator))

    def close(self) -> None:
        self._stop.set()
        for declared in reversed(self._declared):
            declared.undeclare()


class ConfirmResume(ModalScreen[bool]):
    """Resume drives every robot again: the operator says so twice."""

    BINDINGS = [Binding("y", "answer(True)", "yes, resume"),
                Binding("n", "answer(False)", "no"),
                Binding("escape", "answer(False)", "no", show=False)]

    def compose(self) -> ComposeResult:
        yield Static("Resume every robot? They drive again at once.  [b]y[/b] yes / "
                     "[b]n[/b] no", id="confirm")

    def action_answer(self, yes: bool) -> None:
        self.dismiss(yes)


def _banner(view: ConsoleView) -> tuple[str, str]:
    """(text, style) of the banner: losses first, then the stop, then all well."""
    if view.mission is None and not view.base_alive:
        return "NO BASE STATION: waiting for one to serve a mission", "bold white on red"
    if view.base_lost:
        return ("BASE STATION LOST: the robots hold their wheels until it is back",
                "bold white on red")
    if view.lost_robots:
        return f"ROBOT LOST: {', '.join(view.lost_robots)}", "bold white on red"
    if view.stop is StopState.CONFIRMED:
        return (f"ESTOP{estop_origin(view.estop)}, confirmed by the base station: "
                f"{view.robots_held} of {len(view.robots)} robots hold (r resumes)",
                "bold white on red")
    if view.stop in (StopState.SENT, StopState.RESUME_SENT):
        return view.stop.value.upper(), "bold black on yellow"
    name = view.mission.name if view.mission else "?"
    return f"mission {name}: running", "bold black on green"


def _plan_text(view: ConsoleView) -> str:
    plan = view.plan
    if plan is None:
        return "plan: none received"
    items = sorted({entry.item for entry in plan.active})
    lines = [f"plan #{plan.seq} at t={plan.t:.1f} s; active items: "
             f"{', '.join(items) or 'none'}"]
    for entry in plan.active:
        end = "inf" if entry.b is None else f"{entry.t_int + entry.b:.1f}"
        lines.append(f"  {entry.item} / {entry.prop} on {entry.robot}: "
                     f"[{entry.t_int + entry.a:.1f}, {end}] s")
    return "\n".join(lines)


def _events_text(view: ConsoleView) -> str:
    if not view.event_keys:
        return "events: none in this mission"
    return "events:  " + "   ".join(
        f"[b]{key}[/b] {name}={'ON' if view.events[name] else 'off'}"
        for key, name in view.event_keys)


def _robot_row(robot: Any, now_s: float) -> tuple[str, ...]:
    state = robot.state
    if state is None:
        return (robot.robot, "yes" if robot.alive else "no", "-", "-", "-", "-", "-", "never")
    battery = "?" if state.battery is None else f"{100 * state.battery:.0f}%"
    return (robot.robot, "yes" if robot.alive else "no", f"{state.x:.2f}",
            f"{state.y:.2f}", f"{state.theta:.2f}", state.mode, battery,
            f"{now_s - robot.seen_s:.1f} s ago")


class ConsoleApp(App):
    """The screen: reads the link's state every REFRESH_S; keys act through the link."""

    TITLE = "eventstl console"
    CSS = """
    #banner { height: 1; padding: 0 1; }
    #plan, #events { padding: 0 1; }
    #robots { height: auto; max-height: 12; }
    #feedback { height: 1fr; border: round $secondary; }
    #confirm { width: 60; padding: 1 2; border: thick $error; background: $panel; }
    ConfirmResume { align: center middle; }
    """
    BINDINGS = [
        *(Binding(key, f"toggle_event({index})", f"event {key}", show=False)
          for index, key in enumerate(EVENT_KEYS)),
        Binding("s", "estop", "estop"),
        Binding("r", "resume", "resume"),
        Binding("q", "quit", "quit"),
    ]

    def __init__(self, link: ConsoleLink) -> None:
        super().__init__()
        self.link = link
        self._feedback_shown = 0

    def compose(self) -> ComposeResult:
        yield Static(id="banner")
        with Vertical():
            yield DataTable(id="robots", cursor_type="none")
            yield Static(id="events")
            yield Static(id="plan")
            yield RichLog(id="feedback", wrap=True, markup=False)
        yield Footer()

    def on_mount(self) -> None:
        self.query_one("#robots", DataTable).add_columns(*_ROBOT_COLUMNS)
        self.refresh_view()
        self.set_interval(REFRESH_S, self.refresh_view)

    def view(self) -> ConsoleView:
        return self.link.state.snapshot(time.monotonic())

    def refresh_view(self) -> None:
        view = self.view()
        text, style = _banner(view)
        self.query_one("#banner", Static).update(Text(text, style=style))
        table = self.query_one("#robots", DataTable)
        table.clear()
        for robot in view.robots:
            table.add_row(*_robot_row(robot, view.now_s))
        self.query_one("#events", Static).update(_events_text(view))
        self.query_one("#plan", Static).update(_plan_text(view))
        log = self.query_one("#feedback", RichLog)
        new = min(view.feedback_total - self._feedback_shown, len(view.feedback))
        for record in view.feedback[len(view.feedback) - new:]:
            items = ", ".join(record.items)
            log.write(f"t={record.t:.1f} s [{record.kind}]"
                      f"{' ' + items + ':' if items else ''} {record.message}")
        self._feedback_shown = view.feedback_total

    def action_toggle_event(self, index: int) -> None:
        keys = self.view().event_keys
        if index >= len(keys):
            self.bell()
            return
        _, name = keys[index]
        value = not self.link.state.event_value(name)
        self.link.set_event(name, value)
        self.notify(f"{name} {'set' if value else 'cleared'} (the events line shows the "
                    "base's broadcast)")

    def action_estop(self) -> None:
        self.link.send_stop(True)
        self.refresh_view()

    def action_resume(self) -> None:
        def answered(yes: bool | None) -> None:
            if yes:
                self.link.send_stop(False)
                self.refresh_view()

        self.push_screen(ConfirmResume(), answered)

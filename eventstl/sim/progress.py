"""How far a simulation is, for whoever watches it: a bar on a terminal; elsewhere (a log, CI,
`make demo 2>&1 | tee`) a plain line every few seconds, so a long run is never silent."""

from __future__ import annotations

import time
from types import TracebackType

from rich.console import Console
from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn

PLAIN_LINE_EVERY_S = 5.0
"""Wall time between two plain progress lines (s)."""


class RunProgress:
    """Mission time `t` (s) of a run of `total_s` s, on `console` (a context manager).

    `stage(text)` names what the run is doing (e.g. "starting the stack"); `update(t_s)`
    moves it on. Safe to call `update` every tick: plain lines are rate-limited.
    """

    def __init__(self, console: Console, label: str, total_s: float,
                 every_s: float = PLAIN_LINE_EVERY_S) -> None:
        self._console = console
        self._label = label
        self._total_s = total_s
        self._every_s = every_s
        self._started_s = self._last_line_s = time.monotonic()
        self._bar: Progress | None = None
        if console.is_terminal:
            columns = (TextColumn(f"[bold]{label}" + " {task.description}"), BarColumn(),
                       TextColumn("t = {task.completed:.1f} / {task.total:.0f} s"),
                       TimeElapsedColumn())
            self._bar = Progress(*columns, console=console, transient=True)
            self._task = self._bar.add_task("", total=total_s)

    def __enter__(self) -> RunProgress:
        if self._bar is not None:
            self._bar.start()
        return self

    def __exit__(self, kind: type[BaseException] | None, error: BaseException | None,
                 trace: TracebackType | None) -> None:
        if self._bar is not None:
            self._bar.stop()

    def stage(self, text: str) -> None:
        """What the run does now; a line of its own off a terminal."""
        if self._bar is not None:
            self._bar.update(self._task, description=text)
        else:
            self._line(text)

    def update(self, t_s: float) -> None:
        """The run has reached mission time `t_s` (s)."""
        shown_s = min(max(t_s, 0.0), self._total_s)
        if self._bar is not None:
            self._bar.update(self._task, completed=shown_s)
            return
        now_s = time.monotonic()
        if now_s - self._last_line_s >= self._every_s:
            self._line(f"t = {shown_s:.1f} / {self._total_s:g} s")

    def _line(self, text: str) -> None:
        self._last_line_s = time.monotonic()
        elapsed_s = self._last_line_s - self._started_s
        self._console.print(f"{self._label}: {text} ({elapsed_s:.0f} s elapsed)",
                            markup=False, highlight=False)

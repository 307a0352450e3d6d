"""The pace of a periodic loop: a tick every period, an extra one at once when woken.

The base station's planner loop, the onboard agent's control loop and the simulation world's
motion-capture loop all tick at a fixed rate on the monotonic clock, tick early for news (a
new plan, an event change) without shifting their cadence, and skip the ticks they were too
slow for instead of bursting to catch up.

Neutral module: it imports nothing of eventstl, so base_station/, onboard/ and sim/ share it.
"""

from __future__ import annotations

import threading
import time


class Ticker:
    """Paces one loop at `rate_hz`: `while ticker.wait(): tick()`.

    `wake()` and `stop()` may be called from any thread (Zenoh callbacks, a signal's
    callback); `wait()` and `defer()` belong to the loop's thread.
    """

    def __init__(self, rate_hz: float) -> None:
        self.period_s = 1.0 / rate_hz
        self._wake = threading.Event()
        self._stop = threading.Event()
        self._next_s: float | None = None  # monotonic time of the next due tick
        self._deferred = False  # defer() set _next_s since the last tick: keep it

    def wait(self) -> bool:
        """Block until the next tick is due or `wake()` was called; False once stopped.

        The first call returns at once. After a due tick the next one is a period later (or
        at once, if the loop fell behind); an early tick leaves the cadence as it was.
        """
        if self._stop.is_set():
            return False
        now_s = time.monotonic()
        if self._next_s is None:
            self._next_s = now_s
        elif self._deferred:
            self._deferred = False
        elif now_s >= self._next_s:
            self._next_s = max(self._next_s + self.period_s, now_s)
        if self._wake.wait(max(0.0, self._next_s - time.monotonic())):
            self._wake.clear()
        return not self._stop.is_set()

    def defer(self, delay_s: float) -> None:
        """Make the next tick due `delay_s` (s) from now instead of a period after the last."""
        self._next_s = time.monotonic() + delay_s
        self._deferred = True

    def wake(self) -> None:
        """Tick at once (from any thread)."""
        self._wake.set()

    def stop(self) -> None:
        """Make `wait()` return False from now on (from any thread)."""
        self._stop.set()
        self._wake.set()

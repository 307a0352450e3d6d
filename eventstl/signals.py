"""SIGINT and SIGTERM as a request to stop, for the long-running processes.

`eventstl base`, `eventstl robot`, `eventstl fake-create`, the simulation's world and its
launcher all end the same way: the signal only sets a flag and calls the callbacks the process
registered (stop the loop, interrupt the launcher's polling), so each loop ends at a tick
boundary and its cleanup (wheels stopped, robot in Passive, MCAP summary written, children
stopped in order) runs in order, instead of an exception raised in the middle of a serial
write or a Zenoh call.

The handler itself only writes a byte to a pipe; a watcher thread sets the flag and runs the
callbacks. A handler that set a threading.Event itself could deadlock: it runs on the main
thread, which may be inside a wait on that very Event, holding its lock.

Neutral module: it imports nothing of eventstl, so cli/ and sim/ may both use it.
"""

from __future__ import annotations

import os
import signal
import threading
from collections.abc import Callable
from types import FrameType
from typing import Any

SIGNALS = (signal.SIGINT, signal.SIGTERM)
EXIT_INTERRUPTED = 130
"""Exit code of a command stopped by Ctrl-C: 128 + SIGINT, as shells report it."""
_REQUEST = b"!"


class Termination:
    """SIGINT/SIGTERM, while inside the `with` block, as the Event `requested` plus callbacks.

    Callbacks run on the watcher thread (keep them short and thread-safe, e.g. a loop's
    `stop()`), or at once in `on_request` if a signal already came. Off the main thread
    (where Python cannot take signals) the block installs nothing and `requested` stays clear.
    """

    def __init__(self) -> None:
        self.requested = threading.Event()
        self._lock = threading.Lock()
        self._callbacks: list[Callable[[], None]] = []
        self._previous: dict[int, Any] = {}
        self._read_fd = self._write_fd = -1
        self._watcher: threading.Thread | None = None

    def on_request(self, callback: Callable[[], None]) -> None:
        """Call `callback` when a signal comes (at once if one already came)."""
        with self._lock:
            self._callbacks.append(callback)
            already = self.requested.is_set()
        if already:
            callback()

    def _handle(self, signum: int, frame: FrameType | None) -> None:
        try:
            os.write(self._write_fd, _REQUEST)
        except BlockingIOError:
            pass  # the pipe is full of requests the watcher has yet to read: nothing to add

    def _watch(self) -> None:
        while os.read(self._read_fd, 1) == _REQUEST:
            with self._lock:
                self.requested.set()
                callbacks = list(self._callbacks)
            for callback in callbacks:
                callback()

    def __enter__(self) -> Termination:
        if threading.current_thread() is not threading.main_thread():
            return self
        self._read_fd, self._write_fd = os.pipe()
        os.set_blocking(self._write_fd, False)
        self._watcher = threading.Thread(target=self._watch, name="termination", daemon=True)
        self._watcher.start()
        for signum in SIGNALS:
            self._previous[signum] = signal.signal(signum, self._handle)
        return self

    def __exit__(self, *exc_info: object) -> None:
        if self._watcher is None:
            return
        for signum, previous in self._previous.items():
            signal.signal(signum, previous)
        os.close(self._write_fd)  # the watcher reads end-of-file and returns
        self._watcher.join()
        os.close(self._read_fd)

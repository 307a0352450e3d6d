"""Long native work run in a forked child process, so that Ctrl-C is honoured at once.

Spot's C++ holds the GIL while it translates a formula or solves a game, and never returns
to Python meanwhile: a signal handler (KeyboardInterrupt) waits until it is done, for minutes
on a large automaton, and a thread does not help. The parent process waits for the child's
result on a pipe, which a signal interrupts; on Ctrl-C (or any exception) it kills the child
and waits for it, so nothing is left running. On Linux the child also dies with the parent
(SIGTERM or SIGKILL of `eventstl base` during a build leaves no Spot behind).
"""

from __future__ import annotations

import ctypes
import multiprocessing
import os
import signal
import sys
import traceback
from collections.abc import Callable
from multiprocessing.connection import Connection
from typing import Any, TypeVar

from eventstl.spec.errors import MissionError

T = TypeVar("T")
_RETURNED, _BAD_INPUT, _FAILED = "returned", "bad input", "failed"
_PR_SET_PDEATHSIG = 1


class ChildFailed(RuntimeError):
    """The child raised an unexpected exception (its traceback is the message) or died."""


def _child_main(parent_pid: int, sender: Connection, function: Callable[..., Any],
                args: tuple) -> None:
    # The terminal's Ctrl-C reaches the child too: the parent alone answers it (and kills
    # the child), so the child prints no traceback of its own.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    if sys.platform.startswith("linux"):
        ctypes.CDLL(None).prctl(_PR_SET_PDEATHSIG, signal.SIGKILL, 0, 0, 0)
        if os.getppid() != parent_pid:  # the parent died before the line above
            os._exit(1)
    try:
        outcome: tuple[str, Any] = (_RETURNED, function(*args))
    except MissionError as error:
        # MissionError does not survive pickling with its place; send its fields
        outcome = (_BAD_INPUT, (error.message, error.path, error.line, error.col))
    except Exception:
        outcome = (_FAILED, traceback.format_exc())
    sender.send(outcome)
    sender.close()


def run_in_child(function: Callable[..., T], *args: Any) -> T:
    """`function(*args)` computed in a forked child process (its result must pickle).

    MissionError in the child is raised here with its file and position; KeyboardInterrupt
    here kills the child first. Linux and macOS (fork).
    """
    context = multiprocessing.get_context("fork")
    receiver, sender = context.Pipe(duplex=False)
    child = context.Process(target=_child_main, args=(os.getpid(), sender, function, args),
                            daemon=True)
    child.start()
    sender.close()
    try:
        outcome, value = receiver.recv()
    except EOFError:
        child.join()
        raise ChildFailed(f"the worker process ended with exit code {child.exitcode} "
                          "before it answered") from None
    except BaseException:
        child.kill()
        child.join()
        raise
    finally:
        receiver.close()
    child.join()
    if outcome == _BAD_INPUT:
        raise MissionError(*value)
    if outcome == _FAILED:
        raise ChildFailed(f"in the worker process:\n{value}")
    return value

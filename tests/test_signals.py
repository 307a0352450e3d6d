"""Termination: real SIGINT/SIGTERM sent to this test process inside the block."""

from __future__ import annotations

import os
import signal
import threading

import pytest

from eventstl.signals import Termination

WAIT_S = 10.0


@pytest.mark.parametrize("signum", [signal.SIGINT, signal.SIGTERM])
def test_a_signal_sets_requested_and_runs_the_callbacks_then_the_handlers_come_back(signum):
    before = signal.getsignal(signum)
    woken = threading.Event()
    calls: list[str] = []
    with Termination() as termination:
        termination.on_request(lambda: calls.append("first"))
        termination.on_request(woken.set)
        assert not termination.requested.is_set()
        os.kill(os.getpid(), signum)
        # The main thread waits on an Event a callback sets: the handler must not set it
        # itself, or a signal arriving inside this wait could deadlock.
        assert woken.wait(WAIT_S)
        assert termination.requested.wait(WAIT_S)
        assert calls == ["first"]
    assert signal.getsignal(signum) is before


def test_a_callback_registered_after_the_signal_runs_at_once():
    with Termination() as termination:
        os.kill(os.getpid(), signal.SIGTERM)
        assert termination.requested.wait(WAIT_S)
        calls: list[bool] = []
        termination.on_request(lambda: calls.append(True))
        assert calls == [True]


def test_every_signal_runs_the_callbacks_again(wait_until):
    calls: list[bool] = []
    with Termination() as termination:
        termination.on_request(lambda: calls.append(True))
        os.kill(os.getpid(), signal.SIGINT)
        assert wait_until(lambda: len(calls) == 1)
        os.kill(os.getpid(), signal.SIGTERM)
        assert wait_until(lambda: len(calls) == 2)


def test_off_the_main_thread_nothing_is_installed():
    before = signal.getsignal(signal.SIGTERM)
    seen: list[object] = []

    def enter() -> None:
        with Termination() as termination:
            seen.append(signal.getsignal(signal.SIGTERM))
            seen.append(termination.requested.is_set())

    thread = threading.Thread(target=enter)
    thread.start()
    thread.join(WAIT_S)
    assert seen == [before, False]

"""Ticker: the loop pacing the base station, the agent and the world share.

The period here is 100 s, so any wait that returns did so because of the first tick, a
wake(), a defer() or a stop(), never because a period passed; each wait runs on a thread
joined with a generous timeout.
"""

from __future__ import annotations

import threading

from eventstl.ticker import Ticker

SLOW_RATE_HZ = 0.01
JOIN_S = 10.0


def _wait_on_a_thread(ticker: Ticker) -> tuple[threading.Thread, list[bool]]:
    results: list[bool] = []
    thread = threading.Thread(target=lambda: results.append(ticker.wait()), daemon=True)
    thread.start()
    return thread, results


def test_the_first_wait_returns_at_once_and_the_next_waits_for_its_period():
    ticker = Ticker(SLOW_RATE_HZ)
    assert ticker.period_s == 100.0
    first, results = _wait_on_a_thread(ticker)
    first.join(JOIN_S)
    assert results == [True]
    second, results = _wait_on_a_thread(ticker)
    second.join(0.3)
    assert second.is_alive() and results == []
    ticker.stop()
    second.join(JOIN_S)
    assert results == [False]


def test_wake_ticks_at_once_from_another_thread():
    ticker = Ticker(SLOW_RATE_HZ)
    assert ticker.wait()
    waiting, results = _wait_on_a_thread(ticker)
    ticker.wake()
    waiting.join(JOIN_S)
    assert results == [True]


def test_defer_moves_the_next_tick():
    ticker = Ticker(SLOW_RATE_HZ)
    assert ticker.wait()
    ticker.defer(0.0)
    waiting, results = _wait_on_a_thread(ticker)
    waiting.join(JOIN_S)
    assert results == [True]


def test_once_stopped_every_wait_is_false_at_once():
    ticker = Ticker(SLOW_RATE_HZ)
    ticker.stop()
    for _ in range(2):
        waiting, results = _wait_on_a_thread(ticker)
        waiting.join(JOIN_S)
        assert results == [False]

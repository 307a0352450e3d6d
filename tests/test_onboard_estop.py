"""The agent's estop latch: operators latch and release, the base's broadcast only latches."""

from __future__ import annotations

from eventstl.onboard.estop import STALE_AFTER_RESUME_S, EstopLatch


def test_operators_latch_and_release():
    latch = EstopLatch()
    assert latch.command(True, 0.0) is True and latch.latched
    assert latch.command(False, 1.0) is False and not latch.latched


def test_a_latched_broadcast_stops_a_robot_that_missed_the_command_or_joined_late():
    latch = EstopLatch()
    assert latch.broadcast(True, 0.0) is True and latch.latched
    assert latch.broadcast(True, 1.0) is False and latch.latched  # already stopped


def test_a_broadcast_never_releases_a_stop():
    latch = EstopLatch()
    latch.command(True, 0.0)
    assert latch.broadcast(False, 0.5) is False
    assert latch.latched  # a stale "running" broadcast does not resume the robot


def test_a_latched_broadcast_sent_before_the_base_heard_the_resume_is_stale():
    latch = EstopLatch()
    latch.command(True, 0.0)
    latch.command(False, 10.0)
    assert latch.broadcast(True, 10.0 + STALE_AFTER_RESUME_S / 2) is False
    assert not latch.latched
    latch.broadcast(False, 10.0 + STALE_AFTER_RESUME_S / 2)  # the base confirms the resume
    assert latch.broadcast(True, 10.0 + STALE_AFTER_RESUME_S / 2) is True  # a new stop


def test_a_base_that_never_confirms_the_resume_stops_the_robot_again():
    latch = EstopLatch()
    latch.command(True, 0.0)
    latch.command(False, 10.0)
    assert latch.broadcast(True, 10.0 + STALE_AFTER_RESUME_S) is True
    assert latch.latched

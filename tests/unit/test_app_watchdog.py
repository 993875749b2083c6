"""The watchdog thread: trips once, on its own thread, only when armed and not kicked."""

from __future__ import annotations

import threading
import time

import pytest

from uam_offboard.app.watchdog import LoopWatchdog


def wait_until(pred, timeout_s=2.0):
    deadline = time.monotonic() + timeout_s
    while not pred():
        if time.monotonic() > deadline:
            return False
        time.sleep(0.005)
    return True


def test_trips_once_on_its_own_thread_after_the_timeout():
    calls, notes = [], []

    def on_trip(stall_s):
        calls.append((threading.current_thread().name, stall_s, time.monotonic()))
        return "held"

    wd = LoopWatchdog(0.1, on_trip, on_tripped=lambda s, a: notes.append((s, a)))
    wd.start()
    try:
        wd.arm()
        t0 = time.monotonic()
        assert wait_until(lambda: calls)
        name, stall, t = calls[0]
        assert name == "uam-loop-watchdog"
        assert 0.1 < stall < 0.2 and 0.1 <= t - t0 < 0.25
        time.sleep(0.2)
        assert len(calls) == 1 and wd.tripped and wd.action == "held"
        assert notes == [(stall, "held")]
    finally:
        wd.stop()
        wd.join(1.0)


def test_kicks_keep_it_quiet_and_disarmed_it_never_trips():
    calls = []
    wd = LoopWatchdog(0.1, lambda s: calls.append(s) or "x")
    wd.start()
    try:
        wd.arm()
        end = time.monotonic() + 0.4
        while time.monotonic() < end:
            wd.kick()
            time.sleep(0.01)
        assert not calls and wd.worst_gap_s < 0.1
        wd.disarm()
        time.sleep(0.3)
        assert not calls and not wd.tripped
    finally:
        wd.stop()
        wd.join(1.0)
    assert not wd.is_alive()


def test_a_failing_action_is_reported_not_raised():
    def boom(_):
        raise RuntimeError("no link")

    wd = LoopWatchdog(0.05, boom)
    wd.start()
    try:
        wd.arm()
        assert wait_until(lambda: wd.tripped and wd.action)
        assert "RuntimeError: no link" in wd.action
        assert wd.is_alive()
    finally:
        wd.stop()
        wd.join(1.0)


def test_timeout_must_be_positive():
    with pytest.raises(ValueError, match="timeout_s"):
        LoopWatchdog(0.0, lambda s: "")

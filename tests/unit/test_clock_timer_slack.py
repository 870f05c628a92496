"""The real-time clock asks the kernel for exact wake-ups on the loop's thread (timer slack)."""

from __future__ import annotations

import ctypes
import sys
import threading

import pytest

from vehicle.clock import RealtimeClock, set_timer_slack_ns

PR_GET_TIMERSLACK = 30

pytestmark = pytest.mark.skipif(not sys.platform.startswith("linux"), reason="prctl is Linux's")


def _slack_ns() -> int:
    return ctypes.CDLL(None).prctl(PR_GET_TIMERSLACK, 0, 0, 0, 0)


def _in_a_thread(fn):
    """fn's result, run in a new thread (timer slack is per thread: the test's stays as it is)."""
    out: list = []
    t = threading.Thread(target=lambda: out.append(fn()))
    t.start()
    t.join(10.0)
    assert out, "the thread did not finish"
    return out[0]


def test_restart_sets_the_loop_threads_timer_slack_to_1_ns():
    def run():
        assert set_timer_slack_ns(50_000) and _slack_ns() == 50_000
        clock = RealtimeClock(0.001, max_samples=16)  # __init__ restarts, on this thread
        after_init = _slack_ns()
        set_timer_slack_ns(50_000)
        clock.restart(0.0)
        return after_init, _slack_ns()

    before = _slack_ns()
    assert _in_a_thread(run) == (1, 1)
    assert _slack_ns() == before  # only the calling thread changed


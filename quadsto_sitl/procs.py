"""Stopping a child process by its PID: SIGTERM, a bounded wait, then SIGKILL.

Every launcher and test that starts a process (vehicle, daemon, MAVProxy, the demo's children)
stops it through `stop_process`, so none is left running and none is waited on forever;
`wait_or_stop` is the launchers' readiness wait that stops the process if the wait fails.
"""

from __future__ import annotations

import os
import signal
import subprocess


def stop_process(proc: subprocess.Popen, timeout_s: float = 10.0) -> int | None:
    """Stop `proc` by PID (SIGTERM, wait up to timeout_s, then SIGKILL); return its exit code."""
    if proc.poll() is None:
        try:
            os.kill(proc.pid, signal.SIGTERM)
            proc.wait(timeout_s)
        except subprocess.TimeoutExpired:
            os.kill(proc.pid, signal.SIGKILL)
            proc.wait(timeout_s)
        except ProcessLookupError:
            pass
    return proc.poll()


def wait_or_stop(handle, wait, timeout_s: float):
    """Return handle once wait(timeout_s) returns; on any failure, Ctrl-C included, stop the
    just-started process first (handle.stop()) so that nothing is left behind."""
    try:
        wait(timeout_s)
    except BaseException:
        handle.stop()
        raise
    return handle

"""stop_process: SIGTERM first, SIGKILL for a process that ignores it, no wait without bound;
wait_or_stop: a launcher whose readiness wait fails stops what it started."""

import signal
import subprocess
import sys

import pytest

from quadsto_sitl.procs import stop_process, wait_or_stop


def _child(code: str) -> subprocess.Popen:
    p = subprocess.Popen([sys.executable, "-c", code + "\nprint('up', flush=True)\nimport time\ntime.sleep(60)"],
                         stdout=subprocess.PIPE, text=True)
    assert p.stdout.readline().strip() == "up"
    return p


def test_sigterm_stops_a_well_behaved_process():
    p = _child("")
    assert stop_process(p, timeout_s=5) == -signal.SIGTERM
    p.stdout.close()


def test_sigkill_stops_a_process_that_ignores_sigterm():
    p = _child("import signal; signal.signal(signal.SIGTERM, signal.SIG_IGN)")
    assert stop_process(p, timeout_s=0.5) == -signal.SIGKILL
    p.stdout.close()


def test_already_exited_process_is_left_alone():
    p = subprocess.Popen([sys.executable, "-c", "raise SystemExit(3)"])
    p.wait(10)
    assert stop_process(p) == 3


class _Handle:
    def __init__(self, proc):
        self.proc = proc

    def stop(self):
        stop_process(self.proc, timeout_s=5)


@pytest.mark.parametrize("error", [TimeoutError("not ready"), KeyboardInterrupt()])
def test_wait_or_stop_stops_the_process_when_the_wait_fails(error):
    h = _Handle(_child(""))

    def wait(timeout_s):
        assert timeout_s == 2.5
        raise error

    with pytest.raises(type(error)):
        wait_or_stop(h, wait, 2.5)
    assert h.proc.poll() == -signal.SIGTERM
    h.proc.stdout.close()


def test_wait_or_stop_returns_the_handle_of_a_ready_process():
    h = _Handle(_child(""))
    seen = []
    assert wait_or_stop(h, seen.append, 1.0) is h
    assert seen == [1.0] and h.proc.poll() is None
    h.stop()
    h.proc.stdout.close()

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


def test_free_port_is_bindable_and_outside_the_ephemeral_range():
    """What the kernel hands a port-0 bind (anyone's) is never one free_port gave out."""
    import socket

    from quadsto_sitl.procs import _ephemeral_low, free_port

    low = _ephemeral_low()
    for kind, stype in (("udp", socket.SOCK_DGRAM), ("tcp", socket.SOCK_STREAM)):
        ports = {free_port(kind) for _ in range(50)}
        assert len(ports) > 40  # random picks, not one port over and over
        assert all(20000 <= p < low for p in ports), sorted(ports)[:5]
        for p in list(ports)[:5]:
            with socket.socket(socket.AF_INET, stype) as s:
                s.bind(("127.0.0.1", p))  # free, as said


def test_free_port_never_gives_the_same_port_twice(monkeypatch):
    """A fleet picks all its ports before any is bound: a repeated pick must be skipped."""
    from quadsto_sitl import procs

    first = procs.free_port("tcp")
    picks = iter([first, first, first])
    real = procs._rng.randrange
    monkeypatch.setattr(procs._rng, "randrange", lambda a, b: next(picks, None) or real(a, b))
    assert procs.free_port("tcp") != first


def test_free_port_skips_a_port_in_use(monkeypatch):
    import socket

    from quadsto_sitl import procs

    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as busy:
        busy.bind(("127.0.0.1", 0))
        taken = busy.getsockname()[1]
        picks = iter([taken, taken])
        real = procs._rng.randrange
        monkeypatch.setattr(procs, "_ephemeral_low", lambda: 60000)
        monkeypatch.setattr(procs._rng, "randrange", lambda a, b: next(picks, None) or real(a, b))
        port = procs.free_port("udp")
        assert port != taken and 20000 <= port < 60000

"""stop_process: SIGTERM first, SIGKILL for a process that ignores it, no wait without bound."""

import signal
import subprocess
import sys

from quadsto_sitl.procs import stop_process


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

"""Start a `quadsto-sitl offboard` daemon process next to a vehicle: for tests and benchmarks.

    with launch_offboard("--estimator", "sto", "--json") as d:      # binds 127.0.0.1:0
        with launch_vehicle("--sensors", "partial", offboard_target=d.port) as v:
            doc = d.wait_json(timeout_s=120)                          # its --json summary

The daemon binds a free port itself and says which on stderr ("listening on HOST:PORT"), so
nothing races for a port. Every process is stopped by its PID (SIGTERM, then SIGKILL).
"""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
import threading

from .procs import stop_process, wait_or_stop

_LISTEN = re.compile(r"offboard: listening on ([\d.]+):(\d+)")


class OffboardHandle:
    """A running daemon: its port, stderr lines, and its JSON summary once it exits."""

    def __init__(self, proc: subprocess.Popen) -> None:
        self.proc = proc
        self.pid = proc.pid
        self.port: int | None = None
        self.err_lines: list[str] = []
        self.out_lines: list[str] = []
        self._port_evt = threading.Event()
        self._err = threading.Thread(target=self._read_err, daemon=True)
        self._err.start()
        self._out = threading.Thread(target=self._read_out, daemon=True)
        self._out.start()

    def _read_out(self) -> None:
        for line in self.proc.stdout:
            self.out_lines.append(line.rstrip("\n"))

    def _read_err(self) -> None:
        for line in self.proc.stderr:
            self.err_lines.append(line.rstrip("\n"))
            m = _LISTEN.search(line)
            if m and self.port is None:
                self.port = int(m.group(2))
                self._port_evt.set()
        self._port_evt.set()

    def wait_port(self, timeout_s: float) -> int:
        if not self._port_evt.wait(timeout_s) or self.port is None:
            self.stop()
            raise RuntimeError("offboard daemon did not start:\n" + self.stderr())
        return self.port

    def stderr(self) -> str:
        return "\n".join(self.err_lines)

    def wait_json(self, timeout_s: float) -> dict:
        """Wait for the process to exit; return the last JSON object it printed."""
        try:
            self.proc.wait(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            self.stop()
            raise RuntimeError(f"offboard daemon still running after {timeout_s} s:\n"
                               + self.stderr()[-3000:]) from None
        self._err.join(5)
        self._out.join(5)
        for line in reversed(self.out_lines):
            line = line.strip()
            if line.startswith("{"):
                return json.loads(line)
        raise RuntimeError(f"no JSON from the daemon (exit {self.proc.returncode}):\n"
                           + self.stderr()[-3000:])

    @property
    def returncode(self) -> int | None:
        return self.proc.poll()

    def signal(self, signum: int) -> None:
        if self.proc.poll() is None:
            os.kill(self.pid, signum)

    def stop(self, timeout_s: float = 10.0) -> None:
        """SIGTERM by PID, wait, SIGKILL if needed."""
        stop_process(self.proc, timeout_s)

    def __enter__(self) -> "OffboardHandle":
        return self

    def __exit__(self, *exc) -> None:
        self.stop()
        for f in (self.proc.stdout, self.proc.stderr):
            try:
                f.close()
            except (OSError, ValueError):
                pass


def launch_offboard(*args: str, timeout_s: float = 60.0, env: dict | None = None,
                    profile_to: str | None = None) -> OffboardHandle:
    """Start `python -m quadsto_sitl.cli offboard --connect udpin:127.0.0.1:0 ARGS...`.

    `profile_to`: run it under cProfile, writing the stats to this path at exit.
    """
    cmd = [sys.executable]
    if profile_to:
        cmd += ["-m", "cProfile", "-o", profile_to]
    else:
        cmd += ["-m"]
    cmd += (["-m", "quadsto_sitl.cli"] if profile_to else ["quadsto_sitl.cli"])
    cmd += ["offboard", "--connect", "udpin:127.0.0.1:0", *args]
    full_env = dict(os.environ if env is None else env)
    full_env["MAVLINK20"] = "1"
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            stdin=subprocess.DEVNULL, text=True, env=full_env)
    h = OffboardHandle(proc)
    return wait_or_stop(h, h.wait_port, timeout_s)

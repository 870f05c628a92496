"""Start a ``quadsto-vehicle`` process and talk to it: for tests, benchmarks and tools.

    with Peer() as gcs, Peer() as ctl:                        # UDP sockets on 127.0.0.1:0
        with launch_vehicle(gcs_target=gcs.port, offboard_target=ctl.port) as v:
            ctl.send_to(v.offboard_addr, msg) ...             # or ctl.recv("ATTITUDE")
            stats = v.stop()                                  # SIGTERM by PID -> the stats line

The vehicle binds free ports itself (``--gcs-bind 127.0.0.1:0``) and reports them in its ready
line, so nothing here races for a port. ``free_udp_port`` exists only for third-party peers
that insist on binding a number themselves (MAVProxy's ``udpin``).

The vehicle's stderr goes to a temporary file this module creates; ``stop()`` keeps its text
(``stderr()``) and removes the file, unless the vehicle failed (exited non-zero by itself, or
had to be killed) and said something: then the file is kept and its path printed to stderr.
"""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from collections import deque

from quadsto_sitl.mavwire.dialect import mavlink
from quadsto_sitl.mavwire.parser import new_parser, parse_datagram
from quadsto_sitl.procs import free_port, stop_process, wait_or_stop


def free_udp_port(host: str = "127.0.0.1") -> int:
    """A UDP port that was free a moment ago (quadsto_sitl.procs.free_port: outside the
    kernel's ephemeral range, so no port-0 bind is handed it before its user binds it)."""
    return free_port("udp", host)


def _wait(proc: subprocess.Popen, timeout_s: float) -> int | None:
    """The exit status within timeout_s, or None."""
    try:
        return proc.wait(timeout_s)
    except subprocess.TimeoutExpired:
        return None


class VehicleHandle:
    """A running vehicle process: its ready info, stdout lines, stderr text; stop() by PID."""

    def __init__(self, proc: subprocess.Popen, err_path: str, instances: int = 1,
                 owns_err_file: bool = False) -> None:
        self.proc = proc
        self.pid = proc.pid
        self.err_path = err_path
        # only a stderr file launch_vehicle made is removed at stop(); a caller's (a test's
        # os.devnull, a benchmark's file) is never touched
        self.owns_err_file = owns_err_file
        self.err_kept: str | None = None  # the stderr file, when kept after a failure
        self._err_text: str | None = None  # its text once the file is released
        self.instances = instances  # vehicles hosted (--instances): ready once all have said so
        self.lines: list[str] = []
        self.ready: dict | None = None      # the first vehicle's ready line
        self.readies: list[dict] = []       # every hosted vehicle's, in instance order
        self.final_stats: dict | None = None
        self.all_stats: list[dict] = []     # every stats line (one per hosted vehicle)
        self._ready_evt = threading.Event()
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self) -> None:
        for line in self.proc.stdout:
            line = line.rstrip("\n")
            self.lines.append(line)
            try:
                d = json.loads(line)
            except ValueError:
                continue
            if isinstance(d, dict) and d.get("event") == "ready":
                self.readies.append(d)
                self.ready = self.ready or d
                if len(self.readies) == self.instances:
                    self._ready_evt.set()
            elif isinstance(d, dict) and d.get("event") == "stats":
                self.final_stats = d
                self.all_stats.append(d)
        self._ready_evt.set()

    def wait_ready(self, timeout_s: float) -> dict:
        if not self._ready_evt.wait(timeout_s) or len(self.readies) < self.instances:
            self._reader.join(1.0)  # its stdout closed: the process is exiting, let it finish
            rc = self.proc.poll() if self._reader.is_alive() else _wait(self.proc, 5.0)
            self.stop(keep_failed_stderr=False)  # its stderr goes into the error raised
            why = f"exited with status {rc}" if rc is not None else \
                f"was not ready within {timeout_s} s"
            raise RuntimeError(f"vehicle {why}; stderr:\n" + self.stderr()[-3000:])
        return self.ready

    @property
    def gcs_addr(self) -> tuple[str, int]:
        h, p = self.ready["gcs"]["bind"]
        return (h if h != "0.0.0.0" else "127.0.0.1", p)

    @property
    def offboard_addr(self) -> tuple[str, int]:
        h, p = self.ready["offboard"]["bind"]
        return (h if h != "0.0.0.0" else "127.0.0.1", p)

    def stderr(self) -> str:
        if self._err_text is not None:
            return self._err_text
        try:
            with open(self.err_path, errors="replace") as fh:
                return fh.read()
        except OSError:
            return ""

    def alive(self) -> bool:
        return self.proc.poll() is None

    def stop(self, timeout_s: float = 10.0, keep_failed_stderr: bool = True) -> dict | None:
        """SIGTERM the process (by PID), wait, SIGKILL if needed; returns its stats line.
        Then the stderr file is released (see the module docstring). Idempotent."""
        running = self.proc.poll() is None
        rc = stop_process(self.proc, timeout_s)
        self._reader.join(timeout_s)
        if rc is not None:
            # failed: it exited non-zero by itself, or SIGTERM was not enough
            failed = rc == -signal.SIGKILL if running else rc != 0
            self._release_stderr(keep_failed_stderr and failed)
        return self.final_stats

    def _release_stderr(self, failed: bool) -> None:
        if self._err_text is not None:
            return
        text = self.stderr()
        self._err_text = text
        if failed and text.strip():
            self.err_kept = self.err_path
            print(f"vehicle (pid {self.pid}) failed (exit {self.proc.returncode}); its stderr "
                  f"is kept in {self.err_path}", file=sys.stderr)
            return
        if not self.owns_err_file:
            return
        try:
            if os.path.isfile(self.err_path) and not os.path.islink(self.err_path):
                os.unlink(self.err_path)  # ours: made by launch_vehicle's mkstemp
        except OSError:
            pass

    def __enter__(self) -> VehicleHandle:
        return self

    def __exit__(self, *exc) -> None:
        self.stop()


def launch_vehicle(*args: str, gcs_target: int | None = None,
                   offboard_target: int | list[int] | None = None, no_zenoh: bool = True,
                   timeout_s: float = 60.0, env: dict | None = None, clock: str = "lockstep",
                   instances: int | None = None) -> VehicleHandle:
    """Start ``python -m vehicle.cli`` on free loopback ports and wait for its ready line.

    ``gcs_target``/``offboard_target`` are the peers' UDP ports on 127.0.0.1; ``args`` are more
    CLI flags (they may override the binds and ``--clock``). The clock is lockstep unless asked
    otherwise (a bare ``quadsto-vehicle`` runs in real time; tests and tools want lockstep).
    ``instances``: one process hosting that many vehicles (``--instances``; ``offboard_target``
    then a list of ports, one per vehicle), ready once every vehicle's ready line is in.
    Raises RuntimeError if it does not get ready.
    """
    cmd = [sys.executable, "-m", "vehicle.cli", "--clock", clock, "--gcs-bind", "127.0.0.1:0",
           "--offboard-bind", "127.0.0.1:0"]
    if gcs_target is not None:
        cmd += ["--gcs-target", f"127.0.0.1:{gcs_target}"]
    if offboard_target is not None:
        ports = offboard_target if isinstance(offboard_target, list) else [offboard_target]
        cmd += ["--offboard-target", ",".join(f"127.0.0.1:{p}" for p in ports)]
    if instances is not None:
        cmd += ["--instances", str(instances)]
    if no_zenoh:
        cmd.append("--no-zenoh")
    cmd += list(args)
    fd, err_path = tempfile.mkstemp(prefix="quadsto-vehicle-", suffix=".err")
    full_env = dict(os.environ if env is None else env)
    full_env["MAVLINK20"] = "1"
    with os.fdopen(fd, "w") as err:
        proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=err, stdin=subprocess.DEVNULL,
                                text=True, bufsize=1, env=full_env)
    handle = VehicleHandle(proc, err_path, instances or 1, owns_err_file=True)
    return wait_or_stop(handle, handle.wait_ready, timeout_s)


class Peer:
    """A MAVLink 2 endpoint on a UDP socket bound to 127.0.0.1:0 (a GCS or a controller)."""

    def __init__(self, sysid: int = 255, compid: int = 190, signing_key: bytes | None = None
                 ) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 21)
        self.sock.bind(("127.0.0.1", 0))
        self.port = self.sock.getsockname()[1]
        self.mav = new_parser(sysid, compid, signing_key)
        self.received: deque = deque(maxlen=20000)  # recent history for seen_or_recv

    def send_to(self, addr, msg) -> bytes:
        buf = msg.pack(self.mav)
        self.sock.sendto(buf, addr)
        return buf

    def send_raw(self, addr, data: bytes) -> None:
        self.sock.sendto(data, addr)

    def _poll(self, timeout_s: float) -> list:
        self.sock.settimeout(max(timeout_s, 1e-4))
        try:
            data, _ = self.sock.recvfrom(65535)
        except (socket.timeout, BlockingIOError):
            return []
        msgs = [x for x in parse_datagram(self.mav, data)[0] if x.get_type() != "BAD_DATA"]
        self.received.extend(msgs)
        return msgs

    def recv(self, types=None, timeout_s: float = 5.0, cond=None):
        """The next message of one of ``types`` (str or tuple) meeting ``cond``, or None."""
        if isinstance(types, str):
            types = (types,)
        end = time.monotonic() + timeout_s
        while True:
            left = end - time.monotonic()
            if left <= 0:
                return None
            for msg in self._poll(left):
                if (types is None or msg.get_type() in types) and (cond is None or cond(msg)):
                    return msg

    def seen_or_recv(self, types, timeout_s: float = 5.0, cond=None):
        """A message already received (any time) matching, else wait for one like recv()."""
        if isinstance(types, str):
            types = (types,)
        for msg in self.received:
            if msg.get_type() in types and (cond is None or cond(msg)):
                return msg
        return self.recv(types, timeout_s, cond)

    def collect(self, duration_s: float, types=None) -> list:
        """Every message (of ``types``) received during ``duration_s``."""
        if isinstance(types, str):
            types = (types,)
        out = []
        end = time.monotonic() + duration_s
        while (left := end - time.monotonic()) > 0:
            out += [m for m in self._poll(left) if types is None or m.get_type() in types]
        return out

    def collect_sim(self, types, from_ms: int, to_ms: int, timeout_s: float = 30.0) -> list:
        """Every message of `types` (ones with time_boot_ms) stamped in [from_ms, to_ms) of
        simulated time, read in arrival order up to the first stamped to_ms or later: a window
        of the flight, not of the wall clock (a loaded machine only takes longer). TimeoutError
        if the flight does not get to to_ms within timeout_s (a bound, not a decision)."""
        if isinstance(types, str):
            types = (types,)
        out = []
        end = time.monotonic() + timeout_s
        while (left := end - time.monotonic()) > 0:
            for m in self._poll(left):
                if m.get_type() in types:
                    if m.time_boot_ms >= to_ms:
                        return out
                    if m.time_boot_ms >= from_ms:
                        out.append(m)
        raise TimeoutError(f"no {'/'.join(types)} stamped {to_ms} ms within {timeout_s:g} s")

    def drain(self) -> int:
        """Discard every datagram already waiting; returns how many."""
        n = 0
        self.sock.setblocking(False)
        try:
            while True:
                self.sock.recvfrom(65535)
                n += 1
        except (BlockingIOError, InterruptedError):
            return n
        finally:
            self.sock.setblocking(True)

    def close(self) -> None:
        self.sock.close()

    def __enter__(self) -> Peer:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def setpoint_message(time_usec: int, controls, target_system: int = 1):
    """SET_ACTUATOR_CONTROL_TARGET group 0 with 4 or 8 controls."""
    c = [float(v) for v in controls] + [0.0] * (8 - len(controls))
    return mavlink.MAVLink_set_actuator_control_target_message(time_usec, 0, target_system, 1, c)


def drive_lockstep(peer: Peer, vehicle_addr, n_steps: int, controls=(0.0, 0.0, 0.0, 0.0),
                   control_ms: int = 4, timeout_s: float = 10.0, target_system: int = 1) -> list:
    """Act as a lockstep controller for ``n_steps`` steps; returns [(ATTITUDE, LPN), ...].

    Waits for step k's ATTITUDE and LOCAL_POSITION_NED (matched on time_boot_ms, re-sends
    ignored), then replies with a setpoint stamped k. ``controls`` is a sequence or a function
    (k, attitude, local_position) -> sequence. Starts at the step the vehicle is waiting in.
    Raises TimeoutError if a step does not arrive within ``timeout_s``.
    """
    out = []
    k_ms = None
    att = lpn = None
    end = time.monotonic() + timeout_s
    while len(out) < n_steps:
        if time.monotonic() > end:
            raise TimeoutError(f"lockstep stalled after {len(out)} steps")
        for msg in peer._poll(0.05):
            t = msg.get_type()
            if t not in ("ATTITUDE", "LOCAL_POSITION_NED"):
                continue
            if k_ms is None:
                k_ms = msg.time_boot_ms
            if msg.time_boot_ms != k_ms:
                continue
            if t == "ATTITUDE":
                att = msg
            else:
                lpn = msg
            if att is not None and lpn is not None:
                out.append((att, lpn))
                c = controls(k_ms // control_ms, att, lpn) if callable(controls) else controls
                peer.send_to(vehicle_addr, setpoint_message(k_ms * 1000, c, target_system))
                k_ms += control_ms
                att = lpn = None
                end = time.monotonic() + timeout_s
                if len(out) >= n_steps:
                    break
    return out

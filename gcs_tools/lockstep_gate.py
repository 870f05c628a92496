"""Pause a lockstep flight at a simulated time: for tests that act on a flight in progress.

    vehicle    --(its offboard target: gate.port)--> gate --> controller (the daemon's port)
    controller --(replies to the gate)-------------> gate --> vehicle (the address it heard)

A lockstep vehicle takes step k only on its controller's SET_ACTUATOR_CONTROL_TARGET stamped k
(time_usec = time_boot_ms * 1000). `pause_at(ms)` holds the first such setpoint stamped ms or
later, and every one after it, so the vehicle waits in that step with its clock stopped at a
known simulated time, however slow or loaded the machine is. Everything else passes both ways:
the vehicle's re-sent step and the controller's answers to it, heartbeats, parameters, commands.
A test waits for the pause (`wait_paused`), acts on the standing flight (a GCS command, a
SIGKILL), waits for the effect as a state, then `resume()` forwards the last setpoint held and
the flight goes on. Wall time never decides where in the flight the act lands: that is what a
test racing a lockstep flight (at ~10x real time) against wall-clock waits got wrong.

`gated_flight(vehicle_args, daemon_args, pause_at_ms)`: gcs_tools.sitl.daemon_and_vehicle with
the gate between them, the pause set before the vehicle starts (so nothing flies past it).

`wait_to_controller(kind, cond)`: a message the vehicle sends the controller through the gate
from the call on (e.g. an armed HEARTBEAT: the controller has been told, in order, before what
the test sends next). The bytes that pass are never changed; a flight through the gate is the
flight without it, later. Two threads (one a direction); stop() joins them and closes both
sockets. Loopback only.
"""

from __future__ import annotations

import socket
import threading
from collections import deque
from contextlib import contextmanager

from quadsto_sitl.mavwire.dialect import MsgId, mavlink
from quadsto_sitl.mavwire.parser import new_parser, parse_datagram
from quadsto_sitl.offboard_launch import launch_offboard
from vehicle.launch import Peer, launch_vehicle

_SETPOINT = mavlink.MAVLink_set_actuator_control_target_message.id
_STEP_FIRST = MsgId.ATTITUDE  # the vehicle's per-step datagram starts with it: never parsed
_POLL_S = 0.1                 # how often a blocked thread looks at stop()
_KEPT = 2000                  # vehicle -> controller messages kept for wait_to_controller


def setpoint_time_us(data: bytes) -> int | None:
    """time_usec of the first SET_ACTUATOR_CONTROL_TARGET frame of a MAVLink 2 datagram
    (signed or not; MAVLink 2's truncated trailing zeros restored), or None."""
    i, n = 0, len(data)
    while i + 12 <= n and data[i] == 0xFD:
        plen = data[i + 1]
        if data[i + 7] | (data[i + 8] << 8) | (data[i + 9] << 16) == _SETPOINT:
            return int.from_bytes(data[i + 10:i + 10 + min(plen, 8)], "little")
        i += 12 + plen + (13 if data[i + 2] & 1 else 0)  # + the signature when signed
    return None


class LockstepGate:
    """A relay on the offboard link that can hold the lockstep flight at a step (module doc)."""

    def __init__(self, controller_port: int, host: str = "127.0.0.1") -> None:
        self.controller = (host, int(controller_port))
        self._front = self._socket(host)   # faces the vehicle: its --offboard-target
        self._back = self._socket(host)    # faces the controller
        self._vehicle: tuple[str, int] | None = None
        self._cv = threading.Condition()
        self._hold_us: int | None = None   # hold setpoints stamped this or later
        self._held: bytes | None = None    # the last one held
        self.paused_ms: int | None = None  # the step the flight stands in, while paused
        self.held = 0                      # setpoints held, over every pause
        self._seen: deque = deque(maxlen=_KEPT)  # (n, message) sent to the controller
        self._n_seen = 0
        self._mav = new_parser(255, 190)
        self._stop = threading.Event()
        self._threads = [threading.Thread(target=f, name=f"lockstep-gate-{f.__name__}",
                                          daemon=True) for f in (self._up, self._down)]

    @staticmethod
    def _socket(host: str) -> socket.socket:
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 21)
        s.bind((host, 0))
        s.settimeout(_POLL_S)
        return s

    @property
    def port(self) -> int:
        """Where the vehicle sends its offboard link (--offboard-target)."""
        return self._front.getsockname()[1]

    # -- the test's side ------------------------------------------------------------------
    def pause_at(self, time_boot_ms: int) -> None:
        """Hold the flight in the first step stamped `time_boot_ms` or later (see module doc)."""
        with self._cv:
            self._hold_us = int(time_boot_ms) * 1000

    def wait_paused(self, timeout_s: float) -> int:
        """The time_boot_ms of the step the flight stands in, once it does; TimeoutError if it
        does not within timeout_s (a bound on a slow machine, not a decision)."""
        with self._cv:
            if not self._cv.wait_for(lambda: self.paused_ms is not None, timeout_s):
                raise TimeoutError(f"the lockstep flight did not reach "
                                   f"{self._hold_us // 1000 if self._hold_us else '?'} ms "
                                   f"within {timeout_s:g} s")
            return self.paused_ms

    def resume(self) -> None:
        """Let the flight go on: the last setpoint held goes to the vehicle, nothing is held."""
        with self._cv:
            held, self._held = self._held, None
            self._hold_us = self.paused_ms = None
            if held is not None and self._vehicle is not None:
                self._send(self._front, held, self._vehicle)

    def wait_to_controller(self, kind: str, cond=None, timeout_s: float = 10.0):
        """The first `kind` message the vehicle sends the controller from now on that meets
        `cond`, or None after timeout_s. (The per-step ATTITUDE + LOCAL_POSITION_NED datagram
        is not looked at: it is the lockstep's, every step.)"""
        found = []
        with self._cv:
            start = self._n_seen

            def match() -> bool:
                for n, m in self._seen:
                    if n > start and m.get_type() == kind and (cond is None or cond(m)):
                        found.append(m)
                        return True
                return False

            self._cv.wait_for(match, timeout_s)
        return found[0] if found else None

    # -- the relay ------------------------------------------------------------------------
    def _up(self) -> None:
        """Vehicle -> controller: everything, at once; the non-step messages kept."""
        recv, back, to = self._front.recvfrom, self._back, self.controller
        while not self._stop.is_set():
            try:
                data, addr = recv(65535)
            except (socket.timeout, OSError):
                continue
            self._vehicle = addr
            self._send(back, data, to)
            if len(data) > 9 and data[0] == 0xFD and \
                    data[7] | (data[8] << 8) | (data[9] << 16) != _STEP_FIRST:
                msgs = [m for m in parse_datagram(self._mav, data)[0]
                        if m.get_type() != "BAD_DATA"]
                with self._cv:
                    for m in msgs:
                        self._n_seen += 1
                        self._seen.append((self._n_seen, m))
                    self._cv.notify_all()

    def _down(self) -> None:
        """Controller -> vehicle: everything, except the setpoints a pause holds."""
        recv, front = self._back.recvfrom, self._front
        while not self._stop.is_set():
            try:
                data, _ = recv(65535)
            except (socket.timeout, OSError):
                continue
            if self._hold_us is not None:  # (re-checked under the lock)
                t_us = setpoint_time_us(data)
                with self._cv:
                    if t_us is not None and self._hold_us is not None and t_us >= self._hold_us:
                        self._held = data
                        self.held += 1
                        if self.paused_ms is None:
                            self.paused_ms = t_us // 1000
                            self._cv.notify_all()
                        continue
            if self._vehicle is not None:
                self._send(front, data, self._vehicle)

    @staticmethod
    def _send(sock: socket.socket, data: bytes, addr) -> None:
        try:
            sock.sendto(data, addr)
        except OSError:  # nobody there (yet): UDP, carry on
            pass

    # -- lifecycle ------------------------------------------------------------------------
    def start(self) -> LockstepGate:
        for t in self._threads:
            t.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        for t in self._threads:
            if t.is_alive():
                t.join(timeout=5.0)
        self._front.close()
        self._back.close()

    def __enter__(self) -> LockstepGate:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()



@contextmanager
def gated_flight(vehicle_args=(), daemon_args=(), pause_at_ms: int | None = None,
                 gcs: Peer | None = None):
    """Yield (daemon, vehicle, gate, gcs_peer): the daemon (--json) on a port it chose, a gate
    to it holding the flight at `pause_at_ms` (None: not yet), a vehicle sending its offboard
    link to the gate and its GCS link to `gcs` (default: a new Peer). Everything is stopped by
    PID / closed on the way out."""
    peer = Peer() if gcs is None else gcs
    try:
        with launch_offboard("--json", *daemon_args) as d, LockstepGate(d.port) as gate:
            if pause_at_ms is not None:
                gate.pause_at(pause_at_ms)
            with launch_vehicle(*vehicle_args, gcs_target=peer.port,
                                offboard_target=gate.port) as v:
                yield d, v, gate, peer
    finally:
        if gcs is None:
            peer.close()

"""Shared helper of the SITL tests: a real vehicle process and a real daemon on loopback."""

from __future__ import annotations

import time
from contextlib import contextmanager

from quadsto_sitl.offboard_launch import launch_offboard
from vehicle.launch import Peer, launch_vehicle

VEHICLE_1KHZ = ("--control-ms", "1", "--physics-hz", "4000")


@contextmanager
def sitl(vehicle_args=(), offboard_args=(), gcs=None):
    """Yield (daemon, vehicle, gcs_peer); the daemon starts first on a port it chose."""
    own_gcs = gcs is None
    peer = Peer() if own_gcs else gcs
    try:
        with launch_offboard("--json", *offboard_args) as d:
            with launch_vehicle(*vehicle_args, gcs_target=peer.port, offboard_target=d.port) as v:
                yield d, v, peer
    finally:
        if own_gcs:
            peer.close()


def fly(vehicle_args=(), offboard_args=(), timeout_s=180.0):
    """Run one flight to the daemon's exit; returns (summary, vehicle stats, daemon stderr)."""
    with sitl(vehicle_args, offboard_args) as (d, v, _):
        doc = d.wait_json(timeout_s)
        stats = v.stop()
        return doc, stats, d.stderr(), d.returncode


def wait_for(cond, timeout_s: float, what: str) -> None:
    end = time.monotonic() + timeout_s
    while not cond():
        if time.monotonic() > end:
            raise TimeoutError(what)
        time.sleep(0.02)


class Relay:
    """A UDP relay between vehicle and daemon that can cut the link (both directions).

    The vehicle sends to `port`; datagrams go on to the daemon from a second socket, and the
    daemon's replies come back the same way. `cut` set = everything is dropped (and counted).
    """

    def __init__(self, daemon_port: int) -> None:
        import socket
        import threading

        self.a = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.a.bind(("127.0.0.1", 0))
        self.b = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.b.bind(("127.0.0.1", 0))
        self.port = self.a.getsockname()[1]
        self.daemon = ("127.0.0.1", daemon_port)
        self.vehicle = None
        self.cut = threading.Event()
        self.dropped = 0
        self._stop = threading.Event()
        self._t = threading.Thread(target=self._run, daemon=True)
        self._t.start()

    def _run(self) -> None:
        import select

        while not self._stop.is_set():
            r, _, _ = select.select([self.a, self.b], [], [], 0.05)
            for s in r:
                try:
                    data, addr = s.recvfrom(65535)
                except OSError:
                    continue
                if self.cut.is_set():
                    self.dropped += 1
                    continue
                try:
                    if s is self.a:
                        self.vehicle = addr
                        self.b.sendto(data, self.daemon)
                    elif self.vehicle is not None:
                        self.a.sendto(data, self.vehicle)
                except OSError:
                    pass

    def close(self) -> None:
        self._stop.set()
        self._t.join(2)
        self.a.close()
        self.b.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

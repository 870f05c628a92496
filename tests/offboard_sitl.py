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

"""gcs_tools.disturb.DisturbClient under an event flood it never reads: bounded, drops counted.

Real Zenoh sessions on loopback (a free TCP port): a peer stands in for the vehicle and floods
`quadsto/<v>/events`; the client (client mode, as `quadsto-gcs disturb` opens it) keeps only
the newest `max_events`, counts every arrival, every drop and every payload that is not a JSON
object.
"""

from __future__ import annotations

import json
import time

import pytest

zenoh = pytest.importorskip("zenoh")

from gcs_tools.disturb import DisturbClient  # noqa: E402
from gcs_tools.sitl import free_tcp_port  # noqa: E402
from vehicle.zenoh_channel import keys, make_config  # noqa: E402

VEHICLE = "quadflood"


def _wait(cond, timeout_s: float) -> bool:
    end = time.monotonic() + timeout_s
    while not cond():
        if time.monotonic() > end:
            return False
        time.sleep(0.02)
    return True


def test_unread_event_flood_keeps_the_newest_and_counts_the_drops():
    ep = f"tcp/127.0.0.1:{free_tcp_port()}"
    key = keys(VEHICLE)["events"]
    with zenoh.open(make_config(mode="peer", listen=[ep])) as vehicle_side:
        cl = DisturbClient(VEHICLE, connect=ep, max_events=50).open()
        try:
            # The subscription reaches the peer asynchronously: probe until one arrives.
            for _ in range(200):
                vehicle_side.put(key, json.dumps({"event": "probe"}).encode())
                if cl.next_event(0.05) is not None:
                    break
            else:
                pytest.fail("the client never received an event")
            while cl.next_event(0.3) is not None:  # late probes
                pass
            r0, d0, b0 = cl.events_received, cl.events_dropped, cl.events_bad
            assert cl.events_pending == 0
            n, n_bad = 3000, 100
            for i in range(n):
                vehicle_side.put(key, json.dumps({"event": "applied", "seq": i}).encode(),
                                 congestion_control=zenoh.CongestionControl.BLOCK)
                if i % 30 == 0:  # hostile payloads in between
                    vehicle_side.put(key, b"{not json" if i % 60 else b"[1, 2, 3]",
                                     congestion_control=zenoh.CongestionControl.BLOCK)
            assert _wait(lambda: cl.events_received - r0 == n + n_bad, 30), \
                (cl.events_received - r0, n + n_bad)
            assert cl.events_pending == 50  # bounded, however long the tool does not read
            assert cl.events_dropped - d0 == n - 50  # every event pushed out is counted
            assert cl.events_bad - b0 == n_bad
            kept = [cl.next_event(0.0) for _ in range(50)]
            assert [e["seq"] for e in kept] == list(range(n - 50, n))  # the newest, in order
            assert cl.next_event(0.0) is None
        finally:
            cl.close()


def test_max_events_must_be_positive():
    with pytest.raises(ValueError, match="max_events"):
        DisturbClient(VEHICLE, connect="tcp/127.0.0.1:1", max_events=0)

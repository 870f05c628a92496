"""The vehicle link's receive on loopback: it returns right after a fast-path setpoint (the
lockstep step is dispatched before anything else is read), everything else is read up to the
datagram budget, and every datagram and message is counted either way."""

from __future__ import annotations

import io
import os
import socket
import time

os.environ.setdefault("MAVLINK20", "1")
from quadsto_sitl.mavwire.dialect import mavlink  # noqa: E402
from vehicle.counters import Counters  # noqa: E402
from vehicle.link import Link  # noqa: E402


def _receive_all(link: Link, want: int) -> list:
    """receive() until `want` messages came (bounded in calls and time)."""
    calls, got, end = [], 0, time.monotonic() + 5.0
    while got < want and time.monotonic() < end and len(calls) < 1000:
        msgs = link.receive()
        if msgs:
            calls.append([m.get_type() for m in msgs])
            got += len(msgs)
    return calls


def test_receive_returns_after_a_setpoint_and_counts_everything():
    counters = Counters(io.StringIO())
    link = Link("offboard", ("127.0.0.1", 0), ("127.0.0.1", 9), 1, 1, counters, rx_budget=8)
    peer = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    peer.bind(("127.0.0.1", 0))
    mav = mavlink.MAVLink(None, 255, 190)
    sp = [mavlink.MAVLink_set_actuator_control_target_message(k * 1000, 0, 1, 1, [0.0, 0.0, 0.0,
          0.5, 0.0, 0.0, 0.0, 0.0]).pack(mav) for k in range(2)]
    hb = mavlink.MAVLink_heartbeat_message(18, 8, 0, 0, 4, 3).pack(mav)
    other = mavlink.MAVLink_set_actuator_control_target_message(
        0, 0, 7, 1, [0.0] * 8).pack(mav)  # for system 7: counted, not acted on, not a return
    try:
        for frame in (hb, sp[0], sp[1], other, hb, hb):
            peer.sendto(frame, link.local_address)
        calls = _receive_all(link, 5)
        # in order, nothing lost; a call ends at its setpoint (all six queued at once, as
        # loopback delivers them: [hb, sp0], [sp1], [hb, hb])
        assert sum(calls, []) == ["HEARTBEAT", "SET_ACTUATOR_CONTROL_TARGET",
                                  "SET_ACTUATOR_CONTROL_TARGET", "HEARTBEAT", "HEARTBEAT"]
        for call in calls:
            assert "SET_ACTUATOR_CONTROL_TARGET" not in call[:-1]
        c = counters.counts
        assert c["offboard.rx_datagrams"] == 6 and c["offboard.rx_messages"] == 6
        assert c["other_target"] == 1 and "flood" not in c
        assert link.last_sender == peer.getsockname()
        for _ in range(20):  # a burst beyond the budget without setpoints: the flood note
            peer.sendto(hb, link.local_address)
        assert len(_receive_all(link, 20)) >= 3 and counters.counts["flood"] >= 1
    finally:
        peer.close()
        link.close()

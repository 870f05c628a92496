"""The fault-injection tools themselves: the fuzz generator and the lossy UDP proxy."""

import math
import os
import socket
import time

os.environ.setdefault("MAVLINK20", "1")
import pytest  # noqa: E402
from pymavlink.dialects.v20 import common as mav2  # noqa: E402

from gcs_tools.fuzz import KINDS, blast, datagrams  # noqa: E402
from gcs_tools.udp_proxy import UdpProxy  # noqa: E402


def _parse_all(data: bytes):
    m = mav2.MAVLink(None)
    m.robust_parsing = True
    out = []
    try:
        out = m.parse_buffer(data) or []
    except Exception:  # pymavlink raises on some corruptions even when robust
        pass
    return [x for x in out if not isinstance(x, mav2.MAVLink_bad_data)]


def test_generator_is_deterministic_and_covers_every_kind():
    a = list(datagrams(400, seed=7))
    b = list(datagrams(400, seed=7))
    c = list(datagrams(400, seed=8))
    assert a == b and a != c
    assert {k for k, _ in a} == set(KINDS)


def test_kinds_are_what_they_claim():
    by_kind: dict = {}
    for kind, d in datagrams(800, seed=3):
        by_kind.setdefault(kind, []).append(d)
    assert all(not _parse_all(d) for d in by_kind["bad_crc"])
    assert all(d[0] == 0xFE for d in by_kind["mavlink1"])
    hostile = [m for d in by_kind["hostile"] for m in _parse_all(d)]
    assert len(hostile) == len(by_kind["hostile"])  # well-formed
    setpoints = [m for m in hostile if m.get_type() == "SET_ACTUATOR_CONTROL_TARGET"]
    assert any(any(not math.isfinite(c) for c in m.controls) for m in setpoints)
    others = [m for d in by_kind["other_system"] for m in _parse_all(d)]
    assert others and all(m.target_system != 1 for m in others)


def _pair():
    a = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    a.bind(("127.0.0.1", 0))
    a.settimeout(2.0)
    return a


def test_proxy_forwards_both_ways_and_counts():
    peer, vehicle = _pair(), _pair()
    with UdpProxy(peer.getsockname()) as px:
        vehicle.sendto(b"telemetry", ("127.0.0.1", px.listen_port))
        data, back_addr = peer.recvfrom(100)
        assert data == b"telemetry"
        peer.sendto(b"setpoint", back_addr)
        assert vehicle.recvfrom(100)[0] == b"setpoint"
    assert px.stats.forwarded == 2 and px.stats.to_peer == 1 and px.stats.to_vehicle == 1
    peer.close()
    vehicle.close()


def test_proxy_total_loss_drops_everything_and_counts():
    peer, vehicle = _pair(), _pair()
    peer.settimeout(0.3)
    with UdpProxy(peer.getsockname(), loss=1.0) as px:
        for _ in range(20):
            vehicle.sendto(b"x", ("127.0.0.1", px.listen_port))
        with pytest.raises(socket.timeout):
            peer.recvfrom(10)
    assert px.stats.dropped_loss == 20 and px.stats.forwarded == 0
    peer.close()
    vehicle.close()


def test_proxy_delay_holds_packets_in_order():
    peer, vehicle = _pair(), _pair()
    with UdpProxy(peer.getsockname(), delay_s=0.05) as px:
        for i in range(5):
            vehicle.sendto(bytes([i]), ("127.0.0.1", px.listen_port))
        got = [peer.recvfrom(10)[0][0] for _ in range(5)]
    assert got == [0, 1, 2, 3, 4]
    peer.close()
    vehicle.close()


def test_proxy_rejects_bad_settings():
    with pytest.raises(ValueError, match="loss"):
        UdpProxy(("127.0.0.1", 9), loss=1.5)


def test_blast_is_bounded():
    sink = _pair()
    sent = blast(sink.getsockname(), 200, seed=1, max_seconds=5.0)
    assert sum(sent.values()) == 200
    sink.close()

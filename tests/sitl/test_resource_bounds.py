"""Resource bounds: a flood cannot grow any structure of the vehicle, the daemon or the Zenoh
channel without bound, and what is dropped is counted. Checked on structure sizes after the
flood (never on timing).

Audit (what a flood could grow, and what bounds it):

vehicle   socket receive buffers     kernel (SO_RCVBUF 1 MiB); drops counted in stats
                                     "kernel_drops" (/proc/net/udp), reads capped per poll
                                     (rx_budget, counted "flood")
          parser buffer              reset for every datagram (one datagram = whole frames)
          Counters names             fixed names + "ignored.<TYPE>" for dialect types only;
                                     unknown ids are "malformed" (they used to add one name each)
          signing stream timestamps  only frames with a valid signature add a stream
          signature_failures         cleared per datagram
          STATUSTEXT                 sent at once, no queue; signing rejections summed 1/s
          PARAM_REQUEST_LIST replies one full list per 0.5 s per link (param_list_throttled)
          stream schedule            fixed set of streamable ids
          real-time jitter record    preallocated, stops recording when full
          tlog                       written through (buffered file); only well-formed frames
daemon    pairing of samples         one pending ATTITUDE or LOCAL_POSITION_NED
          PARAM_VALUE / COMMAND_ACK  only the parameters and commands it asks for
          STATUSTEXT list            at most 200 (trimmed to the newest 100)
          signing stream timestamps  as the vehicle: forged frames leave no state
zenoh     pending documents          max_pending (16), excess rejected and counted "dropped"
          STATUSTEXT notices         max_notices (8), the rest summed in one line
          event outbox               max_outbox (4096), excess counted "events_dropped"
          puts                       token bucket before parsing, counted "rate_limited"
"""

from __future__ import annotations

import hashlib
import os
import socket
import time

import pytest

os.environ["MAVLINK20"] = "1"
from pymavlink.dialects.v20 import common as mavlink  # noqa: E402

from quadsto_sitl.mavwire.signing import signing_timestamp  # noqa: E402
from vehicle.launch import Peer, launch_vehicle  # noqa: E402

KEY = hashlib.sha256(b"resource bounds").digest()


def _unknown_id_frame(msgid: int, seq: int) -> bytes:
    """A MAVLink 2 frame with a message id outside the dialect (its CRC cannot be checked)."""
    import struct
    from pymavlink.generator.mavcrc import x25crc
    payload = bytes([seq & 0xFF, 1, 2])
    hdr = struct.pack("<BBBBBBBHB", 0xFD, len(payload), 0, 0, seq & 0xFF, 7, 1,
                      msgid & 0xFFFF, msgid >> 16)
    return hdr + payload + struct.pack("<H", x25crc(hdr[1:] + payload).crc)


@pytest.mark.sitl
def test_vehicle_counters_stay_bounded_and_kernel_drops_are_counted():
    n_unknown, n_burst = 20_000, 30_000
    with Peer() as gcs, Peer() as ctl, Peer() as flood:
        with launch_vehicle(gcs_target=gcs.port, offboard_target=ctl.port) as v:
            gcs_probes = 0
            for i in range(n_unknown):  # 20,000 distinct unknown message ids
                flood.send_raw(v.gcs_addr, _unknown_id_frame(0x010000 + i, i))
                if i % 500 == 499:  # these must be read, not dropped: let the vehicle catch up
                    # (an answer to a probe comes after every datagram sent before it)
                    flood.send_to(v.gcs_addr, mavlink.MAVLink_param_request_read_message(
                        1, 1, b"QS_CTRL_MS", -1))
                    gcs_probes += 1
                    assert flood.recv("PARAM_VALUE", 10.0) is not None
            hb = mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 4).pack(flood.mav)
            for _ in range(n_burst):  # as fast as possible: the socket buffer overflows
                flood.send_raw(v.offboard_addr, hb)
            # Datagrams are read in order: an answer to a probe comes after the whole flood (a
            # probe that meets a full buffer is dropped too: ask again, a bounded number of times).
            probes = 0
            for _ in range(20):
                flood.send_to(v.offboard_addr, mavlink.MAVLink_param_request_read_message(
                    1, 1, b"QS_CTRL_MS", -1))
                probes += 1
                if flood.recv("PARAM_VALUE", 2.0) is not None:
                    break
            else:
                pytest.fail("the vehicle never answered after the flood")
            stats = v.stop()
    c = stats["counters"]
    assert c["malformed"] >= 0.95 * n_unknown  # counted as malformed, not one name per id
    assert len(c) < 40 and not any(k.startswith("ignored.UNKNOWN") for k in c)
    drops = stats["kernel_drops"]
    assert drops["offboard"] is not None
    # Every datagram of the burst was either read by the vehicle or dropped by the kernel and
    # counted there (loopback loses nothing else).
    assert c["offboard.rx_datagrams"] + drops["offboard"] == n_burst + probes
    assert c["gcs.rx_datagrams"] + drops["gcs"] == n_unknown + gcs_probes


def _daemon(signed: bool):
    """The daemon's process shell on a free port, waiting for its parameters (for minutes:
    the flood below must all be read while it still listens)."""
    from quadsto_sitl.offboard.config import DaemonConfig
    from quadsto_sitl.offboard.shell import OffboardShell

    return OffboardShell(DaemonConfig(connect="udpin:127.0.0.1:0",
                                      signing_key=KEY if signed else None,
                                      param_timeout_s=600.0, heartbeat_timeout_s=600.0))


def _deliver(daemon, sender: socket.socket, frames) -> None:
    """Send frames in small batches, letting the daemon read each batch (bounded loops)."""
    addr = daemon.address
    for i, f in enumerate(frames):
        sender.sendto(f, addr)
        if i % 100 == 99:
            for _ in range(20):
                daemon.poll(0.0)
    for _ in range(200):
        daemon.poll(0.001)


@pytest.mark.parametrize("signed", [False, True], ids=["unsigned", "signed"])
def test_daemon_structures_stay_bounded_under_a_spoofed_flood(signed):
    d = _daemon(signed)
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    try:
        spoof = mavlink.MAVLink(None, 1, 1)  # claims to be the vehicle
        if signed:
            spoof.signing.secret_key = KEY
            spoof.signing.sign_outgoing = True
            spoof.signing.timestamp = signing_timestamp()
        n = 5000
        # The vehicle's heartbeat first: the daemon takes sysid 1 as its target.
        frames = [mavlink.MAVLink_heartbeat_message(2, 12, 0, 0, 4, 3).pack(spoof)]
        frames += [mavlink.MAVLink_param_value_message(f"X{i:06d}".encode(), 1.0, 9, n, i
                                                      ).pack(spoof) for i in range(n)]
        frames += [mavlink.MAVLink_command_ack_message(i, 0).pack(spoof) for i in range(n)]
        frames += [mavlink.MAVLink_statustext_message(6, f"t{i}".encode()).pack(spoof)
                   for i in range(1000)]
        _deliver(d, s, frames)
        sizes = d.store_sizes()
        assert d.sup.target == 1 and not d.sup.done  # read it all, still waiting for parameters
        # acks: one entry per command the daemon sends (ARM, DO_SET_MODE), whatever arrives;
        # the flood's 5000 ids include both
        assert sizes["params"] <= 5 and sizes["acks"] <= 2
        assert 100 <= sizes["statustext"] <= 200
        if signed:  # forged signatures from 5000 different identities leave no state behind
            forger = mavlink.MAVLink(None, 0, 0)
            forger.signing.secret_key = bytes(32)
            forger.signing.sign_outgoing = True
            forger.signing.timestamp = signing_timestamp() + 10**9
            forged = []
            for i in range(n):
                forger.srcSystem, forger.srcComponent = 2 + i % 250, i // 250
                forged.append(mavlink.MAVLink_heartbeat_message(2, 3, 0, 0, 0, 4).pack(forger))
            _deliver(d, s, forged)
            assert d.store_sizes()["signing_streams"] <= 1
            assert d.sup.summary()["bad_packets"] >= n  # every forgery read and refused
    finally:
        s.close()
        d.close()


def test_zenoh_channel_queues_stay_bounded_and_every_put_is_counted():
    import json

    import zenoh

    from gcs_tools.sitl import free_tcp_port
    from vehicle.zenoh_channel import DisturbanceChannel, make_config

    ep = f"tcp/127.0.0.1:{free_tcp_port()}"
    ch = DisturbanceChannel("quadbounds", endpoint=ep, max_pending=4, max_notices=3,
                            max_docs_per_s=1e6, burst_docs=10**6)
    ch.start()
    n = 400
    doc = json.dumps({"version": 1, "disturbances": [
        {"type": "step", "channel": "z", "amplitude": 0.1}]}).encode()
    try:
        with zenoh.open(make_config(mode="client", connect=[ep])) as tool:
            for i in range(n):
                payload = doc if i % 2 else b"{not json"
                tool.put(ch.keys["disturbance"], payload,
                         congestion_control=zenoh.CongestionControl.BLOCK)
            deadline = time.monotonic() + 20
            while ch.stats["received"] < n and time.monotonic() < deadline:
                time.sleep(0.05)
        st = dict(ch.stats)
        assert st["received"] == n
        assert len(ch._pending) <= 4 and len(ch._notices) <= 3 and len(ch._outbox) <= ch.max_outbox
        assert st["accepted"] == 4 and st["dropped"] == n // 2 - 4
        assert st["accepted"] + st["rejected"] == n  # every put answered: accepted or rejected
        events = ch.poll(0.0)
        assert len(events) <= 3 + 1 + 1  # kept notices + "N more rejected" + applied
        assert any("more documents rejected" in t for _, t in events)
    finally:
        ch.close()


@pytest.mark.sitl
def test_parameter_list_flood_is_not_amplified():
    """An unsigned-allowed PARAM_REQUEST_LIST costs a whole table of replies: a flood of them
    gets one list per 0.5 s per link, the rest counted."""
    n = 2000
    with Peer() as gcs, Peer() as ctl, Peer() as flood:
        with launch_vehicle(gcs_target=gcs.port, offboard_target=ctl.port) as v:
            req = mavlink.MAVLink_param_request_list_message(1, 1).pack(flood.mav)
            for _ in range(n):
                flood.send_raw(v.gcs_addr, req)
            flood.send_to(v.gcs_addr, mavlink.MAVLink_param_request_read_message(
                1, 1, b"QS_CTRL_MS", -1))
            got = flood.collect(3.0, "PARAM_VALUE")
            stats = v.stop()
    c = stats["counters"]
    lists = c["gcs.rx_datagrams"] - 1 - c.get("param_list_throttled", 0)
    table = got[0].param_count
    assert 1 <= lists <= 8  # a few 0.5 s windows at most, however slow the machine
    assert c["param_list_throttled"] + lists + 1 == c["gcs.rx_datagrams"]
    assert len(got) <= lists * table + 1 and any(m.param_id == "QS_CTRL_MS" for m in got)

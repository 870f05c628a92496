"""The wire layer (quadsto_sitl.mavwire): one copy each of framing, signing setup, the
per-datagram parse, the tlog timestamp rule, STATUSTEXT reassembly and address parsing."""

from __future__ import annotations

import pytest

from quadsto_sitl.mavwire.address import AddressError, parse_address, parse_endpoint
from quadsto_sitl.mavwire.dialect import MsgId, mavlink
from quadsto_sitl.mavwire.parser import new_parser, parse_datagram
from quadsto_sitl.mavwire.signing import (SIGNING_EPOCH_S, SigningKeyError, setup_signing,
                                          signing_timestamp)
from quadsto_sitl.mavwire.statustext import StatusTextAssembler
from quadsto_sitl.mavwire.tlog import TlogStats, TlogWriter, iter_tlog, tlog_time_us
from quadsto_sitl.params import ConfigError

KEY = bytes(range(32))


def _hb(mav):
    return mav.heartbeat_encode(mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_GENERIC, 0, 0,
                                mavlink.MAV_STATE_ACTIVE).pack(mav)


def test_one_datagram_never_joins_the_next():
    tx, rx = new_parser(1, 1), new_parser(255, 190)
    frame = _hb(tx)
    msgs, left = parse_datagram(rx, frame[:-3])          # truncated frame: left over, no message
    assert msgs == [] and left > 0
    msgs, left = parse_datagram(rx, frame)               # the next datagram parses on its own
    assert [m.get_msgId() for m in msgs] == [MsgId.HEARTBEAT] and left == 0


def test_signing_setup_policy_and_epoch():
    assert signing_timestamp(SIGNING_EPOCH_S + 1.5) == 150_000
    assert signing_timestamp(0.0) == 0  # a clock before 2015 gives 0, not a negative stamp
    with pytest.raises(SigningKeyError):
        setup_signing(new_parser(1, 1), b"short")
    vehicle = new_parser(1, 1, KEY, unsigned_ok={MsgId.HEARTBEAT})
    strict = new_parser(245, 191, KEY)
    unsigned = new_parser(2, 1)
    hb = _hb(unsigned)
    assert parse_datagram(vehicle, hb)[0][0].get_type() == "HEARTBEAT"   # allowed unsigned
    assert parse_datagram(strict, hb)[0][0].get_type() == "BAD_DATA"     # nothing unsigned
    signed = _hb(new_parser(1, 1, KEY))
    assert signed[2] & 1 and parse_datagram(strict, signed)[0][0].get_type() == "HEARTBEAT"


def test_forged_signature_leaves_no_stream_timestamp():
    rx = new_parser(245, 191, KEY)
    forger = new_parser(1, 1, bytes(32))
    forger.signing.timestamp += 10**9  # from the future: would lock the real sender out
    msgs, _ = parse_datagram(rx, _hb(forger))
    assert msgs[0].get_type() == "BAD_DATA" and list(rx.signature_failures) == ["bad_signature"]
    assert rx.signing.stream_timestamps == {}
    real = new_parser(1, 1, KEY)
    assert parse_datagram(rx, _hb(real))[0][0].get_type() == "HEARTBEAT"


def test_tlog_time_is_rounded_to_the_microsecond(tmp_path):
    assert tlog_time_us(1.000001) == 1_000_001  # int(1.000001 * 1e6) would be 1_000_000
    path = tmp_path / "x.tlog"
    mav = new_parser(1, 1)
    t = 1_700_000_000.123457
    with TlogWriter(path) as w:
        w.write_frame(_hb(mav), t)
        w.write_frame(_hb(mav), t + 1e-6)
    got = [ts for ts, _ in iter_tlog(path)]
    assert [round(x * 1e6) for x in got] == [1_700_000_000_123_457, 1_700_000_000_123_458]
    with pytest.raises(ValueError):
        w.write_frame(_hb(mav))  # closed


def _st(text: str, chunk_id: int = 0, seq: int = 0):
    return mavlink.MAVLink_statustext_message(6, text.encode(), chunk_id, seq)


def test_statustext_chunks_joined_copies_dropped_pending_kept():
    a = StatusTextAssembler()
    long1, long2 = "a" * 50, "b" * 50
    assert a.feed(_st("plain")) == "plain"
    assert a.feed(_st(long2, 7, 1)) is None      # out of order: joined by chunk_seq
    assert a.feed(_st(long1, 7, 0)) is None
    assert a.feed(_st("end", 7, 2)) == long1 + long2 + "end"
    assert a.feed(_st(long1, 7, 0)) is None      # the other link's copy
    assert a.feed(_st("end", 7, 2)) is None
    assert a.feed(_st(long1, 9, 0)) is None
    assert a.pending() == [long1]                # never completed


def test_addresses():
    assert parse_address("14550") == ("127.0.0.1", 14550)
    assert parse_address(":7") == ("127.0.0.1", 7) and parse_address("h:1") == ("h", 1)
    assert parse_endpoint("udpin:0.0.0.0:14540") == ("udpin", "0.0.0.0", 14540)
    assert parse_endpoint("udp:0.0.0.0:14540") == ("udpin", "0.0.0.0", 14540)  # pymavlink's udpin
    for bad in ("h:99999", "h:x", "h:-1"):
        with pytest.raises(AddressError):
            parse_address(bad)
    for bad in ("tcp:h:1", "udpin:h", "udpin:h:x", "udpout:h:70000"):
        with pytest.raises(ConfigError):  # AddressError is a ConfigError: one-line CLI errors
            parse_endpoint(bad)


def test_tlog_reader_resynchronises_after_a_corrupted_length_byte(tmp_path):
    """A length byte flipped so the frame seems to run past the end of the file is not a cut
    tail when checked records follow: they are all read, the bad record's bytes counted as
    skipped (the case Hypothesis found: a flip at byte 857 lost every later record)."""
    mav = mavlink.MAVLink(None, 1, 1)
    frames = [mavlink.MAVLink_heartbeat_message(2, 12, 0, i, 4, 3).pack(mav) for i in range(3)]
    path = tmp_path / "f.tlog"
    with TlogWriter(path) as w:
        for k, f in enumerate(frames):
            w.write_frame(f, 1.7e9 + k)
    raw = bytearray(path.read_bytes())
    raw[8 + 1] = 255  # the first frame's payload length: now 267+ bytes, past the end
    path.write_bytes(bytes(raw))
    st = TlogStats()
    got = [m.get_msgbuf() for _, m in iter_tlog(path, st)]
    assert got == frames[1:]
    assert st.skipped_bytes == 8 + len(frames[0]) and st.truncated_tail_bytes == 0
    raw = raw[:-5]  # and a real cut tail is still reported as one
    path.write_bytes(bytes(raw))
    st = TlogStats()
    assert [m.get_msgbuf() for _, m in iter_tlog(path, st)] == frames[1:2]
    assert st.truncated_tail_bytes == 8 + len(frames[2]) - 5


def tlog_record(frame: bytes, k: int) -> bytes:
    """One tlog record: big-endian Unix time in microseconds, then the frame."""
    return int((1.7e9 + k) * 1e6).to_bytes(8, "big") + frame


def test_tlog_reader_reads_the_same_whatever_its_chunk(tmp_path):
    """The reader streams (quadsto_sitl.mavwire.tlog: one chunk and the record straddling it):
    records cut by a chunk boundary, junk, zeros, an unknown id and a cut tail read the same
    with a chunk of 305 bytes (the smallest: one whole record and the next one's head) as
    with the default 1 MiB: the same frames, the same counters."""
    import random
    mav = mavlink.MAVLink(None, 1, 1)
    rng = random.Random(20)
    path = tmp_path / "mixed.tlog"
    raw = bytearray()
    for k in range(400):
        raw += tlog_record(mavlink.MAVLink_statustext_message(6, b"x" * (k % 50)).pack(mav), k)
        if k % 37 == 0:  # junk, zeros and a frame of an id no dialect knows
            raw += bytes(rng.randrange(256) for _ in range(rng.randrange(1, 400)))
            raw += bytes(rng.randrange(1, 3000))
            raw += tlog_record(bytes([0xFD, 1, 0, 0, 0, 1, 1, 0x10, 0x27, 0x00, 7, 1, 2]), k)
    for _ in range(30):
        raw[rng.randrange(len(raw))] ^= 0x5A
    path.write_bytes(bytes(raw[:-7]))
    runs = []
    for chunk in (305, 1000, 4096, 1 << 20):
        st = TlogStats()
        got = [(t, m.get_msgbuf()) for t, m in iter_tlog(path, st, chunk_bytes=chunk)]
        runs.append((got, vars(st)))
    assert all(r == runs[-1] for r in runs)
    got, st = runs[-1]
    assert len(got) > 350 and st["skipped_bytes"] > 0 and st["unknown"] > 0
    assert st["truncated_tail_bytes"] > 0

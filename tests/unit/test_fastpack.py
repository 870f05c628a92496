"""The per-step fast codec (quadsto_sitl.mavwire.fastpack) against pymavlink, byte for byte."""

from __future__ import annotations

import math
import os
import struct

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import common as mavlink  # noqa: E402

from quadsto_sitl.mavwire.fastpack import (ATTITUDE, LOCAL_POSITION_NED,  # noqa: E402
                                           SET_ACTUATOR_CONTROL_TARGET, FramePacker, crc16,
                                           decode_setpoint, setpoint_message)

f32 = st.floats(width=32, allow_nan=True, allow_infinity=True)
u32 = st.integers(0, 2**32 - 1)
u8 = st.integers(0, 255)
# zeros are the interesting case: MAVLink 2 strips trailing zero bytes of the payload
f32z = st.one_of(st.just(0.0), st.just(-0.0), f32)


def _pair(sysid: int, compid: int, seq: int):
    mav = mavlink.MAVLink(None, sysid, compid)
    mav.seq = seq
    return mav


def test_crc_is_mavlinks():
    assert crc16(b"123456789") == mavlink.x25crc(b"123456789").crc == 0x6F91


@settings(max_examples=300, deadline=None)
@given(u8, u8, u8, u32, st.lists(f32z, min_size=6, max_size=6))
def test_attitude_and_local_position_bytes_equal_pymavlink(sysid, compid, seq, t_ms, v):
    mav = _pair(sysid, compid, seq)
    for cls in (ATTITUDE, LOCAL_POSITION_NED):
        fast = FramePacker(cls, mav).pack(t_ms, *v)
        assert fast == cls(t_ms, *v).pack(mav)


@settings(max_examples=300, deadline=None)
@given(u8, u8, u8, st.integers(0, 2**64 - 1), st.lists(f32z, min_size=8, max_size=8), u8, u8, u8)
def test_setpoint_bytes_equal_pymavlink_and_decode_back(sysid, compid, seq, t_us, c, group, ts, tc):
    mav = _pair(sysid, compid, seq)
    fast = FramePacker(SET_ACTUATOR_CONTROL_TARGET, mav).pack(t_us, *c, group, ts, tc)
    ref = SET_ACTUATOR_CONTROL_TARGET(t_us, group, ts, tc, c).pack(mav)
    assert fast == ref
    got = decode_setpoint(fast)
    msg = mavlink.MAVLink(None, 1, 1).parse_buffer(ref)[0]
    assert got[:4] == (sysid, compid, seq, msg.time_usec)
    assert got[5:] == (msg.group_mlx, msg.target_system, msg.target_component)
    for a, b in zip(got[4], msg.controls):
        assert a == b or (math.isnan(a) and math.isnan(b))


def test_all_zero_payload_keeps_one_byte():
    mav = _pair(1, 1, 0)
    fast = FramePacker(ATTITUDE, mav).pack(0, 0, 0, 0, 0, 0, 0)
    assert fast == ATTITUDE(0, 0, 0, 0, 0, 0, 0).pack(mav) and fast[1] == 1


def test_signed_sender_is_left_to_pymavlink():
    mav = _pair(1, 1, 0)
    mav.signing.secret_key = b"k" * 32
    mav.signing.sign_outgoing = True
    assert FramePacker(ATTITUDE, mav).pack(1, 0, 0, 0, 0, 0, 0) is None


def test_the_sequence_is_the_senders():
    mav = _pair(3, 1, 7)
    p = FramePacker(ATTITUDE, mav)
    assert p.pack(1, 0, 0, 0, 0, 0, 0)[4] == 7
    mav.seq = 8
    assert p.pack(1, 0, 0, 0, 0, 0, 0)[4] == 8


def _setpoint(**kw):
    mav = _pair(kw.pop("sysid", 245), 191, 0)
    return SET_ACTUATOR_CONTROL_TARGET(1000, 0, 1, 1, [0.1, -0.2, 0.0, 0.5, 0, 0, 0, 0]).pack(mav)


def test_decode_refuses_what_it_cannot_vouch_for():
    good = _setpoint()
    assert decode_setpoint(good) is not None
    bad_crc = good[:-1] + bytes([good[-1] ^ 1])
    flipped = bytearray(good)
    flipped[12] ^= 0x40                                  # payload changed, CRC kept
    other = ATTITUDE(1, 0.1, 0, 0, 0, 0, 0).pack(_pair(1, 1, 0))
    signed_mav = _pair(245, 191, 0)
    signed_mav.signing.secret_key = b"k" * 32
    signed_mav.signing.sign_outgoing = True
    signed = SET_ACTUATOR_CONTROL_TARGET(1000, 0, 1, 1, [0.1] * 8).pack(signed_mav)
    v1 = SET_ACTUATOR_CONTROL_TARGET(1000, 0, 1, 1, [0.1] * 8).pack(_pair(1, 1, 0),
                                                                   force_mavlink1=True)
    for data in (b"", good[:-1], good + good, good + b"\0", bad_crc, bytes(flipped), other,
                 signed, v1, b"\xfd" + b"\0" * 20):
        assert decode_setpoint(data) is None, data


def test_decode_restores_truncated_zeros():
    mav = _pair(1, 1, 0)
    frame = SET_ACTUATOR_CONTROL_TARGET(5, 0, 0, 0, [0.0] * 8).pack(mav)
    assert frame[1] < SET_ACTUATOR_CONTROL_TARGET.unpacker.size  # really truncated
    assert decode_setpoint(frame) == (1, 1, 0, 5, [0.0] * 8, 0, 0, 0)


def test_field_order_is_the_wire_order():
    # pymavlink's unpacker orders fields by size: time_usec, controls[8], group, ts, tc
    assert SET_ACTUATOR_CONTROL_TARGET.unpacker.format in ("<Q8fBBB", b"<Q8fBBB")
    assert ATTITUDE.unpacker.format in ("<Iffffff", b"<Iffffff")
    assert LOCAL_POSITION_NED.unpacker.format in ("<Iffffff", b"<Iffffff")
    with pytest.raises(struct.error):
        FramePacker(ATTITUDE, _pair(1, 1, 0)).pack(1, 2.0)  # too few fields: an error, not junk


@settings(max_examples=200, deadline=None)
@given(u8, u8, u8, st.integers(0, 2**64 - 1), st.lists(f32z, min_size=8, max_size=8), u8, u8, u8)
def test_setpoint_message_is_what_parse_buffer_makes(sysid, compid, seq, t_us, c, group, ts, tc):
    frame = SET_ACTUATOR_CONTROL_TARGET(t_us, group, ts, tc, c).pack(_pair(sysid, compid, seq))
    ref = mavlink.MAVLink(None, 1, 1).parse_buffer(frame)[0]
    m = setpoint_message(frame)
    assert m.get_type() == ref.get_type() and m.get_msgId() == ref.get_msgId()
    assert m.get_msgbuf() == ref.get_msgbuf() and m.get_payload() == ref.get_payload()
    assert m.get_crc() == ref.get_crc() and m.get_signed() == ref.get_signed() is False
    h, rh = m.get_header(), ref.get_header()
    assert (h.msgId, h.incompat_flags, h.compat_flags, h.mlen, h.seq, h.srcSystem,
            h.srcComponent) == (rh.msgId, rh.incompat_flags, rh.compat_flags, rh.mlen, rh.seq,
                                rh.srcSystem, rh.srcComponent)
    assert (m.get_srcSystem(), m.get_srcComponent(), m.get_seq()) == (sysid, compid, seq)
    assert (m.time_usec, m.group_mlx, m.target_system, m.target_component) == (
        ref.time_usec, ref.group_mlx, ref.target_system, ref.target_component)
    assert np.array(m.controls).tobytes() == np.array(ref.controls).tobytes()
    assert vars(m).keys() == vars(ref).keys()  # no attribute missing or extra
    for k in ("_type", "_fieldnames", "_link_id", "_instances", "_instance_field",
              "_instance_offset"):
        assert getattr(m, k) == getattr(ref, k), k
    assert setpoint_message(frame[:-1]) is None

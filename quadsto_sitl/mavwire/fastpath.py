"""Fast path for the two telemetry messages the daemon reads every control step.

A datagram holding only unsigned MAVLink 2 ATTITUDE / LOCAL_POSITION_NED frames with good CRCs
is decoded here with one struct call per frame and MAVLink's CRC from fastcrc (~3x cheaper than
pymavlink's parse_buffer, which stays the path for everything else: any other message, signed
frames, bad CRCs, garbage).
The values are exactly pymavlink's: the same little-endian float32 fields widened to float,
trailing-zero truncation of MAVLink 2 payloads undone the same way.
"""

from __future__ import annotations

import struct

from .dialect import MsgId, mavlink
from .fastpack import crc16

ID_ATTITUDE = MsgId.ATTITUDE
ID_LPOS = MsgId.LOCAL_POSITION_NED
_BODY = struct.Struct("<Iffffff")  # both messages: time_boot_ms + six float32
_CRC_EXTRA = {ID_ATTITUDE: bytes([mavlink.MAVLink_attitude_message.crc_extra]),
              ID_LPOS: bytes([mavlink.MAVLink_local_position_ned_message.crc_extra])}
_PAD = b"\0" * _BODY.size


_FULL = 12 + _BODY.size  # a frame whose payload kept all its bytes (no trailing zeros)
_HEAD = struct.Struct("<BBBBBBBHB")  # magic len incompat compat seq sys comp msgid(24 bit)


def decode_telemetry(data: bytes) -> list[tuple[int, int, int, int, tuple]] | None:
    """[(msgid, sysid, compid, time_boot_ms, six values), ...], or None: use parse_buffer."""
    if len(data) == 2 * _FULL:  # the vehicle's step datagram, both payloads whole: no slicing
        pair = _decode_two_full(data)
        if pair is not None:
            return pair
    out = []
    i = 0
    n = len(data)
    while i < n:
        if n - i < 12 or data[i] != 0xFD or data[i + 2] != 0:  # not v2, or signed/flags
            return None
        plen = data[i + 1]
        end = i + 10 + plen
        if plen > _BODY.size or end + 2 > n:
            return None
        mid = data[i + 7] | (data[i + 8] << 8) | (data[i + 9] << 16)
        extra = _CRC_EXTRA.get(mid)
        if extra is None:
            return None
        if crc16(data[i + 1:end] + extra) != data[end] | (data[end + 1] << 8):
            return None
        v = _BODY.unpack((data[i + 10:end] + _PAD)[:_BODY.size])
        out.append((mid, data[i + 5], data[i + 6], v[0], v[1:]))
        i = end + 2
    return out or None


def _decode_two_full(data: bytes) -> list | None:
    """decode_telemetry of two frames with whole payloads (what the loop below gives for
    them), or None to let the loop decide."""
    out = []
    for i in (0, _FULL):
        stx, plen, incompat, _compat, _seq, sysid, compid, mid_lo, mid_hi = _HEAD.unpack_from(
            data, i)
        mid = mid_lo | (mid_hi << 16)
        extra = _CRC_EXTRA.get(mid)
        if stx != 0xFD or plen != _BODY.size or incompat != 0 or extra is None:
            return None
        end = i + 10 + plen
        if crc16(data[i + 1:end] + extra) != data[end] | (data[end + 1] << 8):
            return None
        v = _BODY.unpack_from(data, i + 10)
        out.append((mid, sysid, compid, v[0], v[1:]))
    return out

"""Per-step MAVLink 2 frames without pymavlink's per-message objects.

The lockstep loop sends ATTITUDE + LOCAL_POSITION_NED (vehicle) and
SET_ACTUATOR_CONTROL_TARGET (daemon) every control step, and reads the other side's. Through
pymavlink each frame is a message object, a header object and a few bytearrays; here it is one
``struct.pack`` of the payload, the pre-packed header bytes of the sender, the CRC from the
same ``fastcrc`` MCRF4XX pymavlink uses (its own ``x25crc`` if fastcrc is missing), and the
same trailing-zero truncation of MAVLink 2 payloads. The bytes are pymavlink's, byte for byte
(``tests/unit/test_fastpack.py``), and the sender's sequence number is the one of its pymavlink
``MAVLink`` object, so the two paths interleave on one link.

Signed links are not handled here: ``FramePacker.pack`` returns None when the sender signs
(``mav.signing.sign_outgoing``) and the caller packs with pymavlink, which signs.
``decode_setpoint`` likewise returns None for anything that is not one unsigned, CRC-correct
SET_ACTUATOR_CONTROL_TARGET frame, and the caller parses with pymavlink.
"""

from __future__ import annotations

from .dialect import mavlink

try:  # what pymavlink itself uses when it can
    from fastcrc.crc16 import mcrf4xx as _mcrf4xx
except ImportError:  # pragma: no cover - pymavlink depends on fastcrc
    _mcrf4xx = None

__all__ = ["FramePacker", "crc16", "decode_setpoint", "setpoint_message", "ATTITUDE",
           "LOCAL_POSITION_NED", "SET_ACTUATOR_CONTROL_TARGET"]

ATTITUDE = mavlink.MAVLink_attitude_message
LOCAL_POSITION_NED = mavlink.MAVLink_local_position_ned_message
SET_ACTUATOR_CONTROL_TARGET = mavlink.MAVLink_set_actuator_control_target_message
_STX = 0xFD


def crc16(data: bytes) -> int:
    """MAVLink's CRC-16/MCRF4XX of `data` (initial 0xFFFF)."""
    if _mcrf4xx is not None:
        return _mcrf4xx(data, 0xFFFF)
    return mavlink.x25crc(data).crc


class FramePacker:
    """Frames of one message type from one pymavlink sender (its sysid, compid and sequence).

    ``pack(*fields)`` takes the fields in the wire order of the message (pymavlink's
    ``unpacker``: largest types first, arrays flattened) and returns the frame, or None when
    the sender signs.
    """

    def __init__(self, msg_class, mav) -> None:
        self.mav = mav
        self.body = msg_class.unpacker
        msgid = msg_class.id
        self._tail = bytes((mav.srcSystem, mav.srcComponent, msgid & 0xFF, (msgid >> 8) & 0xFF,
                            msgid >> 16))
        self._extra = bytes((msg_class.crc_extra,))

    def pack(self, *fields) -> bytes | None:
        mav = self.mav
        if mav.signing.sign_outgoing:
            return None
        payload = self.body.pack(*fields).rstrip(b"\0") or b"\0"  # MAVLink 2: >= 1 byte
        frame = bytes((_STX, len(payload), 0, 0, mav.seq)) + self._tail + payload
        crc = crc16(frame[1:] + self._extra)
        return frame + bytes((crc & 0xFF, crc >> 8))


_SP_BODY = SET_ACTUATOR_CONTROL_TARGET.unpacker  # <Q8fBBB
_SP_SIZE = _SP_BODY.size
_SP_ID = SET_ACTUATOR_CONTROL_TARGET.id
_SP_EXTRA = bytes((SET_ACTUATOR_CONTROL_TARGET.crc_extra,))
_SP_PAD = b"\0" * _SP_SIZE


def decode_setpoint(data: bytes) -> tuple | None:
    """(sysid, compid, seq, time_usec, controls[8], group_mlx, target_system,
    target_component) of a datagram that is exactly one unsigned MAVLink 2
    SET_ACTUATOR_CONTROL_TARGET frame with a good CRC; None for anything else (parse it
    with pymavlink). Values are pymavlink's: float32 widened, truncated zeros restored."""
    n = len(data)
    if n < 13 or data[0] != _STX or data[2] != 0 or data[3] != 0:  # v2, unsigned, no flags
        return None
    plen = data[1]
    if n != plen + 12 or plen > _SP_SIZE or plen == 0:
        return None
    if data[7] | (data[8] << 8) | (data[9] << 16) != _SP_ID:
        return None
    if crc16(data[1:10 + plen] + _SP_EXTRA) != data[10 + plen] | (data[11 + plen] << 8):
        return None
    # whole payload (the daemon's: target_component 1 ends it): no slice and padding
    v = _SP_BODY.unpack_from(data, 10) if plen == _SP_SIZE else \
        _SP_BODY.unpack((data[10:10 + plen] + _SP_PAD)[:_SP_SIZE])
    return (data[5], data[6], data[4], v[0], list(v[1:9]), v[9], v[10], v[11])


def setpoint_message(data: bytes):
    """The pymavlink message object parse_buffer makes of `data` when decode_setpoint accepts
    it (same fields, header, buffer, CRC and payload slice), else None. For callers that
    dispatch message objects: it skips parse_buffer's per-byte state machine, not the object."""
    d = decode_setpoint(data)
    if d is None:
        return None
    sysid, compid, seq, time_usec, controls, group, ts, tc = d
    plen = data[1]
    buf = bytearray(data)
    # The attributes the class's __init__ sets (a copy of one instance's), then the values:
    # an object built every control step without __init__'s throw-away header and buffer.
    m = _new(SET_ACTUATOR_CONTROL_TARGET)
    attrs = m.__dict__
    attrs.update(_SP_ATTRS)
    attrs.update(time_usec=time_usec, group_mlx=group, target_system=ts, target_component=tc,
                 controls=controls, _signed=False, _msgbuf=buf,
                 _payload=buf[6:-2],  # pymavlink's slice, as MAVLink.decode takes it
                 _crc=data[10 + plen] | (data[11 + plen] << 8),
                 _header=mavlink.MAVLink_header(_SP_ID, 0, 0, plen, seq, sysid, compid))
    return m


_new = object.__new__
_SP_ATTRS = dict(vars(SET_ACTUATOR_CONTROL_TARGET(0, 0, 0, 0, [0.0] * 8)))

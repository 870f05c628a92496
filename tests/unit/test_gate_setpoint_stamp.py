"""gcs_tools.lockstep_gate.setpoint_time_us: which frame of a datagram holds the lockstep step.

The gate holds the controller's SET_ACTUATOR_CONTROL_TARGET stamped at or after a time; it
reads the stamp from the wire bytes, signed or not, with MAVLink 2's trailing zeros cut, in a
datagram of one frame or several, and must never take another message for one.
(The relay with real processes: tests/sitl/test_lockstep_gate.py.)
"""

from __future__ import annotations

from quadsto_sitl.mavwire.dialect import mavlink
from quadsto_sitl.mavwire.parser import new_parser
from vehicle.launch import setpoint_message

from gcs_tools.lockstep_gate import setpoint_time_us

KEY = bytes(range(32))


def _packed(msg, key: bytes | None = None) -> bytes:
    return msg.pack(new_parser(245, 191, key))


def test_the_stamp_of_a_setpoint_signed_or_not():
    for key in (None, KEY):
        for t_us in (0, 1000, 4_000_000, 2**40 + 7):
            assert setpoint_time_us(_packed(setpoint_message(t_us, (0, 0, 0, 0.5)), key)) == t_us


def test_truncated_trailing_zeros_are_zeros():
    # target_component 0 and zero controls: MAVLink 2 cuts the payload down to the stamp's bytes
    msg = mavlink.MAVLink_set_actuator_control_target_message(5000, 0, 0, 0, [0.0] * 8)
    frame = _packed(msg)
    assert frame[1] < 8 + 32 + 3  # really truncated
    assert setpoint_time_us(frame) == 5000


def test_other_messages_and_garbage_are_not_setpoints():
    hb = _packed(mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3))
    att = _packed(mavlink.MAVLink_attitude_message(2000, 0.1, 0.2, 0.3, 0, 0, 0))
    for data in (hb, att, b"", b"\xfd", bytes(40), b"\xfe" + bytes(30), hb[:5]):
        assert setpoint_time_us(data) is None


def test_a_setpoint_after_other_frames_in_one_datagram():
    sp = setpoint_message(7000, (0.1, 0.2, 0.3, 0.4))
    for key in (None, KEY):
        hb = _packed(mavlink.MAVLink_heartbeat_message(18, 8, 0, 0, 4, 3), key)
        assert setpoint_time_us(hb + hb + _packed(sp, key)) == 7000

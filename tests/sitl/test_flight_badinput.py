"""Bad input to the flight modes over real MAVLink: each gets its documented answer and nothing
is half-applied (mode, arming and goals unchanged); ignored setpoints and a waiting lockstep
vehicle are announced by STATUSTEXT about once a second, not only counted."""

from __future__ import annotations

import math
import time

import pytest

from vehicle.launch import Peer, launch_vehicle
from vehicle.telemetry import mavlink

pytestmark = [pytest.mark.sitl]
HOLD = (4 << 16) | (3 << 24)
POS_ONLY = 0b110111111000  # position used; velocity, acceleration, yaw rate ignored


def _cmd(gcs, v, command, *params, frame=None):
    p = list(params) + [0.0] * (7 - len(params))
    if frame is None:
        msg = mavlink.MAVLink_command_long_message(1, 1, command, 0, *p)
    else:
        msg = mavlink.MAVLink_command_int_message(1, 1, frame, command, 0, 0, *p[0:4],
                                                  int(p[4]), int(p[5]), p[6])
    gcs.send_to(v.gcs_addr, msg)
    ack = gcs.recv("COMMAND_ACK", 3.0, cond=lambda m: m.command == command)
    assert ack is not None, command
    return ack.result


def _texts(msgs) -> list[str]:
    """STATUSTEXT texts, chunks (same id) joined, in arrival order."""
    out, parts = [], {}
    for m in msgs:
        if m.id == 0:
            out.append(m.text)
        else:
            parts.setdefault(m.id, []).append(m.text)
            if len(m.text) < 50:  # the last chunk
                out.append("".join(parts.pop(m.id)))
    return out


def _heartbeat(gcs):
    gcs.drain()
    return gcs.recv("HEARTBEAT", 3.0)


def _local(x, y, z, mask=POS_ONLY):
    return mavlink.MAVLink_set_position_target_local_ned_message(
        0, 1, 1, mavlink.MAV_FRAME_LOCAL_NED, mask, x, y, z, 0, 0, 0, 0, 0, 0, 0.0, 0.0)


def test_commands_in_the_wrong_state_change_nothing():
    with Peer() as gcs, launch_vehicle(gcs_target=gcs.port, clock="realtime") as v:
        assert gcs.recv("HEARTBEAT", 10) is not None
        R = mavlink
        assert _cmd(gcs, v, R.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, math.nan, math.nan, math.nan,
                    math.nan) == R.MAV_RESULT_DENIED  # disarmed
        assert _cmd(gcs, v, R.MAV_CMD_NAV_RETURN_TO_LAUNCH) == R.MAV_RESULT_TEMPORARILY_REJECTED
        assert _cmd(gcs, v, R.MAV_CMD_DO_REPOSITION, -1, 1, 0, math.nan, 47.4, 8.5,
                    490) == R.MAV_RESULT_TEMPORARILY_REJECTED  # not flying
        assert _cmd(gcs, v, R.MAV_CMD_MISSION_START) == R.MAV_RESULT_TEMPORARILY_REJECTED
        assert _cmd(gcs, v, R.MAV_CMD_DO_SET_MODE, 1, 6, 0) == \
            R.MAV_RESULT_TEMPORARILY_REJECTED  # OFFBOARD without a setpoint stream
        assert _cmd(gcs, v, R.MAV_CMD_DO_SET_MODE, 0, 4, 5) == R.MAV_RESULT_DENIED  # no flag
        assert _cmd(gcs, v, R.MAV_CMD_DO_SET_MODE, 1, math.nan, 5) == R.MAV_RESULT_DENIED
        assert _cmd(gcs, v, R.MAV_CMD_DO_CHANGE_SPEED, 1, math.inf) == R.MAV_RESULT_DENIED
        assert _cmd(gcs, v, R.MAV_CMD_DO_SET_HOME, 0, 0, 0, 0, math.nan, 8.5, 490) == \
            R.MAV_RESULT_DENIED
        assert _cmd(gcs, v, R.MAV_CMD_COMPONENT_ARM_DISARM, 1) == R.MAV_RESULT_ACCEPTED
        # DO_REPOSITION as COMMAND_INT in a local frame: refused, the vehicle stays idle.
        assert _cmd(gcs, v, R.MAV_CMD_DO_REPOSITION, -1, 1, 0, 0, 10, 10, -5,
                    frame=R.MAV_FRAME_LOCAL_NED) == R.MAV_RESULT_DENIED
        hb = _heartbeat(gcs)
        assert hb.custom_mode == HOLD and hb.base_mode & R.MAV_MODE_FLAG_SAFETY_ARMED
        pos = gcs.recv("LOCAL_POSITION_NED", 3.0)
        assert pos.z == 0.0  # still on the ground: nothing flew
        stats = v.stop()
    assert stats["counters"].get("handler_error", 0) == 0


def test_nan_setpoints_rejected_whole_and_ignored_types_announced_once_a_second():
    with Peer() as gcs, Peer() as ctl, launch_vehicle(
            gcs_target=gcs.port, offboard_target=ctl.port, clock="realtime") as v:
        assert gcs.recv("HEARTBEAT", 10) is not None
        for _ in range(10):  # only NaN setpoints: no stream, OFFBOARD still refused
            ctl.send_to(v.offboard_addr, _local(math.nan, 0.0, -3.0))
        time.sleep(0.2)
        assert _cmd(gcs, v, mavlink.MAV_CMD_DO_SET_MODE, 1, 6, 0) == \
            mavlink.MAV_RESULT_TEMPORARILY_REJECTED
        gcs.drain()
        t_end = time.monotonic() + 2.6
        sent = 0
        while time.monotonic() < t_end:  # valid ones at 20 Hz in AUTO.LOITER: ignored
            ctl.send_to(v.offboard_addr, _local(1.0, 0.0, -3.0))
            ctl.send_to(v.offboard_addr, _local(1.0, 0.0, -3.0, mask=0b110111111111))
            sent += 2
            time.sleep(0.05)
        gcs.collect(0.3)
        texts = _texts([m for m in gcs.received if m.get_type() == "STATUSTEXT"])
        ignored = {t for t in texts if t.startswith("Setpoint ignored: SET_POSITION_TARGET_LOCAL")}
        stats = v.stop()
    c = stats["counters"]
    # every setpoint of a usable type_mask counted, one per pair (loopback loses none); how many
    # pairs went out depends on the test's own scheduling on a loaded machine
    assert c["setpoint_nonfinite"] == 10 and sent >= 20
    assert c["setpoint_SET_POSITION_TARGET_LOCAL_NED"] == sent // 2
    assert any("not OFFBOARD" in t for t in ignored) and any("type_mask" in t for t in ignored)
    said = [m for m in texts if m.startswith("Setpoint ignored")]
    assert 4 <= len(said) <= 2 * 3, said  # two reasons, each about once a second for 2.6 s


def test_lockstep_vehicle_says_what_it_waits_for_once_a_second():
    with Peer() as gcs, launch_vehicle(gcs_target=gcs.port) as v:  # lockstep (the launcher's)
        assert gcs.recv("HEARTBEAT", 10) is not None
        msgs = gcs.collect(3.2, "STATUSTEXT")
        v.stop()
    waiting = [t for t in _texts(msgs) if t.startswith("Lockstep: waiting")]
    assert 2 <= len(waiting) <= 4, waiting
    assert "SET_ACTUATOR_CONTROL_TARGET time_usec 0 on the offboard link" in waiting[0]


def test_actuator_setpoints_of_another_group_counted_and_announced_once():
    with Peer() as gcs, Peer() as ctl, launch_vehicle(
            gcs_target=gcs.port, offboard_target=ctl.port, clock="realtime") as v:
        assert gcs.recv("HEARTBEAT", 10) is not None
        for _ in range(30):
            ctl.send_to(v.offboard_addr, mavlink.MAVLink_set_actuator_control_target_message(
                0, 2, 1, 1, [0.0] * 8))
        gcs.collect(0.5)
        texts = _texts([m for m in gcs.received if m.get_type() == "STATUSTEXT"])
        stats = v.stop()
    said = [t for t in texts if t == "Setpoint ignored: SET_ACTUATOR_CONTROL_TARGET group 2"]
    assert len(said) == 1 and stats["counters"]["setpoint_wrong_group"] == 30, (texts, stats)

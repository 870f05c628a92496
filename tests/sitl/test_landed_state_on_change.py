"""EXTENDED_SYS_STATE also on change: every landed-state phase reaches the ground station, a
LANDING or TAKEOFF shorter than the stream period too; a link with the stream off gets none."""

from __future__ import annotations

import math
import os
import time

import pytest

os.environ["MAVLINK20"] = "1"
from pymavlink.dialects.v20 import common as mavlink  # noqa: E402

from vehicle.launch import Peer, launch_vehicle  # noqa: E402

pytestmark = [pytest.mark.sitl]
S = mavlink


def _cmd(c, *p):
    p = list(p) + [0.0] * (7 - len(p))
    return mavlink.MAVLink_command_long_message(1, 1, c, 0, *p)


def _phases(gcs: Peer, seen: list, until_state: int, timeout_s: float) -> bool:
    """Append each new landed state heard; True once `until_state` follows another one."""
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        m = gcs.recv("EXTENDED_SYS_STATE", 1.0)
        if m is None:
            continue
        if not seen or seen[-1] != m.landed_state:
            seen.append(m.landed_state)
        if m.landed_state == until_state and len(seen) > 1:
            return True
    return False


def test_every_landed_phase_arrives_with_the_stream_at_one_message_per_100_s():
    with Peer() as gcs, launch_vehicle("--clock", "realtime", gcs_target=gcs.port) as v:
        gcs.send_to(v.gcs_addr, _cmd(S.MAV_CMD_SET_MESSAGE_INTERVAL, 245, 100e6))  # 0.01 Hz
        ack = gcs.recv("COMMAND_ACK", 3.0,
                       cond=lambda m: m.command == S.MAV_CMD_SET_MESSAGE_INTERVAL)
        assert ack is not None and ack.result == S.MAV_RESULT_ACCEPTED
        gcs.send_to(v.gcs_addr, mavlink.MAVLink_param_set_message(
            1, 1, b"MIS_TAKEOFF_ALT", 0.8, mavlink.MAV_PARAM_TYPE_REAL32))
        assert gcs.recv("PARAM_VALUE", 3.0, cond=lambda m: m.param_id == "MIS_TAKEOFF_ALT")
        gcs.drain()
        seen = [S.MAV_LANDED_STATE_ON_GROUND]  # at rest; the scheduled message already went
        gcs.send_to(v.gcs_addr, _cmd(S.MAV_CMD_COMPONENT_ARM_DISARM, 1))
        gcs.send_to(v.gcs_addr, _cmd(S.MAV_CMD_NAV_TAKEOFF, *[math.nan] * 7))
        assert _phases(gcs, seen, S.MAV_LANDED_STATE_IN_AIR, 30), seen
        gcs.send_to(v.gcs_addr, _cmd(S.MAV_CMD_NAV_LAND, *[math.nan] * 7))
        assert _phases(gcs, seen, S.MAV_LANDED_STATE_ON_GROUND, 30), seen
    assert seen == [S.MAV_LANDED_STATE_ON_GROUND, S.MAV_LANDED_STATE_TAKEOFF,
                    S.MAV_LANDED_STATE_IN_AIR, S.MAV_LANDED_STATE_LANDING,
                    S.MAV_LANDED_STATE_ON_GROUND], seen


def test_a_link_with_the_stream_off_gets_no_landed_state_changes():
    with Peer() as gcs, launch_vehicle("--clock", "realtime", gcs_target=gcs.port) as v:
        gcs.send_to(v.gcs_addr, _cmd(S.MAV_CMD_SET_MESSAGE_INTERVAL, 245, -1))  # off
        ack = gcs.recv("COMMAND_ACK", 3.0,
                       cond=lambda m: m.command == S.MAV_CMD_SET_MESSAGE_INTERVAL)
        assert ack is not None and ack.result == S.MAV_RESULT_ACCEPTED
        gcs.drain()
        gcs.received.clear()  # only what comes with the stream off
        gcs.send_to(v.gcs_addr, _cmd(S.MAV_CMD_COMPONENT_ARM_DISARM, 1))
        gcs.send_to(v.gcs_addr, _cmd(S.MAV_CMD_NAV_TAKEOFF, *[math.nan] * 7))
        # climbing (TAKEOFF, then IN_AIR at the takeoff altitude): changes, none sent here
        up = gcs.recv("LOCAL_POSITION_NED", 30.0, cond=lambda m: m.z < -1.0)
        assert up is not None
        assert gcs.recv("EXTENDED_SYS_STATE", 0.5) is None
        assert not any(m.get_type() == "EXTENDED_SYS_STATE" for m in gcs.received)

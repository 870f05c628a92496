"""DO_SET_HOME over real MAVLink: HOME_POSITION reports the new home and RTL lands there."""

from __future__ import annotations

import math

import pytest

from test_flight_badinput import _cmd
from vehicle.launch import Peer, launch_vehicle
from vehicle.telemetry import Home, mavlink

pytestmark = [pytest.mark.sitl]
R = 6378137.0


def test_set_home_here_then_rtl_lands_at_the_new_home():
    h = Home()
    lat_4n = h.lat_deg + math.degrees(4.0 / R)
    with Peer() as gcs, launch_vehicle(gcs_target=gcs.port, clock="realtime") as v:
        assert gcs.recv("HEARTBEAT", 10) is not None
        ok = mavlink.MAV_RESULT_ACCEPTED
        gcs.send_to(v.gcs_addr, mavlink.MAVLink_param_set_message(
            1, 1, b"RTL_RETURN_ALT", 3.0, mavlink.MAV_PARAM_TYPE_REAL32))
        assert gcs.recv("PARAM_VALUE", 3.0, cond=lambda m: m.param_id == "RTL_RETURN_ALT")
        assert _cmd(gcs, v, 400, 1) == ok
        assert _cmd(gcs, v, 22, 0, 0, 0, math.nan, math.nan, math.nan, math.nan) == ok
        assert gcs.recv("STATUSTEXT", 30, cond=lambda m: m.text == "Takeoff complete")
        # 4 m north (COMMAND_INT: degE7), then home "here" (param1 = 1), then back to 0.
        assert _cmd(gcs, v, 192, -1, 1, 0, math.nan, lat_4n * 1e7, h.lon_deg * 1e7,
                    h.alt_m + 2.5, frame=mavlink.MAV_FRAME_GLOBAL_INT) == ok
        assert gcs.recv("LOCAL_POSITION_NED", 20, cond=lambda m: abs(m.x - 4.0) < 0.1)
        assert _cmd(gcs, v, 179, 1) == ok
        assert _cmd(gcs, v, 410) == ok  # GET_HOME_POSITION
        home = gcs.recv("HOME_POSITION", 3.0)
        assert home.x == pytest.approx(4.0, abs=0.1) and home.latitude == pytest.approx(
            lat_4n * 1e7, abs=20)
        assert _cmd(gcs, v, 192, -1, 1, 0, math.nan, h.lat_deg * 1e7, h.lon_deg * 1e7,
                    h.alt_m + 2.5, frame=mavlink.MAV_FRAME_GLOBAL_INT) == ok
        assert gcs.recv("LOCAL_POSITION_NED", 20, cond=lambda m: abs(m.x) < 0.1)
        assert _cmd(gcs, v, mavlink.MAV_CMD_DO_SET_MODE, 1, 4, 5) == ok  # AUTO.RTL
        assert gcs.recv("STATUSTEXT", 40, cond=lambda m: m.text == "Landing detected")
        pos = gcs.recv("LOCAL_POSITION_NED", 3.0)
        stats = v.stop()
    assert pos.x == pytest.approx(4.0, abs=0.2) and abs(pos.y) < 0.2 and pos.z == 0.0
    assert stats["counters"].get("handler_error", 0) == 0

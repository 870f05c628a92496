"""The vehicle process over loopback MAVLink: heartbeat, streams, parameters, commands, tlog."""

from __future__ import annotations

import os
import subprocess
import sys
import time
from collections import Counter

import numpy as np
import pytest

os.environ["MAVLINK20"] = "1"
from pymavlink.dialects.v20 import common as mavlink  # noqa: E402

from vehicle.launch import Peer, drive_lockstep, launch_vehicle  # noqa: E402

pytestmark = pytest.mark.sitl


def cmd(command: int, *params: float, target: int = 1):
    p = list(params) + [0.0] * (7 - len(params))
    return mavlink.MAVLink_command_long_message(target, 1, command, 0, *p)


@pytest.fixture(scope="module")
def sitl():
    """One idle lockstep vehicle (never armed here) with a GCS peer and a controller peer."""
    with Peer() as gcs, Peer() as ctl:
        with launch_vehicle(gcs_target=gcs.port, offboard_target=ctl.port) as v:
            yield v, gcs, ctl


def test_heartbeat_and_gcs_stream_rates(sitl):
    v, gcs, _ = sitl
    gcs.drain()
    msgs = gcs.collect(3.0)
    n = Counter(m.get_type() for m in msgs)
    # Nominal over 3 s: HEARTBEAT 1 Hz, ATTITUDE 50, LPN 30, ATTQ 10, GPI 5, SYS 1, EXT 1,
    # HOME 0.5, ACTUATOR_CONTROL_TARGET 10. Generous ranges: these are counts, not timing.
    expect = {"HEARTBEAT": (2, 4), "ATTITUDE": (90, 160), "LOCAL_POSITION_NED": (50, 100),
              "ATTITUDE_QUATERNION": (15, 35), "GLOBAL_POSITION_INT": (8, 18),
              "SYS_STATUS": (2, 4), "EXTENDED_SYS_STATE": (2, 4), "HOME_POSITION": (1, 3),
              "ACTUATOR_CONTROL_TARGET": (15, 35)}
    for t, (lo, hi) in expect.items():
        assert lo <= n[t] <= hi, (t, n[t])
    hb = [m for m in msgs if m.get_type() == "HEARTBEAT"][-1]
    assert hb.get_srcSystem() == 1 and hb.get_srcComponent() == 1
    assert hb.type == mavlink.MAV_TYPE_QUADROTOR and hb.autopilot == mavlink.MAV_AUTOPILOT_PX4
    assert not hb.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED
    assert hb.system_status == mavlink.MAV_STATE_STANDBY
    ss = [m for m in msgs if m.get_type() == "SYS_STATUS"][-1]
    assert ss.onboard_control_sensors_health & mavlink.MAV_SYS_STATUS_GEOFENCE
    assert ss.onboard_control_sensors_enabled & ~ss.onboard_control_sensors_present == 0
    # No geofence (not present, not enabled); its health bit is MAVLink's "no error", as PX4
    # reports components without an error. Every other healthy bit is an enabled sensor.
    assert not ss.onboard_control_sensors_present & mavlink.MAV_SYS_STATUS_GEOFENCE
    assert ss.onboard_control_sensors_health & ~ss.onboard_control_sensors_enabled == \
        mavlink.MAV_SYS_STATUS_GEOFENCE
    ext = [m for m in msgs if m.get_type() == "EXTENDED_SYS_STATE"][-1]
    assert ext.landed_state == mavlink.MAV_LANDED_STATE_ON_GROUND
    gpi = [m for m in msgs if m.get_type() == "GLOBAL_POSITION_INT"][-1]
    assert gpi.lat == 473977420 and gpi.lon == 85455940 and gpi.relative_alt == 0


def test_offboard_link_waits_at_step_zero_and_resends(sitl):
    _, _, ctl = sitl
    ctl.drain()
    # No setpoint: sim time stands at 0; step 0 re-sent every 0.25 s of wall time. Collect
    # until four re-sends and a heartbeat arrived (bounded), so a loaded machine only waits.
    msgs: list = []
    t0 = time.monotonic()
    while time.monotonic() - t0 < 10.0:
        msgs += ctl.collect(0.25)
        att = [m for m in msgs if m.get_type() == "ATTITUDE"]
        if len(att) >= 4 and any(m.get_type() == "HEARTBEAT" for m in msgs):
            break
    elapsed = time.monotonic() - t0
    att = [m for m in msgs if m.get_type() == "ATTITUDE"]
    lpn = [m for m in msgs if m.get_type() == "LOCAL_POSITION_NED"]
    assert len(att) >= 4 and abs(len(lpn) - len(att)) <= 1
    assert len(att) <= elapsed / 0.25 + 3  # re-sent, not streamed: sim time is not advancing
    assert all(m.time_boot_ms == 0 for m in att + lpn)
    assert any(m.get_type() == "HEARTBEAT" for m in msgs)


def test_parameter_list_is_complete_and_indexed(sitl):
    v, gcs, _ = sitl
    gcs.send_to(v.gcs_addr, mavlink.MAVLink_param_request_list_message(1, 1))
    got = {}
    while (m := gcs.recv("PARAM_VALUE", 2.0)) is not None:
        got[m.param_index] = m
        if len(got) == m.param_count:
            break
    count = {m.param_count for m in got.values()}
    assert len(count) == 1
    n = count.pop()
    assert n >= 20 and sorted(got) == list(range(n))
    by_name = {m.param_id: m for m in got.values()}
    assert by_name["QS_THR_MAX_N"].param_value == pytest.approx(32.0)
    assert by_name["QS_TRQ_Y_MAX"].param_value == pytest.approx(0.8)
    assert by_name["COM_OF_LOSS_T"].param_value == pytest.approx(1.0)
    assert by_name["MAV_SYS_ID"].param_value == 1.0
    assert all(m.param_type == mavlink.MAV_PARAM_TYPE_REAL32 for m in got.values())


def _read(v, peer, name=None, index=-1):
    peer.send_to(v.gcs_addr, mavlink.MAVLink_param_request_read_message(
        1, 1, (name or "").encode(), index))
    return peer.recv("PARAM_VALUE", 2.0, cond=lambda m: name is None or m.param_id == name)


def _set(v, peer, name, value):
    peer.send_to(v.gcs_addr, mavlink.MAVLink_param_set_message(
        1, 1, name.encode(), value, mavlink.MAV_PARAM_TYPE_REAL32))
    return peer.recv("PARAM_VALUE", 2.0, cond=lambda m: m.param_id == name)


def test_parameter_read_and_set(sitl):
    v, gcs, _ = sitl
    by_name = _read(v, gcs, "COM_OBL_RC_ACT")
    by_index = _read(v, gcs, None, by_name.param_index)
    assert by_index.param_id == "COM_OBL_RC_ACT" and by_index.param_value == by_name.param_value
    m = _set(v, gcs, "COM_OF_LOSS_T", 2.5)
    assert m.param_value == 2.5
    assert _read(v, gcs, "COM_OF_LOSS_T").param_value == 2.5
    # Refused: read-only, out of range, NaN -> PARAM_VALUE with the unchanged value.
    assert _set(v, gcs, "MAV_SYS_ID", 9.0).param_value == 1.0
    assert _set(v, gcs, "COM_OBL_RC_ACT", 9.0).param_value == 5.0  # hold, the default
    assert _set(v, gcs, "COM_OF_LOSS_T", float("nan")).param_value == 2.5
    st = gcs.seen_or_recv("STATUSTEXT", 2.0, cond=lambda m: "MAV_SYS_ID is read-only" in m.text)
    assert st is not None
    _set(v, gcs, "COM_OF_LOSS_T", 1.0)


def test_stream_rate_parameter_and_set_message_interval(sitl):
    v, gcs, _ = sitl
    assert _set(v, gcs, "QS_SR_GPOS", 20.0).param_value == 20.0
    gcs.send_to(v.gcs_addr, cmd(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 30, 200_000))  # ATT 5 Hz
    ack = gcs.recv("COMMAND_ACK", 2.0, cond=lambda m: m.command == 511)
    assert ack.result == mavlink.MAV_RESULT_ACCEPTED
    assert _read(v, gcs, "QS_SR_ATT").param_value == pytest.approx(5.0)
    gcs.drain()
    # the rates as median spacing of arrivals (robust to a stall of the loaded machine, which
    # shifts a window count): ATTITUDE every 200 ms, GLOBAL_POSITION_INT every 50 ms
    arrivals = {"ATTITUDE": [], "GLOBAL_POSITION_INT": []}
    end = time.monotonic() + 2.5
    while time.monotonic() < end:
        got = gcs.collect(0.005, tuple(arrivals))
        now = time.monotonic()
        for m in got:
            arrivals[m.get_type()].append(now)
    n = {k: len(v) for k, v in arrivals.items()}
    assert 7 <= n["ATTITUDE"] <= 18 and 30 <= n["GLOBAL_POSITION_INT"] <= 70, n
    spacing_ms = {k: 1e3 * float(np.median(np.diff(v))) for k, v in arrivals.items()}
    assert 160 <= spacing_ms["ATTITUDE"] <= 240, spacing_ms
    assert 40 <= spacing_ms["GLOBAL_POSITION_INT"] <= 60, spacing_ms
    gcs.send_to(v.gcs_addr, cmd(mavlink.MAV_CMD_GET_MESSAGE_INTERVAL, 30))
    mi = gcs.recv("MESSAGE_INTERVAL", 2.0)
    assert mi.message_id == 30 and mi.interval_us == 200_000
    gcs.send_to(v.gcs_addr, cmd(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 30, 0))  # default again
    assert gcs.recv("COMMAND_ACK", 2.0, cond=lambda m: m.command == 511).result == 0
    gcs.send_to(v.gcs_addr, cmd(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 4242, 1000))
    assert gcs.recv("COMMAND_ACK", 2.0, cond=lambda m: m.command == 511).result == \
        mavlink.MAV_RESULT_DENIED
    _set(v, gcs, "QS_SR_GPOS", 5.0)


@pytest.mark.parametrize("msgid,reply", [(148, "AUTOPILOT_VERSION"), (242, "HOME_POSITION"),
                                         (245, "EXTENDED_SYS_STATE")])
def test_request_message(sitl, msgid, reply):
    v, gcs, _ = sitl
    gcs.send_to(v.gcs_addr, cmd(mavlink.MAV_CMD_REQUEST_MESSAGE, msgid))
    ack = gcs.recv("COMMAND_ACK", 2.0, cond=lambda m: m.command == 512)
    assert ack.result == mavlink.MAV_RESULT_ACCEPTED
    assert ack.target_system == 255 and ack.target_component == 190
    assert gcs.recv(reply, 2.0) is not None


def test_get_home_position_and_unknowns(sitl):
    v, gcs, _ = sitl
    gcs.send_to(v.gcs_addr, cmd(mavlink.MAV_CMD_GET_HOME_POSITION))
    assert gcs.recv("COMMAND_ACK", 2.0, cond=lambda m: m.command == 410).result == 0
    home = gcs.recv("HOME_POSITION", 2.0)
    assert home.latitude == 473977420 and home.altitude == 488000
    gcs.send_to(v.gcs_addr, cmd(mavlink.MAV_CMD_REQUEST_MESSAGE, 9999))
    assert gcs.recv("COMMAND_ACK", 2.0, cond=lambda m: m.command == 512).result == \
        mavlink.MAV_RESULT_DENIED
    # Flight commands exist now: a takeoff while disarmed and a mode (main 0) PX4 has not got
    # are DENIED; an unknown command is UNSUPPORTED.
    for c, result in ((mavlink.MAV_CMD_NAV_TAKEOFF, mavlink.MAV_RESULT_DENIED),
                      (mavlink.MAV_CMD_DO_SET_MODE, mavlink.MAV_RESULT_DENIED),
                      (31337, mavlink.MAV_RESULT_UNSUPPORTED)):
        gcs.send_to(v.gcs_addr, cmd(c, 1.0))
        ack = gcs.recv("COMMAND_ACK", 2.0, cond=lambda m: m.command == c)
        assert ack.result == result
    gcs.send_to(v.gcs_addr, mavlink.MAVLink_command_int_message(
        1, 1, 0, 31338, 0, 0, 0, 0, 0, 0, 0, 0, 0))
    assert gcs.recv("COMMAND_ACK", 2.0, cond=lambda m: m.command == 31338).result == \
        mavlink.MAV_RESULT_UNSUPPORTED


def test_ftp_gets_a_nak(sitl):
    v, gcs, _ = sitl
    payload = [7, 0, 0, 4, 0, 0, 0, 0, 0, 0, 0, 0] + [0] * 239  # seq 7, OpenFileRO
    gcs.send_to(v.gcs_addr, mavlink.MAVLink_file_transfer_protocol_message(0, 1, 1, payload))
    r = gcs.recv("FILE_TRANSFER_PROTOCOL", 2.0)
    assert r.target_system == 255 and r.target_component == 190
    p = bytes(r.payload)
    assert p[0] == 8 and p[3] == 129 and p[4] == 1 and p[5] == 4 and p[12] == 10


def test_ping_answered(sitl):
    v, gcs, _ = sitl
    gcs.send_to(v.gcs_addr, mavlink.MAVLink_ping_message(123456, 77, 0, 0))
    r = gcs.recv("PING", 2.0)
    assert (r.time_usec, r.seq, r.target_system, r.target_component) == (123456, 77, 255, 190)


def test_arm_disarm_and_tlog(tmp_path):
    tlog = tmp_path / "vehicle.tlog"
    with Peer() as gcs, Peer() as ctl:
        with launch_vehicle("--tlog", str(tlog), gcs_target=gcs.port,
                            offboard_target=ctl.port) as v:
            ctl.send_to(v.offboard_addr, cmd(400, 1.0))
            assert ctl.recv("COMMAND_ACK", 2.0, cond=lambda m: m.command == 400).result == 0
            hb = gcs.recv("HEARTBEAT", 3.0, cond=lambda m: m.base_mode & 128)
            assert hb.system_status == mavlink.MAV_STATE_ACTIVE
            assert gcs.seen_or_recv("STATUSTEXT", 2.0, cond=lambda m: m.text == "Armed") is not None
            drive_lockstep(ctl, v.offboard_addr, 20, (0.0, 0.0, 0.0, 0.2))
            ctl.send_to(v.offboard_addr, cmd(400, 0.0))
            assert ctl.recv("COMMAND_ACK", 2.0, cond=lambda m: m.command == 400).result == 0
            hb = gcs.recv("HEARTBEAT", 3.0, cond=lambda m: not m.base_mode & 128)
            assert hb.system_status == mavlink.MAV_STATE_STANDBY
            v.stop()
    out = subprocess.run([sys.executable, "-m", "pymavlink.tools.mavlogdump", "--types",
                          "SET_ACTUATOR_CONTROL_TARGET,ATTITUDE,COMMAND_ACK,COMMAND_LONG",
                          str(tlog)], capture_output=True, text=True, timeout=60)
    if out.returncode != 0 or not out.stdout:
        import shutil
        tool = shutil.which("mavlogdump.py")
        assert tool, out.stderr
        out = subprocess.run([sys.executable, tool, "--types",
                              "SET_ACTUATOR_CONTROL_TARGET,ATTITUDE,COMMAND_ACK,COMMAND_LONG",
                              str(tlog)], capture_output=True, text=True, timeout=60)
    lines = out.stdout.splitlines()
    n = Counter(line.split("{")[0].split()[-1] for line in lines if "{" in line)
    assert n["SET_ACTUATOR_CONTROL_TARGET"] == 20  # received direction
    assert n["COMMAND_LONG"] == 2 and n["COMMAND_ACK"] == 2
    assert n["ATTITUDE"] >= 21  # sent direction

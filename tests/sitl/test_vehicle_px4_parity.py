"""Telemetry and identity as PX4 gives them, to real clients: MAVSDK on the API link 14540+i,
QGroundControl's connect sequence (gcs_tools.qgc_connect), unknown parameters, --bind-all."""

from __future__ import annotations

import asyncio
import json
import math
import os
import subprocess
import sys
import time
from collections import Counter

import pytest

os.environ["MAVLINK20"] = "1"
from pymavlink.dialects.v20 import common as mavlink  # noqa: E402

from gcs_tools.qgc_connect import replay  # noqa: E402
from mavsdk_support import autopilot  # noqa: E402
from vehicle.launch import Peer, VehicleHandle, free_udp_port, launch_vehicle  # noqa: E402

pytestmark = [pytest.mark.sitl]
REALTIME = ("--clock", "realtime")


async def _mavsdk_api_link(port: int) -> dict:
    from mavsdk.asyncio.plugins.action import ActionAsync
    from mavsdk.asyncio.plugins.param import ParamAsync
    from mavsdk.asyncio.plugins.telemetry import TelemetryAsync
    out: dict = {}
    async with autopilot(port) as system:
        tel = TelemetryAsync(system)
        for name, sub in (("battery", tel.subscribe_battery), ("gps", tel.subscribe_gps_info),
                          ("position", tel.subscribe_position), ("home", tel.subscribe_home),
                          ("health", tel.subscribe_health)):
            async for value in sub():
                out[name] = value
                break
        await ActionAsync(system).set_takeoff_altitude(4.0)
        out["takeoff_alt"] = await ParamAsync(system).get_param_float("MIS_TAKEOFF_ALT")
        try:
            await ParamAsync(system).set_param_float("NO_SUCH_PARAM", 1.0)
            out["unknown"] = "accepted"
        except Exception as exc:  # ParamError: the vehicle has no such parameter
            out["unknown"] = str(exc)
    return out


@pytest.mark.slow
def test_mavsdk_telemetry_on_the_api_link():
    pytest.importorskip("mavsdk.asyncio")
    port = free_udp_port()  # MAVSDK on the offboard/API link, as on PX4 SITL's 14540
    with Peer() as gcs:
        with launch_vehicle(*REALTIME, "--initial-altitude-m", "0", gcs_target=gcs.port,
                            offboard_target=port) as v:
            out = asyncio.run(asyncio.wait_for(_mavsdk_api_link(port), 90))
            stats = v.stop()
    b = out["battery"]
    assert 16.0 < b.voltage_v < 16.8 and b.remaining_percent == pytest.approx(100, abs=1)
    assert out["gps"].fix_type.name == "FIX_3D" and out["gps"].num_satellites == 10
    assert out["position"].latitude_deg == pytest.approx(47.397742, abs=1e-6)
    assert out["position"].relative_altitude_m == pytest.approx(0.0, abs=0.05)
    assert out["home"].latitude_deg == pytest.approx(47.397742, abs=1e-6)
    assert out["health"].is_global_position_ok and out["health"].is_home_position_ok
    assert out["takeoff_alt"] == pytest.approx(4.0)
    assert out["unknown"] != "accepted"
    c = stats["counters"]
    assert c["param_unknown"] >= 1 and c["offboard.rx_messages"] > 0
    assert stats["battery"]["consumed_mah"] > 0  # avionics draw, disarmed on the ground


def test_api_link_streams_px4_onboard_rates_and_lockstep_steps_unchanged():
    """Lockstep, no controller: the offboard link carries PX4's onboard-mode streams by wall
    clock, while ATTITUDE/LOCAL_POSITION_NED stay the per-step messages (re-sent at step 0)."""
    with Peer() as gcs, Peer() as ctl:
        with launch_vehicle(gcs_target=gcs.port, offboard_target=ctl.port) as v:
            ctl.drain()
            msgs = ctl.collect(3.0)
            stats = v.stop()
    n = Counter(m.get_type() for m in msgs)
    expect = {"GLOBAL_POSITION_INT": (90, 170), "ATTITUDE_QUATERNION": (90, 170),
              "GPS_RAW_INT": (18, 35), "VFR_HUD": (18, 35), "SYS_STATUS": (9, 17),
              "EXTENDED_SYS_STATE": (9, 17), "HEARTBEAT": (2, 4), "MISSION_CURRENT": (2, 4),
              "BATTERY_STATUS": (1, 3), "HOME_POSITION": (1, 3)}
    for t, (lo, hi) in expect.items():
        assert lo <= n[t] <= hi, (t, n[t])
    att = [m for m in msgs if m.get_type() == "ATTITUDE"]
    assert 8 <= len(att) <= 16 and all(m.time_boot_ms == 0 for m in att)  # re-sent, 4 Hz
    assert stats["steps"] == 0


def test_qgc_connect_sequence_gets_px4_answers():
    port = free_udp_port()
    with launch_vehicle(*REALTIME, gcs_target=port) as v:
        steps = replay(f"udpin:127.0.0.1:{port}", ["HOLD"], timeout_s=5.0)
        stats = v.stop()
    by = {s["step"]: s for s in steps if s["step"] != "set_mode"}
    assert all(s["ok"] for s in steps), steps
    assert by["autopilot_version"]["version"] == "1.14.0"
    caps = by["autopilot_version"]["capabilities"]
    assert caps & mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_INT
    assert not caps & mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_FENCE  # empty lists, not storage
    assert by["download_fence"]["count"] == 0 and by["download_rally"]["count"] == 0
    assert by["parameters"]["count"] == by["parameters"]["received"]
    assert stats["counters"].get("param_list_throttled", 0) == 0


def test_unknown_parameter_gets_px4_statustext_rate_limited():
    with Peer() as gcs:
        with launch_vehicle(*REALTIME, gcs_target=gcs.port) as v:
            for i in range(50):  # a flood of unknown reads: one answer a second, all counted
                gcs.send_to(v.gcs_addr, mavlink.MAVLink_param_request_read_message(
                    1, 1, f"NOPE{i}".encode(), -1))
            txt = gcs.recv("STATUSTEXT", 3.0, cond=lambda m: "unknown param" in m.text)
            gcs.send_to(v.gcs_addr, mavlink.MAVLink_param_set_message(
                1, 1, b"MIS_TAKEOFF_ALT", 5.0, mavlink.MAV_PARAM_TYPE_REAL32))
            ok = gcs.recv("PARAM_VALUE", 3.0, cond=lambda m: m.param_id == "MIS_TAKEOFF_ALT")
            more = gcs.collect(1.5, "STATUSTEXT")
            stats = v.stop()
    assert txt.text == "[pm] unknown param: NOPE0"
    assert ok.param_value == 5.0
    assert sum("unknown param" in m.text for m in more) <= 1
    assert stats["counters"]["param_unknown"] == 50


def _free_instance() -> int:
    """An instance whose default local ports (18570+i, 14580+i) are free on all interfaces."""
    import socket
    for i in range(200, 255):
        try:
            for port in (18570 + i, 14580 + i):
                with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
                    s.bind(("0.0.0.0", port))
            return i
        except OSError:
            continue
    pytest.skip("no free instance ports")


def test_bind_all_binds_every_interface_and_answers_a_new_peer():
    i = _free_instance()
    with Peer() as gcs, Peer() as ctl, Peer(sysid=250) as remote:
        cmd = [sys.executable, "-m", "vehicle.cli", "--bind-all", "--instance", str(i),
               "--no-zenoh", "--clock", "realtime", "--gcs-target", f"127.0.0.1:{gcs.port}",
               "--offboard-target", f"127.0.0.1:{ctl.port}"]
        err = open(os.devnull, "w")
        proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=err, text=True,
                                stdin=subprocess.DEVNULL, env={**os.environ, "MAVLINK20": "1"})
        v = VehicleHandle(proc, os.devnull)
        try:
            ready = v.wait_ready(60)
            assert ready["gcs"]["bind"] == ["0.0.0.0", 18570 + i]
            assert ready["offboard"]["bind"] == ["0.0.0.0", 14580 + i]
            # a ground station that is not the configured target talks first: it is answered
            remote.send_to(("127.0.0.1", 18570 + i), mavlink.MAVLink_param_request_read_message(
                1 + i, 1, b"MAV_SYS_ID", -1))
            m = remote.recv("PARAM_VALUE", 5.0)
            assert m is not None and m.param_value == 1 + i
        finally:
            stats = v.stop()
            err.close()
    assert json.dumps(stats)  # exited with its stats line


def _cmd(c, *p):
    p = list(p) + [0.0] * (7 - len(p))
    return mavlink.MAVLink_command_long_message(1, 1, c, 0, *p)


def landed_phases(gcs: Peer, seen: list, until_state: int, timeout_s: float) -> bool:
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


@pytest.mark.slow
def test_landed_state_transitions_through_takeoff_and_landing():
    """EXTENDED_SYS_STATE over a real-time takeoff to 1.5 m and an AUTO.LAND: ON_GROUND ->
    TAKEOFF -> IN_AIR (Hold at altitude) -> LANDING -> ON_GROUND, in that order; then the
    same phases from a mission (NAV_TAKEOFF, NAV_LAND) started with MISSION_START."""
    with Peer() as gcs:
        with launch_vehicle(*REALTIME, gcs_target=gcs.port) as v:
            gcs.send_to(v.gcs_addr, _cmd(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 245, 50_000))
            gcs.send_to(v.gcs_addr, mavlink.MAVLink_param_set_message(
                1, 1, b"MIS_TAKEOFF_ALT", 1.5, mavlink.MAV_PARAM_TYPE_REAL32))
            assert gcs.recv("PARAM_VALUE", 3.0, cond=lambda m: m.param_id == "MIS_TAKEOFF_ALT")
            gcs.send_to(v.gcs_addr, _cmd(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1))
            gcs.send_to(v.gcs_addr, _cmd(mavlink.MAV_CMD_NAV_TAKEOFF, *[math.nan] * 7))
            seen = []

            def watch(until_state, timeout_s):
                return landed_phases(gcs, seen, until_state, timeout_s)

            assert watch(mavlink.MAV_LANDED_STATE_IN_AIR, 30), seen
            gcs.send_to(v.gcs_addr, _cmd(mavlink.MAV_CMD_NAV_LAND, *[math.nan] * 7))
            assert watch(mavlink.MAV_LANDED_STATE_ON_GROUND, 30), seen
            by_commands, seen = seen, []
            # the same phases from a mission: NAV_TAKEOFF here to 1.5 m, NAV_LAND here
            rel = mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT
            items = [mavlink.MAVLink_mission_item_int_message(1, 1, i, rel, c, 0, 1, 0, 0, 0,
                                                              math.nan, 0, 0, 1.5, 0)
                     for i, c in enumerate((mavlink.MAV_CMD_NAV_TAKEOFF, mavlink.MAV_CMD_NAV_LAND))]
            gcs.send_to(v.gcs_addr, mavlink.MAVLink_mission_count_message(1, 1, 2, 0))
            for _ in range(2):
                req = gcs.recv("MISSION_REQUEST_INT", 3.0)
                gcs.send_to(v.gcs_addr, items[req.seq])
            assert gcs.recv("MISSION_ACK", 3.0).type == mavlink.MAV_MISSION_ACCEPTED
            gcs.recv("HEARTBEAT", 5.0, cond=lambda m: not m.base_mode & 128)  # auto-disarmed
            gcs.drain()
            seen.append(gcs.recv("EXTENDED_SYS_STATE", 2.0).landed_state)
            gcs.send_to(v.gcs_addr, _cmd(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1))
            gcs.send_to(v.gcs_addr, _cmd(mavlink.MAV_CMD_MISSION_START, 0, 1))
            assert watch(mavlink.MAV_LANDED_STATE_ON_GROUND, 40), seen
            v.stop()
    S = mavlink
    assert by_commands == [S.MAV_LANDED_STATE_ON_GROUND, S.MAV_LANDED_STATE_TAKEOFF,
                           S.MAV_LANDED_STATE_IN_AIR, S.MAV_LANDED_STATE_LANDING,
                           S.MAV_LANDED_STATE_ON_GROUND], by_commands
    # from the mission, between its takeoff and its landing at most a moment IN_AIR
    assert seen[:2] == [S.MAV_LANDED_STATE_ON_GROUND, S.MAV_LANDED_STATE_TAKEOFF], seen
    assert seen[-2:] == [S.MAV_LANDED_STATE_LANDING, S.MAV_LANDED_STATE_ON_GROUND], seen
    assert set(seen[2:-2]) <= {S.MAV_LANDED_STATE_IN_AIR}, seen


def test_qgc_check_command_exit_status():
    port = free_udp_port()
    env = {**os.environ, "MAVLINK20": "1"}
    bad = subprocess.run([sys.executable, "-m", "gcs_tools.cli", "qgc-check", "--connect",
                          f"udpin:127.0.0.1:{port}", "--modes", "HOLD,FLY"],
                         capture_output=True, text=True, timeout=60, env=env)
    assert bad.returncode == 2 and "unknown mode(s) ['FLY']" in bad.stderr
    with launch_vehicle(*REALTIME, gcs_target=port) as v:
        run = subprocess.run([sys.executable, "-m", "gcs_tools.cli", "qgc-check", "--connect",
                              f"udpin:127.0.0.1:{port}", "--modes", "HOLD"],
                             capture_output=True, text=True, timeout=120, env=env)
        v.stop()
    steps = [json.loads(line) for line in run.stdout.splitlines()]
    assert run.returncode == 0, run.stdout + run.stderr
    assert [s["step"] for s in steps][:3] == ["heartbeat", "autopilot_version",
                                              "protocol_version"]
    assert all(s["ok"] for s in steps) and steps[-1]["mode"] == "HOLD"
    # no vehicle at all: exit 1 after the heartbeat wait, one line saying why
    none = subprocess.run([sys.executable, "-m", "gcs_tools.cli", "qgc-check", "--connect",
                           f"udpin:127.0.0.1:{free_udp_port()}", "--timeout-s", "1"],
                          capture_output=True, text=True, timeout=60, env=env)
    assert none.returncode == 1 and json.loads(none.stdout)["why"] == "no HEARTBEAT"


# EXTENDED_SYS_STATE also on change: every landed phase reaches the ground station, a LANDING
# or TAKEOFF shorter than the stream period too; a link with the stream off gets none.
def test_every_landed_phase_arrives_with_the_stream_at_one_message_per_100_s():
    with Peer() as gcs, launch_vehicle("--clock", "realtime", gcs_target=gcs.port) as v:
        gcs.send_to(v.gcs_addr, _cmd(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 245, 100e6))  # 100 s
        ack = gcs.recv("COMMAND_ACK", 3.0,
                       cond=lambda m: m.command == mavlink.MAV_CMD_SET_MESSAGE_INTERVAL)
        assert ack is not None and ack.result == mavlink.MAV_RESULT_ACCEPTED
        gcs.send_to(v.gcs_addr, mavlink.MAVLink_param_set_message(
            1, 1, b"MIS_TAKEOFF_ALT", 0.8, mavlink.MAV_PARAM_TYPE_REAL32))
        assert gcs.recv("PARAM_VALUE", 3.0, cond=lambda m: m.param_id == "MIS_TAKEOFF_ALT")
        gcs.drain()
        seen = [mavlink.MAV_LANDED_STATE_ON_GROUND]  # at rest: the scheduled one already went
        gcs.send_to(v.gcs_addr, _cmd(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1))
        gcs.send_to(v.gcs_addr, _cmd(mavlink.MAV_CMD_NAV_TAKEOFF, *[math.nan] * 7))
        assert landed_phases(gcs, seen, mavlink.MAV_LANDED_STATE_IN_AIR, 30), seen
        gcs.send_to(v.gcs_addr, _cmd(mavlink.MAV_CMD_NAV_LAND, *[math.nan] * 7))
        assert landed_phases(gcs, seen, mavlink.MAV_LANDED_STATE_ON_GROUND, 30), seen
    assert seen == [mavlink.MAV_LANDED_STATE_ON_GROUND, mavlink.MAV_LANDED_STATE_TAKEOFF,
                    mavlink.MAV_LANDED_STATE_IN_AIR, mavlink.MAV_LANDED_STATE_LANDING,
                    mavlink.MAV_LANDED_STATE_ON_GROUND], seen


def test_a_link_with_the_stream_off_gets_no_landed_state_changes():
    with Peer() as gcs, launch_vehicle("--clock", "realtime", gcs_target=gcs.port) as v:
        gcs.send_to(v.gcs_addr, _cmd(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 245, -1))  # off
        ack = gcs.recv("COMMAND_ACK", 3.0,
                       cond=lambda m: m.command == mavlink.MAV_CMD_SET_MESSAGE_INTERVAL)
        assert ack is not None and ack.result == mavlink.MAV_RESULT_ACCEPTED
        gcs.drain()
        gcs.received.clear()  # only what comes with the stream off
        gcs.send_to(v.gcs_addr, _cmd(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1))
        gcs.send_to(v.gcs_addr, _cmd(mavlink.MAV_CMD_NAV_TAKEOFF, *[math.nan] * 7))
        # climbing (TAKEOFF, then IN_AIR at the takeoff altitude): changes, none sent here
        up = gcs.recv("LOCAL_POSITION_NED", 30.0, cond=lambda m: m.z < -1.0)
        assert up is not None
        assert gcs.recv("EXTENDED_SYS_STATE", 0.5) is None
        assert not any(m.get_type() == "EXTENDED_SYS_STATE" for m in gcs.received)

"""The mission protocol of a real vehicle process with real clients: MAVSDK, MAVProxy, pymavlink.

The vehicle runs in real time (as a bare `quadsto-vehicle` appears to a ground station) on
loopback ports; every process is stopped by PID.
"""

from __future__ import annotations

import asyncio
import math
import os
import re
import shutil
import subprocess
import threading
import time

import pytest

os.environ["MAVLINK20"] = "1"
from pymavlink.dialects.v20 import common as mavlink  # noqa: E402

from mavsdk_support import autopilot, until  # noqa: E402
from quadsto_sitl.procs import stop_process  # noqa: E402
from vehicle.launch import Peer, free_udp_port, launch_vehicle  # noqa: E402
from vehicle.telemetry import Home, _lat_lon  # noqa: E402

pytestmark = [pytest.mark.sitl, pytest.mark.slow]
HOME = Home()
MAVPROXY = shutil.which("mavproxy.py")
REALTIME = ("--clock", "realtime")


def latlon(north_m: float, east_m: float) -> tuple[float, float]:
    lat, lon = _lat_lon(HOME, north_m, east_m)
    return lat / 1e7, lon / 1e7


# ---------------------------------------------------------------------- MAVSDK
async def _mavsdk_mission(port: int) -> dict:
    from mavsdk.asyncio.plugins.mission import MissionAsync
    from mavsdk.asyncio.plugins.mission_raw import MissionRawAsync
    from mavsdk.plugins.mission import MissionError, MissionItem, MissionPlan
    from mavsdk.plugins.mission_raw import MissionItem as RawItem
    out: dict = {}
    async with autopilot(port) as system:
        items = []
        for i, (n, e, alt) in enumerate([(0, 0, 4), (8, 0, 5), (8, 8, 5), (0, 8, 4)]):
            lat, lon = latlon(n, e)
            items.append(MissionItem(lat, lon, alt, 2.0 + i, i % 2 == 1, math.nan, math.nan,
                                     MissionItem.CameraAction.NONE, math.nan, math.nan,
                                     0.5 + 0.25 * i, 90.0 * i, math.nan,
                                     MissionItem.VehicleAction.NONE))
        out["sent"] = items
        mission = MissionAsync(system)
        await mission.upload_mission(MissionPlan(items))
        out["got"] = (await mission.download_mission()).mission_items
        raw = MissionRawAsync(system)
        out["fence"] = await raw.download_geofence()
        out["rally"] = await raw.download_rallypoints()
        # an unsupported item (DO_SET_SERVO) is refused whole: the mission stays
        bad = [RawItem(0, 6, 16, 1, 1, 0, 0.5, 0, math.nan, *latlon_e7(1, 1), 5.0, 0),
               RawItem(1, 2, 183, 0, 1, 1, 1500, 0, 0, 0, 0, 0.0, 0)]
        try:
            await raw.upload_mission(bad)
            out["bad_upload"] = "accepted"
        except Exception as exc:  # MissionRawError(UNSUPPORTED)
            out["bad_upload"] = str(exc)
        out["after_bad"] = (await mission.download_mission()).mission_items
        try:
            await mission.upload_mission(MissionPlan([MissionItem(
                91.0, 8.5, 5, 2, False, math.nan, math.nan, MissionItem.CameraAction.NONE,
                math.nan, math.nan, 1.0, 0, math.nan, MissionItem.VehicleAction.NONE)]))
            out["out_of_range"] = "accepted"
        except MissionError as exc:
            out["out_of_range"] = str(exc)
    return out


def latlon_e7(n: float, e: float) -> tuple[int, int]:
    return _lat_lon(HOME, n, e)


def test_mavsdk_mission_upload_download_fence_rally_and_rejections():
    pytest.importorskip("mavsdk.asyncio")
    port = free_udp_port()
    with launch_vehicle(*REALTIME, gcs_target=port) as v:
        out = asyncio.run(asyncio.wait_for(_mavsdk_mission(port), 90))
        stats = v.stop()
    sent, got = out["sent"], out["got"]
    assert len(got) == 4
    for a, b in zip(sent, got):
        assert b.latitude_deg == pytest.approx(a.latitude_deg, abs=1e-7)
        assert b.longitude_deg == pytest.approx(a.longitude_deg, abs=1e-7)
        assert b.relative_altitude_m == pytest.approx(a.relative_altitude_m)
        assert b.speed_m_s == pytest.approx(a.speed_m_s)
        assert b.is_fly_through == a.is_fly_through
        assert b.acceptance_radius_m == pytest.approx(a.acceptance_radius_m)
        assert b.yaw_deg == pytest.approx(a.yaw_deg)
    assert out["fence"] == [] and out["rally"] == []
    assert "UNSUPPORTED" in out["bad_upload"].upper(), out["bad_upload"]
    assert len(out["after_bad"]) == 4  # the previous mission is untouched
    assert out["out_of_range"] != "accepted"
    c = stats["counters"]
    assert c["mission_accepted"] == 1 and c["mission_rejected"] == 2


# ---------------------------------------------------------------------- MAVProxy
WPL = """QGC WPL 110
0\t1\t3\t22\t0\t0\t0\tnan\t{lat0:.7f}\t{lon0:.7f}\t3.000000\t1
1\t0\t3\t16\t0\t1.0\t0\t0\t{lat1:.7f}\t{lon1:.7f}\t4.000000\t1
2\t0\t3\t178\t1\t3.0\t-1\t0\t0\t0\t0\t1
3\t0\t3\t19\t2.0\t0\t0\t0\t{lat2:.7f}\t{lon2:.7f}\t4.000000\t1
4\t0\t3\t20\t0\t0\t0\t0\t0\t0\t0\t1
"""


def _wpl(path) -> None:
    (lat0, lon0), (lat1, lon1), (lat2, lon2) = latlon(0, 0), latlon(6, 0), latlon(6, 6)
    path.write_text(WPL.format(lat0=lat0, lon0=lon0, lat1=lat1, lon1=lon1, lat2=lat2,
                               lon2=lon2))


@pytest.mark.skipif(MAVPROXY is None, reason="mavproxy.py not installed")
def test_mavproxy_wp_load_and_list(tmp_path):
    wpl = tmp_path / "mission.txt"
    _wpl(wpl)
    port = free_udp_port()
    with launch_vehicle(*REALTIME, gcs_target=port) as v:
        proc = subprocess.Popen(
            [MAVPROXY, f"--master=udpin:127.0.0.1:{port}", "--cmd=set param_ftp 0",
             "--streamrate=-1"],  # interactive: commands come on stdin
            cwd=tmp_path, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
            stdin=subprocess.PIPE, text=True)
        lines: list[str] = []
        reader = threading.Thread(target=lambda: lines.extend(proc.stdout), daemon=True)
        reader.start()

        def wait(pattern: str, timeout_s: float = 30.0) -> bool:
            end = time.monotonic() + timeout_s
            while time.monotonic() < end and proc.poll() is None:
                if re.search(pattern, "".join(lines)):
                    return True
                time.sleep(0.1)
            return False

        try:
            assert wait(r"Detected vehicle 1:1"), "".join(lines)
            proc.stdin.write(f"wp load {wpl}\n")
            proc.stdin.flush()
            assert wait(r"Sent all 5 waypoints|Loaded 5 waypoints in"), "".join(lines)
            proc.stdin.write("wp list\n")
            proc.stdin.flush()
            assert wait(r"Saved 5 waypoints to"), "".join(lines)
        finally:
            stop_process(proc)
            reader.join(10)
        stats = v.stop()
    text = "".join(lines)
    assert "fence breach" not in text.lower(), text
    # `wp list` printed the five items (command, frame) and saved them: equal to the file
    listed = re.findall(r"^(\d+) (\d+) -?[\d.]+ -?[\d.]+ -?[\d.]+ p1=", text, re.M)
    assert listed[-5:] == [("22", "3"), ("16", "3"), ("178", "3"), ("19", "3"), ("20", "3")], text
    sent = [ln.split("\t") for ln in wpl.read_text().splitlines()[1:]]
    saved = [ln.split("\t") for ln in (tmp_path / "way.txt").read_text().splitlines()[1:]]
    assert len(saved) == 5
    for a, b in zip(sent, saved):
        assert [int(x) for x in a[2:4]] == [int(x) for x in b[2:4]]  # frame, command
        assert [float(x) for x in a[4:11]] == pytest.approx([float(x) for x in b[4:11]],
                                                            abs=1e-6, nan_ok=True)
    assert stats["counters"]["mission_accepted"] == 1


# ---------------------------------------------------------------------- raw pymavlink
def _item(seq: int, north: float, east: float, alt: float = 5.0, cmd: int = 16):
    lat, lon = _lat_lon(HOME, north, east)
    return mavlink.MAVLink_mission_item_int_message(
        1, 1, seq, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, cmd, 0, 1, 0, 0, 0, math.nan,
        lat, lon, alt, 0)


def _upload(v, gcs, items, between=None):
    """Answer the vehicle's requests; returns the MISSION_ACK (or None)."""
    gcs.send_to(v.gcs_addr, mavlink.MAVLink_mission_count_message(1, 1, len(items), 0))
    for _ in range(len(items) + 5):
        m = gcs.recv(("MISSION_REQUEST_INT", "MISSION_ACK"), 3.0)
        if m is None or m.get_type() == "MISSION_ACK":
            return m
        if between is not None and m.seq == len(items) // 2:
            between()
        gcs.send_to(v.gcs_addr, items[m.seq])
    return None


def _download(v, gcs) -> list:
    gcs.send_to(v.gcs_addr, mavlink.MAVLink_mission_request_list_message(1, 1, 0))
    c = gcs.recv("MISSION_COUNT", 3.0)
    got = []
    for seq in range(c.count):
        gcs.send_to(v.gcs_addr, mavlink.MAVLink_mission_request_int_message(1, 1, seq, 0))
        got.append(gcs.recv("MISSION_ITEM_INT", 3.0, cond=lambda m, s=seq: m.seq == s))
    gcs.send_to(v.gcs_addr, mavlink.MAVLink_mission_ack_message(1, 1, 0, 0))
    return got


def test_bad_uploads_bounded_and_nothing_half_applied():
    with Peer() as gcs:
        with launch_vehicle(*REALTIME, gcs_target=gcs.port) as v:
            good = [_item(i, 5.0 * i, 0.0) for i in range(4)]
            assert _upload(v, gcs, good).type == mavlink.MAV_MISSION_ACCEPTED
            gcs.send_to(v.gcs_addr, mavlink.MAVLink_mission_count_message(1, 1, 10_000, 0))
            ack = gcs.recv("MISSION_ACK", 3.0)
            assert ack.type == mavlink.MAV_MISSION_NO_SPACE
            far = [_item(0, 1, 1), _item(1, 50_000.0, 0.0), _item(2, 1, 1)]
            assert _upload(v, gcs, far).type == mavlink.MAV_MISSION_INVALID_PARAM5_X
            low = [_item(0, 1, 1, alt=-3.0)]
            assert _upload(v, gcs, low).type == mavlink.MAV_MISSION_INVALID_PARAM7
            got = _download(v, gcs)
            assert [(m.x, m.y, m.z) for m in got] == [(g.x, g.y, g.z) for g in good]
            # a mode change in the middle of an upload: both take effect, neither half
            hold = (mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 4, 3)  # AUTO.LOITER (Hold)
            six = [_item(i, 0.0, 3.0 * i) for i in range(6)]
            ack = _upload(v, gcs, six, between=lambda: gcs.send_to(v.gcs_addr, mavlink.
                          MAVLink_command_long_message(1, 1, 176, 0, *hold, 0, 0, 0, 0)))
            assert ack.type == mavlink.MAV_MISSION_ACCEPTED
            mode_ack = gcs.seen_or_recv("COMMAND_ACK", 3.0, cond=lambda m: m.command == 176)
            assert mode_ack.result == mavlink.MAV_RESULT_ACCEPTED
            hb = gcs.recv("HEARTBEAT", 3.0, cond=lambda m: m.custom_mode == (4 << 16 | 3 << 24))
            assert hb is not None
            assert [(m.x, m.y) for m in _download(v, gcs)] == [(g.x, g.y) for g in six]
            texts = [m.text for m in gcs.received if m.get_type() == "STATUSTEXT"]
            assert any("Mission upload refused: 10000 items" in t for t in texts), texts
            assert any("Mission rejected: item 1: 50000 m north" in t for t in texts), texts
            assert any("Mission rejected: item 0: altitude -3" in t for t in texts), texts
            # the per-link MISSION_CURRENT stream says 6 items
            cur = gcs.recv("MISSION_CURRENT", 3.0)
            assert cur.total == 6 and cur.seq == 0
            assert cur.mission_state == mavlink.MISSION_STATE_NOT_STARTED
            # DO_SET_MISSION_CURRENT (MAVProxy's `wp set`): in range ACCEPTED, else DENIED
            for seq, result in ((3, 0), (6, mavlink.MAV_RESULT_DENIED), (-1, 0)):
                gcs.send_to(v.gcs_addr, mavlink.MAVLink_command_long_message(
                    1, 1, mavlink.MAV_CMD_DO_SET_MISSION_CURRENT, 0, seq, 0, 0, 0, 0, 0, 0))
                ack = gcs.recv("COMMAND_ACK", 3.0, cond=lambda m: m.command == 224)
                assert ack.result == result, (seq, ack.result)
            cur = gcs.recv("MISSION_CURRENT", 3.0)
            assert cur.seq == 3
            stats = v.stop()
    c = stats["counters"]
    assert c["mission_no_space"] == 1 and c["mission_rejected"] == 2
    assert c["mission_accepted"] == 2 and stats["mission"]["items"] == 6


# ---------------------------------------------------------------------- a mission flown
async def _mavsdk_mission_flight(port: int) -> dict:
    from mavsdk.asyncio.plugins.action import ActionAsync
    from mavsdk.asyncio.plugins.mission import MissionAsync
    from mavsdk.asyncio.plugins.param import ParamAsync
    from mavsdk.asyncio.plugins.telemetry import TelemetryAsync
    from mavsdk.plugins.mission import MissionItem, MissionPlan
    out: dict = {"modes": []}
    async with autopilot(port) as system:
        tel, action, mission = TelemetryAsync(system), ActionAsync(system), MissionAsync(system)
        param = ParamAsync(system)

        async def watch_modes():
            async for m in tel.subscribe_flight_mode():
                if not out["modes"] or out["modes"][-1] != m:
                    out["modes"].append(m)

        watcher = asyncio.ensure_future(watch_modes())
        await action.set_takeoff_altitude(3.0)
        await param.set_param_float("RTL_RETURN_ALT", 3.0)
        await param.set_param_float("COM_DISARM_LAND", 1.0)
        items = []
        for n, e in [(6, 0), (6, 6), (0, 6), (0, 0)]:
            lat, lon = latlon(n, e)
            items.append(MissionItem(lat, lon, 3.0, 3.0, False, math.nan, math.nan,
                                     MissionItem.CameraAction.NONE, math.nan, math.nan, 0.4,
                                     math.nan, math.nan, MissionItem.VehicleAction.NONE))
        await mission.upload_mission(MissionPlan(items))
        out["downloaded"] = len((await mission.download_mission()).mission_items)
        await action.arm()
        await action.takeoff()
        await until(tel.subscribe_position(), lambda p: p.relative_altitude_m > 2.8, 30)
        await mission.start_mission()
        progress = await until(mission.subscribe_mission_progress(),
                                lambda p: p.total == 4 and p.current == 4, 90)
        out["progress"] = (progress.current, progress.total)
        out["finished"] = await mission.is_mission_finished()
        await action.return_to_launch()
        await until(tel.subscribe_armed(), lambda a: not a, 60)
        out["landed"] = await until(tel.subscribe_position_velocity_ned(), lambda _: True, 5)
        watcher.cancel()
    return out


def test_mavsdk_mission_flown_every_item_reached_then_rtl():
    pytest.importorskip("mavsdk.asyncio")
    from mavsdk.plugins.telemetry import FlightMode
    port = free_udp_port()
    reached: list[int] = []
    done = threading.Event()

    def listen(peer: Peer) -> None:  # keep reading, so the socket buffer never overflows
        while not done.is_set():
            reached.extend(m.seq for m in peer.collect(0.2, "MISSION_ITEM_REACHED"))

    with Peer() as gcs:  # MAVSDK on the API link (14540+i); the GCS link gets broadcasts too
        th = threading.Thread(target=listen, args=(gcs,), daemon=True)
        th.start()
        try:
            with launch_vehicle(*REALTIME, gcs_target=gcs.port, offboard_target=port) as v:
                out = asyncio.run(asyncio.wait_for(_mavsdk_mission_flight(port), 240))
                stats = v.stop()
        finally:
            done.set()
            th.join(5)
    assert out["downloaded"] == 4 and out["progress"] == (4, 4) and out["finished"]
    # MAVSDK sends each waypoint with a speed as NAV_WAYPOINT + DO_CHANGE_SPEED: 8 items
    assert reached == list(range(8)), str(reached)
    assert FlightMode.MISSION in out["modes"] and FlightMode.RETURN_TO_LAUNCH in out["modes"]
    assert out["modes"].index(FlightMode.MISSION) < out["modes"].index(
        FlightMode.RETURN_TO_LAUNCH)
    landed = out["landed"].position
    assert math.hypot(landed.north_m, landed.east_m) < 0.3 and abs(landed.down_m) < 0.05
    assert not stats["armed"] and stats["failsafe"] is None
    assert stats["counters"].get("handler_error", 0) == 0

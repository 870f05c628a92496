"""MAVLink messages the vehicle sends, built from the core's state (no I/O here).

Values come from VehicleCore.telemetry() (NED/FRD, float32 already); the global position is a
flat-earth projection of the local NED position around a configurable home.
"""

from __future__ import annotations

import math
import os
import struct
from dataclasses import dataclass
from typing import TYPE_CHECKING

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import common as mavlink  # noqa: E402

from quadsto_sitl.battery import Battery  # noqa: E402

if TYPE_CHECKING:  # (annotations only: vehicle.field_ranges, which the core's parameter
    from .core import VehicleCore  # table uses, imports this module)

EARTH_RADIUS_M = 6378137.0
PX4_MAIN_OFFBOARD, PX4_MAIN_AUTO, PX4_SUB_AUTO_LAND = 6, 4, 6
FTP_OP_NAK, FTP_ERR_FILE_NOT_FOUND = 129, 10
# The PX4 release whose MAVLink behaviour the vehicle reproduces (QGroundControl asks for an
# upgrade below 1.4.1 and gates features on the version): 1.14.0, FIRMWARE_VERSION_TYPE_OFFICIAL.
FLIGHT_SW_VERSION = (1 << 24) | (14 << 16) | (0 << 8) | 255
# PX4's battery warning levels (BAT_LOW_THR, BAT_CRIT_THR, BAT_EMERGEN_THR), as fractions.
BAT_LOW, BAT_CRITICAL, BAT_EMERGENCY = 0.15, 0.07, 0.05
UINT16_MAX, INT16_MAX = 65535, 32767

SEVERITY = {"EMERGENCY": 0, "ALERT": 1, "CRITICAL": 2, "ERROR": 3, "WARNING": 4,
            "NOTICE": 5, "INFO": 6, "DEBUG": 7}

_SENSORS_FULL = (mavlink.MAV_SYS_STATUS_SENSOR_3D_GYRO | mavlink.MAV_SYS_STATUS_SENSOR_3D_ACCEL
                 | mavlink.MAV_SYS_STATUS_SENSOR_3D_MAG
                 | mavlink.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
                 | mavlink.MAV_SYS_STATUS_SENSOR_GPS | mavlink.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
                 | mavlink.MAV_SYS_STATUS_AHRS | mavlink.MAV_SYS_STATUS_PREARM_CHECK
                 | mavlink.MAV_SYS_STATUS_SENSOR_BATTERY)
# No geofence: neither present nor enabled. Its health bit stays 1, which in MAVLink means "no
# error" (MAVProxy announces "fence breach" when that bit reads 0).
_GEOFENCE = mavlink.MAV_SYS_STATUS_GEOFENCE


@dataclass(frozen=True)
class Home:
    """Flat-earth origin of the local NED frame."""

    lat_deg: float = 47.397742
    lon_deg: float = 8.545594
    alt_m: float = 488.0


def heartbeat(core: VehicleCore, custom_mode: int | None = None) -> mavlink.MAVLink_message:
    """HEARTBEAT with PX4's custom_mode (vehicle.modes); without one, the actuator-only view:
    AUTO.LAND in the failsafe lander, else OFFBOARD."""
    base = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    if core.armed:
        base |= mavlink.MAV_MODE_FLAG_SAFETY_ARMED
    if custom_mode is not None:
        custom = custom_mode
    elif core.failsafe == "land":
        custom = (PX4_MAIN_AUTO << 16) | (PX4_SUB_AUTO_LAND << 24)
    else:
        custom = PX4_MAIN_OFFBOARD << 16
    return mavlink.MAVLink_heartbeat_message(
        mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_PX4, base, custom,
        core.system_status, 3)


def attitude(core: VehicleCore) -> mavlink.MAVLink_message:
    t = core.telemetry()
    return mavlink.MAVLink_attitude_message(t.time_boot_ms, *t.attitude)


def local_position_ned(core: VehicleCore) -> mavlink.MAVLink_message:
    t = core.telemetry()
    return mavlink.MAVLink_local_position_ned_message(t.time_boot_ms, *t.local_ned)


def attitude_quaternion(core: VehicleCore) -> mavlink.MAVLink_message:
    t = core.telemetry()
    return mavlink.MAVLink_attitude_quaternion_message(t.time_boot_ms, *t.quaternion,
                                                       *t.attitude[3:6], [1.0, 0.0, 0.0, 0.0])


def _lat_lon(home: Home, north_m: float, east_m: float) -> tuple[int, int]:
    lat = home.lat_deg + math.degrees(north_m / EARTH_RADIUS_M)
    east_radius_m = EARTH_RADIUS_M * math.cos(math.radians(home.lat_deg))
    lon = home.lon_deg + math.degrees(east_m / east_radius_m)
    return _i32(lat * 1e7), _i32(lon * 1e7)


def ned_from_lat_lon(home: Home, lat_deg: float, lon_deg: float) -> tuple[float, float]:
    """(north, east) in m of a latitude/longitude: the inverse of the projection
    GLOBAL_POSITION_INT uses (flat earth around home)."""
    north_m = math.radians(lat_deg - home.lat_deg) * EARTH_RADIUS_M
    east_radius_m = EARTH_RADIUS_M * math.cos(math.radians(home.lat_deg))
    return north_m, math.radians(lon_deg - home.lon_deg) * east_radius_m


def _i16(v: float) -> int:
    """Rounded and saturated to int16; non-finite (a partial or diverged state) -> 0."""
    return 0 if not math.isfinite(v) else max(-32767, min(32767, int(round(v))))


def _i32(v: float) -> int:
    return 0 if not math.isfinite(v) else max(-2**31 + 1, min(2**31 - 1, int(round(v))))


FLT_MAX = 3.4028234663852886e38


def _f32(v: float) -> float:
    """A float field as MAVLink's float32 can carry it: beyond its range saturated to
    +-FLT_MAX (struct refuses to pack such a double), NaN and inf as they are."""
    v = float(v)
    if math.isfinite(v) and abs(v) > FLT_MAX:
        return math.copysign(FLT_MAX, v)
    return v


def global_position_int(core: VehicleCore, home: Home) -> mavlink.MAVLink_message:
    t = core.telemetry()
    x, y, z, vx, vy, vz = t.local_ned
    lat, lon = _lat_lon(home, x, y)
    hdg = _i32(math.degrees(t.attitude[2]) * 100) % 36000
    return mavlink.MAVLink_global_position_int_message(
        t.time_boot_ms, lat, lon, _i32((home.alt_m - z) * 1000), _i32(-z * 1000),
        _i16(vx * 100), _i16(vy * 100), _i16(vz * 100), hdg)


def home_position(core: VehicleCore, home: Home, offset_ned=(0.0, 0.0, 0.0)
                  ) -> mavlink.MAVLink_message:
    """HOME_POSITION: the local origin `home`, moved by `offset_ned` (m) after DO_SET_HOME."""
    n, e, d = (_f32(v) for v in offset_ned)  # (in the envelope: vehicle.field_ranges)
    lat, lon = _lat_lon(home, n, e)
    return mavlink.MAVLink_home_position_message(
        lat, lon, _i32((home.alt_m - d) * 1000), n, e, d, [1.0, 0.0, 0.0, 0.0],
        0.0, 0.0, 0.0, core.time_us)


def sys_status(core: VehicleCore, errors_comm: int, battery: Battery | None = None
               ) -> mavlink.MAVLink_message:
    present = _SENSORS_FULL
    if core.cfg.sensors == "partial":  # no rate gyro or velocity: attitude and position only
        present &= ~mavlink.MAV_SYS_STATUS_SENSOR_3D_GYRO
    if battery is None:
        present &= ~mavlink.MAV_SYS_STATUS_SENSOR_BATTERY
    enabled = present
    health = enabled | _GEOFENCE
    if core.failsafe is not None:
        health &= ~mavlink.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
    volt_mv, curr_ca, pct = UINT16_MAX, -1, -1
    if battery is not None:
        if battery.soc < BAT_LOW:
            health &= ~mavlink.MAV_SYS_STATUS_SENSOR_BATTERY
        volt_mv = _clamp_int(battery.voltage_v * 1000, 0, UINT16_MAX - 1)
        curr_ca = _clamp_int(battery.current_a * 100, 0, INT16_MAX)
        pct = battery.remaining_pct
    return mavlink.MAVLink_sys_status_message(
        present, enabled, health, 0, volt_mv, curr_ca, pct, 0, min(int(errors_comm), 65535), 0,
        0, 0, 0, 0, 0, 0)


def _clamp_int(v: float, lo: int, hi: int) -> int:
    return lo if not math.isfinite(v) else max(lo, min(hi, int(round(v))))


def battery_status(battery: Battery) -> mavlink.MAVLink_message:
    """BATTERY_STATUS as PX4 sends it: per-cell voltages (mV), current, consumption, state."""
    p = battery.params
    cell_mv = _clamp_int(battery.voltage_v / p.cells * 1000, 0, UINT16_MAX - 1)
    cells = [cell_mv] * min(p.cells, 10) + [UINT16_MAX] * (10 - min(p.cells, 10))
    ext = [cell_mv if i + 10 < p.cells else 0 for i in range(4)]
    soc = battery.soc
    state = (mavlink.MAV_BATTERY_CHARGE_STATE_OK if soc >= BAT_LOW else
             mavlink.MAV_BATTERY_CHARGE_STATE_LOW if soc >= BAT_CRITICAL else
             mavlink.MAV_BATTERY_CHARGE_STATE_CRITICAL if soc >= BAT_EMERGENCY else
             mavlink.MAV_BATTERY_CHARGE_STATE_EMERGENCY)
    remaining_s = battery.time_remaining_s
    return mavlink.MAVLink_battery_status_message(
        0, mavlink.MAV_BATTERY_FUNCTION_ALL, mavlink.MAV_BATTERY_TYPE_LIPO, INT16_MAX, cells,
        _clamp_int(battery.current_a * 100, 0, INT16_MAX),
        _clamp_int(battery.consumed_mah, 0, 2**31 - 1),
        _clamp_int(battery.energy_j / 100, 0, 2**31 - 1), battery.remaining_pct,
        _clamp_int(remaining_s, 0, 2**31 - 1) if math.isfinite(remaining_s) else 0, state, ext,
        0, 0)


def gps_raw_int(core: VehicleCore, home: Home) -> mavlink.MAVLink_message:
    """A perfect 3-D fix at the vehicle's position (velocity fields unknown with partial
    sensors); accuracies state what the simulation really gives: exact, within float32."""
    t = core.telemetry()
    x, y, z, vx, vy, _ = t.local_ned
    lat, lon = _lat_lon(home, x, y)
    speed = math.hypot(vx, vy)
    vel = _clamp_int(speed * 100, 0, UINT16_MAX - 1) if math.isfinite(speed) else UINT16_MAX
    cog = UINT16_MAX
    if math.isfinite(speed) and speed > 0.05:
        cog = _clamp_int(math.degrees(math.atan2(vy, vx)) % 360 * 100, 0, 35999)
    alt_mm = _i32((home.alt_m - z) * 1000)
    return mavlink.MAVLink_gps_raw_int_message(
        t.time_usec, mavlink.GPS_FIX_TYPE_3D_FIX, lat, lon, alt_mm, 100, 100, vel, cog, 10,
        alt_mm, 10, 10, 10 if vel != UINT16_MAX else 0, 0, 0)


def vfr_hud(core: VehicleCore, home: Home) -> mavlink.MAVLink_message:
    """Air speed = ground speed (no wind), heading 0-359 deg, throttle % of the thrust applied."""
    t = core.telemetry()
    _, _, z, vx, vy, vz = t.local_ned
    speed = math.hypot(vx, vy)
    speed = speed if math.isfinite(speed) else 0.0
    heading = _clamp_int(math.degrees(t.attitude[2]), -360, 720) % 360
    throttle = _clamp_int(float(core.applied_controls[3]) * 100, 0, 100)
    climb = -vz if math.isfinite(vz) else 0.0
    speed = _f32(speed)  # (the hypot of two float32 can exceed float32)
    return mavlink.MAVLink_vfr_hud_message(speed, speed, heading, throttle,
                                           _f32(home.alt_m - z), climb)


def landed_state(core: VehicleCore, mode: str = "", phase: str = "",
                 mission_item: int | None = None) -> int:
    """MAV_LANDED_STATE as PX4's land detector and navigator report it: ON_GROUND while on
    the ground, TAKEOFF while AUTO.TAKEOFF (or a mission's NAV_TAKEOFF) climbs, LANDING while
    AUTO.LAND, RTL's final phase, a mission's NAV_LAND descent or the failsafe lander descends,
    IN_AIR otherwise. ``mode``/``phase``: the flight mode's name and phase (vehicle.modes:
    "TAKEOFF", "LAND", "RTL" with phase "land"); in "MISSION", the executor's phase and the
    command of the item it flies (``mission_item``)."""
    if core.plant.on_ground:
        return mavlink.MAV_LANDED_STATE_ON_GROUND
    if not core.armed:
        return core.landed_state
    if core.failsafe == "land" or mode == "LAND" or (mode == "RTL" and phase == "land") or \
            (mode == "MISSION" and phase == "descend"):
        return mavlink.MAV_LANDED_STATE_LANDING
    if mode == "TAKEOFF" or (mode == "MISSION" and phase == "go"
                             and mission_item == mavlink.MAV_CMD_NAV_TAKEOFF):
        return mavlink.MAV_LANDED_STATE_TAKEOFF
    return mavlink.MAV_LANDED_STATE_IN_AIR


def extended_sys_state(core: VehicleCore, landed: int | None = None) -> mavlink.MAVLink_message:
    return mavlink.MAVLink_extended_sys_state_message(
        mavlink.MAV_VTOL_STATE_UNDEFINED, core.landed_state if landed is None else landed)


def actuator_control_target(core: VehicleCore) -> mavlink.MAVLink_message:
    return mavlink.MAVLink_actuator_control_target_message(
        core.applied_time_us, 0, [float(v) for v in core.applied_controls])


# Capability bit -> the message the vehicle must handle for it to be claimed.
CAPABILITY_MESSAGES = {
    mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_INT: "MISSION_REQUEST_INT",
    mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_FLOAT: "MISSION_ITEM",
    mavlink.MAV_PROTOCOL_CAPABILITY_COMMAND_INT: "COMMAND_INT",
    mavlink.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED: "SET_POSITION_TARGET_LOCAL_NED",
    mavlink.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_GLOBAL_INT:
        "SET_POSITION_TARGET_GLOBAL_INT",
    mavlink.MAV_PROTOCOL_CAPABILITY_SET_ATTITUDE_TARGET: "SET_ATTITUDE_TARGET",
}
BASE_CAPABILITIES = (mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2
                     | mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
                     | mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST)


def capabilities(handled) -> int:
    """AUTOPILOT_VERSION.capabilities: the base bits plus each bit whose message the vehicle
    really handles (``handled``: message type names), so the claim cannot run ahead of the
    code. MAVLink FTP (answered with a NAK) and fence/rally storage are not claimed."""
    caps = BASE_CAPABILITIES
    for bit, name in CAPABILITY_MESSAGES.items():
        if name in handled:
            caps |= bit
    return caps


def autopilot_version(sysid: int, caps: int | None = None) -> mavlink.MAVLink_message:
    if caps is None:
        caps = BASE_CAPABILITIES | mavlink.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
    return mavlink.MAVLink_autopilot_version_message(
        caps, FLIGHT_SW_VERSION, 0, 0, 0, [0] * 8, [0] * 8, [0] * 8, 0, 0, 0x5153_0000 + sysid,
        [0] * 18)


def statustexts(severity: str, text: str, chunk_id: int) -> list[mavlink.MAVLink_message]:
    """STATUSTEXT message(s); texts over 50 bytes are chunked (id = chunk_id, chunk_seq)."""
    sev = SEVERITY.get(severity.upper(), SEVERITY["INFO"])
    raw = text.encode("utf-8", "replace")
    if len(raw) <= 50:
        return [mavlink.MAVLink_statustext_message(sev, raw, 0, 0)]
    parts = [raw[i:i + 50] for i in range(0, len(raw), 50)][:256]
    if len(parts[-1]) == 50:
        parts.append(b"")
    return [mavlink.MAVLink_statustext_message(sev, p, chunk_id, i) for i, p in enumerate(parts)]


def param_value(name: str, value: float, count: int, index: int) -> mavlink.MAVLink_message:
    return mavlink.MAVLink_param_value_message(name.encode(), value,
                                               mavlink.MAV_PARAM_TYPE_REAL32, count, index)


def command_ack(command: int, result: int, msg) -> mavlink.MAVLink_message:
    return mavlink.MAVLink_command_ack_message(command, result, 0, 0, msg.get_srcSystem(),
                                               msg.get_srcComponent())


def ftp_nak(msg) -> mavlink.MAVLink_message:
    """Answer any MAVLink FTP request with NAK FileNotFound, so clients give up at once."""
    payload = bytes(msg.payload)
    seq, session, opcode = struct.unpack_from("<HBB", payload.ljust(4, b"\0"))
    body = struct.pack("<HBBBBBBI", (seq + 1) & 0xFFFF, session, FTP_OP_NAK, 1, opcode, 0, 0, 0)
    body += bytes([FTP_ERR_FILE_NOT_FOUND])
    return mavlink.MAVLink_file_transfer_protocol_message(
        0, msg.get_srcSystem(), msg.get_srcComponent(), list(body.ljust(251, b"\0")))


def message_interval(msgid: int, interval_us: int) -> mavlink.MAVLink_message:
    return mavlink.MAVLink_message_interval_message(msgid, interval_us)


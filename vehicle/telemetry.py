"""MAVLink messages the vehicle sends, built from the core's state (no I/O here).

Values come from VehicleCore.telemetry() (NED/FRD, float32 already); the global position is a
flat-earth projection of the local NED position around a configurable home.
"""

from __future__ import annotations

import math
import os
import struct
from dataclasses import dataclass

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import common as mavlink  # noqa: E402

from .core import VehicleCore  # noqa: E402

EARTH_RADIUS_M = 6378137.0
PX4_MAIN_OFFBOARD, PX4_MAIN_AUTO, PX4_SUB_AUTO_LAND = 6, 4, 6
FTP_OP_NAK, FTP_ERR_FILE_NOT_FOUND = 129, 10
FLIGHT_SW_VERSION = (0 << 24) | (1 << 16) | (0 << 8) | 255  # 0.1.0 release

SEVERITY = {"EMERGENCY": 0, "ALERT": 1, "CRITICAL": 2, "ERROR": 3, "WARNING": 4,
            "NOTICE": 5, "INFO": 6, "DEBUG": 7}

_SENSORS_FULL = (mavlink.MAV_SYS_STATUS_SENSOR_3D_GYRO | mavlink.MAV_SYS_STATUS_SENSOR_3D_ACCEL
                 | mavlink.MAV_SYS_STATUS_SENSOR_3D_MAG
                 | mavlink.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
                 | mavlink.MAV_SYS_STATUS_SENSOR_GPS | mavlink.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
                 | mavlink.MAV_SYS_STATUS_GEOFENCE | mavlink.MAV_SYS_STATUS_AHRS
                 | mavlink.MAV_SYS_STATUS_PREARM_CHECK)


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


def ned_from_global(home: Home, lat_deg: float, lon_deg: float, alt_amsl_m: float
                    ) -> tuple[float, float, float]:
    """Local NED (m) of a global point: the inverse of the flat-earth projection above."""
    north = math.radians(lat_deg - home.lat_deg) * EARTH_RADIUS_M
    east = math.radians(lon_deg - home.lon_deg) * EARTH_RADIUS_M * math.cos(
        math.radians(home.lat_deg))
    return north, east, home.alt_m - alt_amsl_m


def _i16(v: float) -> int:
    """Rounded and saturated to int16; non-finite (a partial or diverged state) -> 0."""
    return 0 if not math.isfinite(v) else max(-32767, min(32767, int(round(v))))


def _i32(v: float) -> int:
    return 0 if not math.isfinite(v) else max(-2**31 + 1, min(2**31 - 1, int(round(v))))


def global_position_int(core: VehicleCore, home: Home) -> mavlink.MAVLink_message:
    t = core.telemetry()
    x, y, z, vx, vy, vz = t.local_ned
    lat, lon = _lat_lon(home, x, y)
    hdg = _i32(math.degrees(t.attitude[2]) * 100) % 36000
    return mavlink.MAVLink_global_position_int_message(
        t.time_boot_ms, lat, lon, _i32((home.alt_m - z) * 1000), _i32(-z * 1000),
        _i16(vx * 100), _i16(vy * 100), _i16(vz * 100), hdg)


def home_position(core: VehicleCore, home: Home) -> mavlink.MAVLink_message:
    lat, lon = _lat_lon(home, 0.0, 0.0)
    return mavlink.MAVLink_home_position_message(
        lat, lon, int(round(home.alt_m * 1000)), 0.0, 0.0, 0.0, [1.0, 0.0, 0.0, 0.0],
        0.0, 0.0, 0.0, core.time_us)


def sys_status(core: VehicleCore, errors_comm: int) -> mavlink.MAVLink_message:
    present = _SENSORS_FULL
    if core.cfg.sensors == "partial":  # no rate gyro or velocity: attitude and position only
        present &= ~mavlink.MAV_SYS_STATUS_SENSOR_3D_GYRO
    enabled = present
    health = enabled
    if core.failsafe is not None:
        health &= ~mavlink.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
    return mavlink.MAVLink_sys_status_message(
        present, enabled, health, 0, 65535, -1, -1, 0, min(int(errors_comm), 65535), 0, 0, 0, 0,
        0, 0, 0)


def extended_sys_state(core: VehicleCore) -> mavlink.MAVLink_message:
    return mavlink.MAVLink_extended_sys_state_message(mavlink.MAV_VTOL_STATE_UNDEFINED,
                                                      core.landed_state)


def actuator_control_target(core: VehicleCore) -> mavlink.MAVLink_message:
    return mavlink.MAVLink_actuator_control_target_message(
        core.applied_time_us, 0, [float(v) for v in core.applied_controls])


def autopilot_version(sysid: int) -> mavlink.MAVLink_message:
    caps = (mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2 | mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
            | mavlink.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
            | mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST)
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

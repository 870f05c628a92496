"""The PX4-parity telemetry builders (vehicle/telemetry.py) from a real core, no sockets."""

from __future__ import annotations

import math

import pytest

from quadsto_sitl.battery import Battery, BatteryParams
from quadsto_sitl.params import Airframe
from vehicle.core import CoreConfig, VehicleCore
from vehicle.params_table import ParamTable, default_specs
from vehicle.telemetry import (FLIGHT_SW_VERSION, Home, autopilot_version, battery_status,
                               capabilities, gps_raw_int, mavlink, sys_status, vfr_hud)

AF = Airframe()
HOME = Home()
M = mavlink


def make(**kw) -> VehicleCore:
    cfg = CoreConfig(**kw)
    return VehicleCore(AF, cfg, ParamTable(default_specs(AF, 1, cfg.control_ms, cfg.physics_hz)))


def climbing_core() -> VehicleCore:
    c = make(initial_altitude_m=2.0)
    c.arm()
    for _ in range(50):
        c.submit_setpoint([0.0, 0.0, 0.0, 1.2 * AF.hover_thrust_n / AF.max_thrust_n])
        c.step()
    return c


def test_gps_raw_int_fix_position_and_velocity():
    c = climbing_core()
    g = gps_raw_int(c, HOME)
    t = c.telemetry()
    assert g.fix_type == M.GPS_FIX_TYPE_3D_FIX and g.satellites_visible == 10
    assert g.time_usec == t.time_usec
    assert (g.lat, g.lon) == (473977420, 85455940)
    assert g.alt == round((HOME.alt_m - t.local_ned[2]) * 1000) and g.alt > 490_000
    assert g.vel < 5 and g.cog == 65535  # straight up: no ground course
    m = g.pack(M.MAVLink(None, 1, 1))
    assert m  # packs: every field in range
    p = make(sensors="partial")
    gp = gps_raw_int(p, HOME)
    assert gp.vel == 65535 and gp.cog == 65535 and gp.vel_acc == 0


def test_vfr_hud_climb_throttle_heading():
    c = climbing_core()
    h = vfr_hud(c, HOME)
    t = c.telemetry()
    assert h.climb == pytest.approx(-t.local_ned[5]) and h.climb > 0
    assert h.throttle == round(100 * 1.2 * AF.hover_thrust_n / AF.max_thrust_n)
    assert h.alt == pytest.approx(HOME.alt_m - t.local_ned[2])
    assert h.heading == 0
    y = make(initial_yaw_rad=math.radians(-90))
    assert vfr_hud(y, HOME).heading == 270
    vfr_hud(make(sensors="partial"), HOME).pack(M.MAVLink(None, 1, 1))


def test_sys_status_battery_fields_and_no_geofence():
    c = make()
    b = Battery()
    b.step([3.4] * 4, 1.0)
    s = sys_status(c, 3, b)
    assert s.voltage_battery == round(b.voltage_v * 1000) and 16_000 < s.voltage_battery < 16_800
    assert s.current_battery == round(b.current_a * 100) and s.current_battery > 500
    assert s.battery_remaining == 100 and s.errors_comm == 3
    bat = M.MAV_SYS_STATUS_SENSOR_BATTERY
    assert s.onboard_control_sensors_present & bat and s.onboard_control_sensors_health & bat
    fence = M.MAV_SYS_STATUS_GEOFENCE
    assert not s.onboard_control_sensors_present & fence
    assert not s.onboard_control_sensors_enabled & fence
    assert s.onboard_control_sensors_health & fence  # "no error": MAVProxy shows no breach
    low = Battery(BatteryParams(capacity_mah=100))
    low.consumed_mah = 90.0
    s = sys_status(c, 0, low)
    assert s.battery_remaining == 10 and not s.onboard_control_sensors_health & bat
    s = sys_status(c, 0)  # no battery model: "unknown", as before
    assert (s.voltage_battery, s.current_battery, s.battery_remaining) == (65535, -1, -1)
    assert not s.onboard_control_sensors_present & bat


def test_battery_status_fields_and_charge_states():
    b = Battery()
    for _ in range(10):
        b.step([3.4] * 4, 0.1)
    m = battery_status(b)
    assert m.voltages[:4] == [round(b.voltage_v / 4 * 1000)] * 4 and m.voltages[4:] == [65535] * 6
    assert m.current_battery == round(b.current_a * 100)
    assert m.current_consumed == round(b.consumed_mah)
    assert m.energy_consumed == round(b.energy_j / 100)
    assert m.battery_remaining == 100 and m.charge_state == M.MAV_BATTERY_CHARGE_STATE_OK
    assert m.time_remaining == round(b.time_remaining_s) and m.type == M.MAV_BATTERY_TYPE_LIPO
    states = []
    for used in (86.0, 94.0, 96.0):
        b.consumed_mah = used / 100 * b.params.capacity_mah
        states.append(battery_status(b).charge_state)
    assert states == [M.MAV_BATTERY_CHARGE_STATE_LOW, M.MAV_BATTERY_CHARGE_STATE_CRITICAL,
                      M.MAV_BATTERY_CHARGE_STATE_EMERGENCY]
    assert battery_status(Battery()).time_remaining == 0  # nothing drawn yet: not provided
    battery_status(b).pack(M.MAVLink(None, 1, 1))


def test_autopilot_version_px4_1_14_and_honest_capabilities():
    v = autopilot_version(1, capabilities({"COMMAND_INT", "MISSION_REQUEST_INT"}))
    major, minor = v.flight_sw_version >> 24, (v.flight_sw_version >> 16) & 0xFF
    assert (major, minor) >= (1, 14) and v.flight_sw_version == FLIGHT_SW_VERSION
    caps = v.capabilities
    assert caps & M.MAV_PROTOCOL_CAPABILITY_MAVLINK2 and caps & M.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
    assert caps & M.MAV_PROTOCOL_CAPABILITY_MISSION_INT and caps & M.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
    for bit in (M.MAV_PROTOCOL_CAPABILITY_FTP, M.MAV_PROTOCOL_CAPABILITY_MISSION_FENCE,
                M.MAV_PROTOCOL_CAPABILITY_MISSION_RALLY, M.MAV_PROTOCOL_CAPABILITY_TERRAIN,
                M.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED,
                M.MAV_PROTOCOL_CAPABILITY_SET_ATTITUDE_TARGET):
        assert not caps & bit  # not handled: not claimed
    more = capabilities({"SET_POSITION_TARGET_LOCAL_NED", "SET_ATTITUDE_TARGET"})
    assert more & M.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
    assert not more & M.MAV_PROTOCOL_CAPABILITY_MISSION_INT


def test_landed_state_follows_the_flight_phase():
    from vehicle.telemetry import landed_state
    c = make()
    assert landed_state(c, "TAKEOFF") == M.MAV_LANDED_STATE_ON_GROUND
    c = climbing_core()  # armed, off the ground
    assert landed_state(c, "TAKEOFF") == M.MAV_LANDED_STATE_TAKEOFF
    assert landed_state(c, "HOLD") == M.MAV_LANDED_STATE_IN_AIR
    assert landed_state(c, "LAND", "descend") == M.MAV_LANDED_STATE_LANDING
    assert landed_state(c, "RTL", "return") == M.MAV_LANDED_STATE_IN_AIR
    assert landed_state(c, "RTL", "land") == M.MAV_LANDED_STATE_LANDING
    assert landed_state(c, "MISSION", "go", M.MAV_CMD_NAV_TAKEOFF) == M.MAV_LANDED_STATE_TAKEOFF
    assert landed_state(c, "MISSION", "go", M.MAV_CMD_NAV_WAYPOINT) == M.MAV_LANDED_STATE_IN_AIR
    assert landed_state(c, "MISSION", "descend", M.MAV_CMD_NAV_LAND) == \
        M.MAV_LANDED_STATE_LANDING
    c.failsafe = "land"
    assert landed_state(c, "OFFBOARD") == M.MAV_LANDED_STATE_LANDING

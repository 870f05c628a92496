"""A real MAVSDK client flies the vehicle's onboard autopilot (PX4 modes) in real time.

arm -> takeoff to set_takeoff_altitude(4) (within 0.2 m) -> in-air disarm denied ->
goto_location (within 0.3 m) -> offboard set_position_ned (within 0.3 m) -> set_velocity_ned
(the velocity within 0.1 m/s) -> offboard.stop (hold) -> RTL -> landed -> auto-disarmed, with
the flight mode MAVSDK reports at each step.
"""

from __future__ import annotations

import asyncio
import math

import pytest

from mavsdk_support import autopilot, until
from vehicle.launch import free_udp_port, launch_vehicle

pytest.importorskip("mavsdk.asyncio", reason="mavsdk not installed")
pytestmark = [pytest.mark.sitl, pytest.mark.slow]
EARTH_RADIUS_M = 6378137.0
HOME = (47.397742, 8.545594, 488.0)


async def _flight(port: int) -> dict:
    from mavsdk.asyncio.plugins.action import ActionAsync
    from mavsdk.asyncio.plugins.offboard import OffboardAsync
    from mavsdk.asyncio.plugins.param import ParamAsync
    from mavsdk.asyncio.plugins.telemetry import TelemetryAsync
    from mavsdk.plugins.offboard import PositionNedYaw, VelocityNedYaw
    from mavsdk.plugins.telemetry import FlightMode

    out: dict = {"modes": []}
    async with autopilot(port, 20) as system:
        tel, action = TelemetryAsync(system), ActionAsync(system)
        offboard, param = OffboardAsync(system), ParamAsync(system)

        async def mode_is(mode, timeout_s=10.0):
            m = await until(tel.subscribe_flight_mode(), lambda m: m == mode, timeout_s)
            out["modes"].append(m)

        async def ned():
            return (await until(tel.subscribe_position_velocity_ned(), lambda _: True, 5.0))

        await mode_is(FlightMode.HOLD)
        await action.set_takeoff_altitude(4.0)
        await param.set_param_float("RTL_RETURN_ALT", 4.0)
        await param.set_param_float("COM_DISARM_LAND", 1.0)
        await action.arm()
        await action.takeoff()
        await mode_is(FlightMode.TAKEOFF)
        await mode_is(FlightMode.HOLD, 20.0)  # takeoff complete
        await asyncio.sleep(1.0)
        out["takeoff_down_m"] = (await ned()).position.down_m
        try:
            await action.disarm()
            out["air_disarm"] = "ACCEPTED"
        except Exception as exc:  # ActionError
            out["air_disarm"] = str(exc)
        out["armed_after_denial"] = await until(tel.subscribe_armed(), lambda _: True, 5.0)
        # goto_location: 8 m north, 3 m east, 5 m above home (AMSL altitude).
        lat = HOME[0] + math.degrees(8.0 / EARTH_RADIUS_M)
        lon = HOME[1] + math.degrees(3.0 / (EARTH_RADIUS_M * math.cos(math.radians(HOME[0]))))
        await action.goto_location(lat, lon, HOME[2] + 5.0, 0.0)
        pv = await until(tel.subscribe_position_velocity_ned(),
                          lambda p: math.dist((p.position.north_m, p.position.east_m,
                                               p.position.down_m), (8.0, 3.0, -5.0)) < 0.3
                          and math.hypot(p.velocity.north_m_s, p.velocity.east_m_s) < 0.05, 30.0)
        out["goto"] = (pv.position.north_m, pv.position.east_m, pv.position.down_m)
        # Offboard: stream, then start; position target, then a velocity.
        await offboard.set_position_ned(PositionNedYaw(8.0, 3.0, -5.0, 0.0))
        await asyncio.sleep(0.5)
        await offboard.start()
        await mode_is(FlightMode.OFFBOARD)
        await offboard.set_position_ned(PositionNedYaw(4.0, 6.0, -4.0, 0.0))
        pv = await until(tel.subscribe_position_velocity_ned(),
                          lambda p: math.dist((p.position.north_m, p.position.east_m,
                                               p.position.down_m), (4.0, 6.0, -4.0)) < 0.3
                          and math.hypot(p.velocity.north_m_s, p.velocity.east_m_s) < 0.05, 30.0)
        out["offboard_position"] = (pv.position.north_m, pv.position.east_m, pv.position.down_m)
        await offboard.set_velocity_ned(VelocityNedYaw(-1.0, 0.5, 0.0, 0.0))
        pv = await until(tel.subscribe_position_velocity_ned(),
                          lambda p: math.dist((p.velocity.north_m_s, p.velocity.east_m_s,
                                               p.velocity.down_m_s), (-1.0, 0.5, 0.0)) < 0.1,
                          15.0)
        out["offboard_velocity"] = (pv.velocity.north_m_s, pv.velocity.east_m_s)
        await offboard.stop()
        await mode_is(FlightMode.HOLD)
        await action.return_to_launch()
        await mode_is(FlightMode.RETURN_TO_LAUNCH)
        await until(tel.subscribe_armed(), lambda a: not a, 60.0)
        out["landed"] = (await ned()).position
        out["final_mode"] = await until(tel.subscribe_flight_mode(), lambda _: True, 5.0)
    return out


def test_mavsdk_takeoff_goto_offboard_rtl_land_disarm():
    port = free_udp_port()
    with launch_vehicle(gcs_target=port, clock="realtime") as v:
        out = asyncio.run(asyncio.wait_for(_flight(port), 240))
        stats = v.stop()
    from mavsdk.plugins.telemetry import FlightMode
    assert out["takeoff_down_m"] == pytest.approx(-4.0, abs=0.2)
    assert "DENIED" in out["air_disarm"] and out["armed_after_denial"] is True
    assert math.dist(out["goto"], (8.0, 3.0, -5.0)) < 0.3
    assert math.dist(out["offboard_position"], (4.0, 6.0, -4.0)) < 0.3
    assert math.dist(out["offboard_velocity"], (-1.0, 0.5)) < 0.1
    assert out["modes"] == [FlightMode.HOLD, FlightMode.TAKEOFF, FlightMode.HOLD,
                            FlightMode.OFFBOARD, FlightMode.HOLD, FlightMode.RETURN_TO_LAUNCH]
    assert math.hypot(out["landed"].north_m, out["landed"].east_m) < 0.3  # at home
    assert abs(out["landed"].down_m) < 0.05 and out["final_mode"] == FlightMode.HOLD
    assert not stats["armed"] and stats["failsafe"] is None
    c = stats["counters"]
    assert c.get("setpoint_SET_POSITION_TARGET_LOCAL_NED", 0) > 20
    assert c.get("handler_error", 0) == 0 and c.get("setpoint_nonfinite", 0) == 0


async def _attitude_flight(port: int, hover: float) -> dict:
    from mavsdk.asyncio.plugins.action import ActionAsync
    from mavsdk.asyncio.plugins.offboard import OffboardAsync
    from mavsdk.asyncio.plugins.telemetry import TelemetryAsync
    from mavsdk.plugins.offboard import Attitude, AttitudeRate
    from mavsdk.plugins.telemetry import FlightMode

    out: dict = {}
    async with autopilot(port, 20) as system:
        tel, action, offboard = TelemetryAsync(system), ActionAsync(system), OffboardAsync(system)
        await action.set_takeoff_altitude(3.0)
        await action.arm()
        await action.takeoff()
        await until(tel.subscribe_flight_mode(), lambda m: m == FlightMode.TAKEOFF, 10)
        await until(tel.subscribe_flight_mode(), lambda m: m == FlightMode.HOLD, 20)
        thrust = hover / math.cos(math.radians(8.0))
        await offboard.set_attitude(Attitude(8.0, 0.0, 0.0, thrust))
        await asyncio.sleep(0.3)
        await offboard.start()
        await until(tel.subscribe_flight_mode(), lambda m: m == FlightMode.OFFBOARD, 10)
        att = await until(tel.subscribe_attitude_euler(),
                           lambda a: abs(a.roll_deg - 8.0) < 0.5 and abs(a.pitch_deg) < 0.5, 10)
        out["attitude"] = (att.roll_deg, att.pitch_deg)
        await offboard.set_attitude_rate(AttitudeRate(0.0, 0.0, 20.0, hover))
        rate = await until(tel.subscribe_attitude_angular_velocity_body(),
                            lambda r: abs(math.degrees(r.yaw_rad_s) - 20.0) < 1.0, 10)
        out["yaw_rate_deg_s"] = math.degrees(rate.yaw_rad_s)
        await offboard.stop()
        await until(tel.subscribe_flight_mode(), lambda m: m == FlightMode.HOLD, 10)
        await action.land()
        await until(tel.subscribe_armed(), lambda a: not a, 40)
    return out


def test_mavsdk_offboard_attitude_and_rates():
    from quadsto_sitl.params import Airframe
    af = Airframe()
    port = free_udp_port()
    with launch_vehicle(gcs_target=port, clock="realtime") as v:
        out = asyncio.run(asyncio.wait_for(_attitude_flight(port, af.hover_thrust_n /
                                                            af.max_thrust_n), 180))
        stats = v.stop()
    assert out["attitude"][0] == pytest.approx(8.0, abs=0.5)
    assert out["yaw_rate_deg_s"] == pytest.approx(20.0, abs=1.0)
    assert stats["counters"].get("setpoint_SET_ATTITUDE_TARGET", 0) > 10
    assert not stats["armed"]

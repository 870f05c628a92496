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

from vehicle.launch import free_udp_port, launch_vehicle

pytest.importorskip("mavsdk.asyncio", reason="mavsdk not installed")
pytestmark = [pytest.mark.sitl, pytest.mark.slow]
EARTH_RADIUS_M = 6378137.0
HOME = (47.397742, 8.545594, 488.0)


async def _until(agen, cond, timeout_s: float):
    """The first item of the async generator that satisfies cond, within timeout_s."""
    async def scan():
        async for item in agen:
            if cond(item):
                return item
    return await asyncio.wait_for(scan(), timeout_s)


async def _flight(port: int) -> dict:
    from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
    from mavsdk.asyncio.plugins.action import ActionAsync
    from mavsdk.asyncio.plugins.offboard import OffboardAsync
    from mavsdk.asyncio.plugins.param import ParamAsync
    from mavsdk.asyncio.plugins.telemetry import TelemetryAsync
    from mavsdk.plugins.offboard import PositionNedYaw, VelocityNedYaw
    from mavsdk.plugins.telemetry import FlightMode

    out: dict = {"modes": []}
    cfg = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
    async with Mavsdk(cfg) as sdk:
        await sdk.add_any_connection(f"udpin://127.0.0.1:{port}")
        system = await sdk.first_autopilot(timeout_s=20)
        tel, action = TelemetryAsync(system), ActionAsync(system)
        offboard, param = OffboardAsync(system), ParamAsync(system)

        async def mode_is(mode, timeout_s=10.0):
            m = await _until(tel.subscribe_flight_mode(), lambda m: m == mode, timeout_s)
            out["modes"].append(m)

        async def ned():
            return (await _until(tel.subscribe_position_velocity_ned(), lambda _: True, 5.0))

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
        out["armed_after_denial"] = await _until(tel.subscribe_armed(), lambda _: True, 5.0)
        # goto_location: 8 m north, 3 m east, 5 m above home (AMSL altitude).
        lat = HOME[0] + math.degrees(8.0 / EARTH_RADIUS_M)
        lon = HOME[1] + math.degrees(3.0 / (EARTH_RADIUS_M * math.cos(math.radians(HOME[0]))))
        await action.goto_location(lat, lon, HOME[2] + 5.0, 0.0)
        pv = await _until(tel.subscribe_position_velocity_ned(),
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
        pv = await _until(tel.subscribe_position_velocity_ned(),
                          lambda p: math.dist((p.position.north_m, p.position.east_m,
                                               p.position.down_m), (4.0, 6.0, -4.0)) < 0.3
                          and math.hypot(p.velocity.north_m_s, p.velocity.east_m_s) < 0.05, 30.0)
        out["offboard_position"] = (pv.position.north_m, pv.position.east_m, pv.position.down_m)
        await offboard.set_velocity_ned(VelocityNedYaw(-1.0, 0.5, 0.0, 0.0))
        pv = await _until(tel.subscribe_position_velocity_ned(),
                          lambda p: math.dist((p.velocity.north_m_s, p.velocity.east_m_s,
                                               p.velocity.down_m_s), (-1.0, 0.5, 0.0)) < 0.1,
                          15.0)
        out["offboard_velocity"] = (pv.velocity.north_m_s, pv.velocity.east_m_s)
        await offboard.stop()
        await mode_is(FlightMode.HOLD)
        await action.return_to_launch()
        await mode_is(FlightMode.RETURN_TO_LAUNCH)
        await _until(tel.subscribe_armed(), lambda a: not a, 60.0)
        out["landed"] = (await ned()).position
        out["final_mode"] = await _until(tel.subscribe_flight_mode(), lambda _: True, 5.0)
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

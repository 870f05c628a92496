"""MAVSDK flies quadsto-vehicle like a PX4 SITL: the README's example, run by the tests.

    quadsto-vehicle &                 # real time, PX4 SITL's ports
    python examples/mavsdk_fly.py     # MAVSDK on the API port 14540
"""
import argparse
import asyncio
import math

from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
from mavsdk.asyncio.plugins.action import ActionAsync
from mavsdk.asyncio.plugins.offboard import OffboardAsync
from mavsdk.asyncio.plugins.param import ParamAsync
from mavsdk.asyncio.plugins.telemetry import TelemetryAsync
from mavsdk.plugins.offboard import PositionNedYaw
from mavsdk.plugins.telemetry import FlightMode

HOME_LAT, HOME_LON, HOME_ALT = 47.397742, 8.545594, 488.0  # quadsto-vehicle's default home


async def until(stream, cond):
    async for item in stream:
        if cond(item):
            return item


async def main(port: int) -> None:
    cfg = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
    async with Mavsdk(cfg) as sdk:
        await sdk.add_any_connection(f"udpin://127.0.0.1:{port}")
        drone = await sdk.first_autopilot(timeout_s=20)
        tel, action = TelemetryAsync(drone), ActionAsync(drone)
        offboard, param = OffboardAsync(drone), ParamAsync(drone)
        await param.set_param_float("RTL_RETURN_ALT", 4.0)   # a short return (PX4: 60 m)
        await action.set_takeoff_altitude(4.0)                # MIS_TAKEOFF_ALT
        await action.arm()
        await action.takeoff()                                # AUTO.TAKEOFF, then Hold
        await until(tel.subscribe_flight_mode(), lambda m: m == FlightMode.TAKEOFF)
        await until(tel.subscribe_flight_mode(), lambda m: m == FlightMode.HOLD)
        print("took off, flight mode HOLD")
        north_lat = HOME_LAT + math.degrees(10.0 / 6378137.0)  # 10 m north
        await action.goto_location(north_lat, HOME_LON, HOME_ALT + 4.0, 0.0)
        await until(tel.subscribe_position_velocity_ned(),
                    lambda p: abs(p.position.north_m - 10.0) < 0.3)
        print("goto_location reached")
        await offboard.set_position_ned(PositionNedYaw(10.0, 5.0, -6.0, 90.0))
        await offboard.start()                                # OFFBOARD (setpoints stream)
        await until(tel.subscribe_position_velocity_ned(),
                    lambda p: math.dist((p.position.north_m, p.position.east_m,
                                         p.position.down_m), (10.0, 5.0, -6.0)) < 0.3)
        print("offboard position reached")
        await offboard.stop()                                 # back to Hold
        await action.return_to_launch()                       # AUTO.RTL: home, land
        await until(tel.subscribe_armed(), lambda armed: not armed)
        print("landed at home and auto-disarmed (COM_DISARM_LAND)")


if __name__ == "__main__":
    ap = argparse.ArgumentParser()
    ap.add_argument("--port", type=int, default=14540, help="UDP port MAVSDK listens on")
    asyncio.run(asyncio.wait_for(main(ap.parse_args().port), 180))

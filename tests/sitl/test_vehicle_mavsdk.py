"""MAVSDK (PyPI ``mavsdk``, optional) finds the vehicle as a PX4 autopilot and reads/commands it."""

from __future__ import annotations

import asyncio

import pytest

from vehicle.launch import free_udp_port, launch_vehicle

mavsdk = pytest.importorskip("mavsdk.asyncio", reason="mavsdk not installed")
pytestmark = [pytest.mark.sitl, pytest.mark.slow]


async def _session(port: int) -> dict:
    from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
    from mavsdk.asyncio.plugins.action import ActionAsync
    from mavsdk.asyncio.plugins.param import ParamAsync
    from mavsdk.asyncio.plugins.telemetry import TelemetryAsync
    out: dict = {}
    cfg = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
    async with Mavsdk(cfg) as sdk:
        await sdk.add_any_connection(f"udpin://127.0.0.1:{port}")
        system = await sdk.first_autopilot(timeout_s=15)
        tel = TelemetryAsync(system)
        for key, stream in (("attitude", tel.subscribe_attitude_euler),
                            ("pv", tel.subscribe_position_velocity_ned),
                            ("home", tel.subscribe_home), ("mode", tel.subscribe_flight_mode)):
            async for value in stream():  # the first value of each stream
                out[key] = value
                break
        out["thr_max"] = await ParamAsync(system).get_param_float("QS_THR_MAX_N")
        await ActionAsync(system).arm()
        async for armed in tel.subscribe_armed():
            if armed:
                out["armed"] = True
                break
        action = ActionAsync(system)
        try:  # 2 m up (the lockstep vehicle stands still): PX4 denies a plain disarm in the air
            await action.disarm()
            out["disarm"] = "ACCEPTED"
        except Exception as exc:  # mavsdk's ActionError
            out["disarm"] = str(exc)
        await action.kill()  # the forced disarm (21196)
    return out


def test_mavsdk_sees_attitude_position_home_mode_params_and_arms():
    port = free_udp_port()  # MAVSDK binds it (udpin); the vehicle sends its GCS link there
    with launch_vehicle("--initial-altitude-m", "2", gcs_target=port) as v:
        out = asyncio.run(asyncio.wait_for(_session(port), 60))
        stats = v.stop()
    assert out["attitude"].roll_deg == 0.0
    assert out["pv"].position.down_m == pytest.approx(-2.0)
    assert out["home"].latitude_deg == pytest.approx(47.397742)
    from mavsdk.plugins.telemetry import FlightMode
    assert out["mode"] == FlightMode.HOLD  # AUTO.LOITER at boot, as PX4 (was OFFBOARD)
    assert "DENIED" in out["disarm"], out["disarm"]
    assert out["thr_max"] == pytest.approx(32.0)
    assert out["armed"] is True
    assert stats["armed"] is False  # disarmed again through MAVSDK's action plugin (kill)

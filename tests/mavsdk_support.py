"""A MAVSDK 4.x ground station connected to one autopilot, for the SITL tests."""

from __future__ import annotations

import contextlib


@contextlib.asynccontextmanager
async def autopilot(port: int, timeout_s: float = 15.0):
    """Yield the first autopilot MAVSDK finds on ``udpin://127.0.0.1:port``."""
    from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
    cfg = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
    async with Mavsdk(cfg) as sdk:
        await sdk.add_any_connection(f"udpin://127.0.0.1:{port}")
        yield await sdk.first_autopilot(timeout_s=timeout_s)


async def until(agen, cond, timeout_s: float):
    """The first item of the async generator that satisfies cond, within timeout_s."""
    import asyncio

    async def scan():
        async for item in agen:
            if cond(item):
                return item
    return await asyncio.wait_for(scan(), timeout_s)

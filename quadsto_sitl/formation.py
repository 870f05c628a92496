"""Spawn offsets of a fleet and the homes they give (no I/O): shared by `quadsto-sitl fleet`
(quadsto_sitl.fleet_plan) and the multi-vehicle process (`quadsto-vehicle --instances N`).

Spawn offsets work as in PX4's multi-vehicle SITL: each vehicle's local NED frame has its
origin where it spawned (its home); the home of a vehicle is the fleet's home moved by its
offset with the vehicle's flat-earth projection (vehicle.telemetry).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from .errors import ConfigError

FORMATIONS = ("line", "grid", "circle")
EARTH_RADIUS_M = 6378137.0  # the vehicle's flat-earth projection (vehicle.telemetry)
MAX_VEHICLES = 64


@dataclass(frozen=True)
class FleetHome:
    """The fleet's origin (the default vehicle home)."""

    lat_deg: float = 47.397742
    lon_deg: float = 8.545594
    alt_m: float = 488.0


def offsets(n: int, formation: str, spacing_m: float, count_option: str = "--vehicles"
            ) -> list[tuple[float, float]]:
    """(north, east) spawn offsets in metres of n vehicles; vehicle 0 at the origin.

    line: along east, `spacing_m` apart. grid: rows of ceil(sqrt(n)) along east, rows going
    north. circle: n points on a circle through the origin whose neighbours are `spacing_m`
    apart (chord), centred north of the origin.
    """
    if formation not in FORMATIONS:
        raise ConfigError(f"formation must be one of {', '.join(FORMATIONS)}, got {formation!r}")
    if not 1 <= n <= MAX_VEHICLES:
        raise ConfigError(f"{count_option} must be 1..{MAX_VEHICLES}, got {n}")
    if not (math.isfinite(spacing_m) and spacing_m > 0):
        raise ConfigError(f"--spacing-m must be a finite number > 0, got {spacing_m}")
    if formation == "line" or n == 1:
        return [(0.0, i * spacing_m) for i in range(n)]
    if formation == "grid":
        cols = math.ceil(math.sqrt(n))
        return [((i // cols) * spacing_m, (i % cols) * spacing_m) for i in range(n)]
    radius = spacing_m / (2.0 * math.sin(math.pi / n))
    return [(radius - radius * math.cos(2 * math.pi * i / n), radius * math.sin(2 * math.pi * i / n))
            for i in range(n)]


def home_at(home: FleetHome, north_m: float, east_m: float) -> tuple[float, float, float]:
    """The home `north_m`, `east_m` away from the fleet's (inverse of the vehicle's projection)."""
    lat = home.lat_deg + math.degrees(north_m / EARTH_RADIUS_M)
    lon = home.lon_deg + math.degrees(east_m / (EARTH_RADIUS_M * math.cos(math.radians(home.lat_deg))))
    return (lat, lon, home.alt_m)


def home_arg(home: tuple[float, float, float]) -> str:
    """A home (lat deg, lon deg, alt m) as a ``--home LAT,LON,ALT`` value, 9 decimals: the
    fleet and the multi-vehicle process spawn a vehicle at the same floats this way."""
    return ",".join(f"{v:.9f}" for v in home)

"""What a fleet of N simulated vehicles is, before any process starts (no I/O here).

PX4 multi-instance SITL conventions: instance i has sysid 1+i, the vehicle binds the GCS link on
18570+i and the offboard link on 14580+i, its controller listens on 14540+i, every vehicle sends
its GCS link to the one ground station on 14550, and (ours) its Zenoh disturbance channel
listens on 7447+i under the name quad<sysid>. With ``ports="free"`` every port is left to the
kernel (tests, or several fleets on one machine).

Spawn offsets work as in PX4's multi-vehicle SITL: each vehicle's local NED frame has its
origin where it spawned (its home), so each daemon flies the same trajectory in its own local
frame and the fleet flies offset copies of it in the world; a ground station sees the offsets
in GLOBAL_POSITION_INT and HOME_POSITION. The home of a vehicle is the fleet's home moved by
its offset with the vehicle's flat-earth projection (vehicle.telemetry).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from .errors import ConfigError

FORMATIONS = ("line", "grid", "circle")
PORT_MODES = ("px4", "free")
EARTH_RADIUS_M = 6378137.0  # the vehicle's flat-earth projection (vehicle.telemetry)
MAX_VEHICLES = 64
GCS_PORT, OFFBOARD_PORT, VEHICLE_GCS_PORT, VEHICLE_OFFBOARD_PORT, ZENOH_PORT = (
    14550, 14540, 18570, 14580, 7447)


@dataclass(frozen=True)
class FleetHome:
    """The fleet's origin (the default vehicle home)."""

    lat_deg: float = 47.397742
    lon_deg: float = 8.545594
    alt_m: float = 488.0


@dataclass(frozen=True)
class Member:
    """One vehicle of the fleet and the addresses of its two processes (port 0 = free)."""

    instance: int
    north_m: float
    east_m: float
    home: tuple[float, float, float]       # lat deg, lon deg, alt m AMSL
    gcs_bind_port: int
    offboard_bind_port: int
    daemon_port: int
    zenoh_port: int                        # 0: the launcher picks a free TCP port

    @property
    def sysid(self) -> int:
        return 1 + self.instance

    @property
    def name(self) -> str:
        return f"quad{self.sysid}"


def offsets(n: int, formation: str, spacing_m: float) -> list[tuple[float, float]]:
    """(north, east) spawn offsets in metres of n vehicles; vehicle 0 at the origin.

    line: along east, `spacing_m` apart. grid: rows of ceil(sqrt(n)) along east, rows going
    north. circle: n points on a circle through the origin whose neighbours are `spacing_m`
    apart (chord), centred north of the origin.
    """
    if formation not in FORMATIONS:
        raise ConfigError(f"formation must be one of {', '.join(FORMATIONS)}, got {formation!r}")
    if not 1 <= n <= MAX_VEHICLES:
        raise ConfigError(f"--vehicles must be 1..{MAX_VEHICLES}, got {n}")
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


def plan(n: int, formation: str = "line", spacing_m: float = 5.0, ports: str = "px4",
         home: FleetHome = FleetHome()) -> list[Member]:
    """The n members of a fleet, PX4 multi-instance addressing (or free ports)."""
    if ports not in PORT_MODES:
        raise ConfigError(f"ports must be one of {', '.join(PORT_MODES)}, got {ports!r}")
    px4 = ports == "px4"
    return [Member(i, north, east, home_at(home, north, east),
                   gcs_bind_port=VEHICLE_GCS_PORT + i if px4 else 0,
                   offboard_bind_port=VEHICLE_OFFBOARD_PORT + i if px4 else 0,
                   daemon_port=OFFBOARD_PORT + i if px4 else 0,
                   zenoh_port=ZENOH_PORT + i if px4 else 0)
            for i, (north, east) in enumerate(offsets(n, formation, spacing_m))]


def disturbed(members: list[Member], target: str) -> list[Member]:
    """The members a disturbance goes to: "all", or one instance number."""
    if target == "all":
        return list(members)
    try:
        i = int(target)
    except ValueError:
        raise ConfigError(f"--disturb-vehicle must be 'all' or an instance number, got {target!r}") from None
    if not 0 <= i < len(members):
        raise ConfigError(f"--disturb-vehicle {i}: the fleet has instances 0..{len(members) - 1}")
    return [members[i]]


def summary_rows(members: list[Member], results: list[dict], control_ms: int,
                 fleet_wall_s: float) -> dict:
    """A row per vehicle and a fleet row from each daemon's --json summary (+ vehicle stats).

    `results[i]`: {"exit": int|None, "summary": dict, "vehicle_stats": dict|None,
    "disturbance": dict|None}. The fleet's aggregate rate is every vehicle's control steps over
    the longest flying phase (all fly at once), so it never overstates the throughput.
    """
    rows = []
    for m, r in zip(members, results):
        s = r.get("summary") or {}
        sim_s, wall_s = s.get("flight_sim_s"), s.get("flight_wall_s")
        steps = sim_s * 1000.0 / control_ms if sim_s is not None else None
        rt = (r.get("vehicle_stats") or {}).get("realtime") or {}
        rows.append({
            "instance": m.instance, "sysid": m.sysid, "north_m": round(m.north_m, 3),
            "east_m": round(m.east_m, 3), "exit": r.get("exit"),
            "ok": r.get("exit") == 0 and "position_rms_m" in s,
            "position_rms_m": s.get("position_rms_m"), "iae": s.get("iae"),
            "steps": steps, "flight_wall_s": wall_s,
            "steps_per_s": (steps / wall_s) if steps and wall_s else None,
            "real_time_factor": s.get("real_time_factor"),
            "overruns": rt.get("overruns"),
            "disturbance": (r.get("disturbance") or {}).get("event"),
            "error": s.get("error"),
        })
    walls = [r["flight_wall_s"] for r in rows if r["flight_wall_s"]]
    steps = [r["steps"] for r in rows if r["steps"]]
    rms = [r["position_rms_m"] for r in rows
           if r["position_rms_m"] is not None and math.isfinite(r["position_rms_m"])]
    overruns = [r["overruns"] for r in rows if r["overruns"] is not None]
    fleet = {"vehicles": len(rows), "ok": sum(r["ok"] for r in rows),
             "all_ok": all(r["ok"] for r in rows),
             "steps": sum(steps), "longest_flight_wall_s": max(walls) if walls else None,
             "aggregate_steps_per_s": (sum(steps) / max(walls)) if walls and steps else None,
             "position_rms_m_max": max(rms) if rms else None,
             "position_rms_m_mean": (sum(rms) / len(rms)) if rms else None,
             "overruns": sum(overruns) if overruns else None,
             "wall_s": fleet_wall_s}
    return {"vehicles": rows, "fleet": fleet}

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
from .formation import FORMATIONS, MAX_VEHICLES, FleetHome, home_at, offsets  # noqa: F401

PORT_MODES = ("px4", "free")
GCS_PORT, OFFBOARD_PORT, VEHICLE_GCS_PORT, VEHICLE_OFFBOARD_PORT, ZENOH_PORT = (
    14550, 14540, 18570, 14580, 7447)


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
            "steps": steps, "flight_wall_s": wall_s, "flight_cpu_s": s.get("flight_cpu_s"),
            "steps_per_s": (steps / wall_s) if steps and wall_s else None,
            "real_time_factor": s.get("real_time_factor"),
            "overruns": rt.get("overruns"),
            "period_dev_p99_us": rt.get("abs_dev_p99_us"),
            "disturbance": (r.get("disturbance") or {}).get("event"),
            "error": s.get("error"),
        })
    walls = [r["flight_wall_s"] for r in rows if r["flight_wall_s"]]
    steps = [r["steps"] for r in rows if r["steps"]]
    rms = [r["position_rms_m"] for r in rows
           if r["position_rms_m"] is not None and math.isfinite(r["position_rms_m"])]
    overruns = [r["overruns"] for r in rows if r["overruns"] is not None]
    cpus = [r["flight_cpu_s"] for r in rows if r["flight_cpu_s"] is not None]
    fleet = {"vehicles": len(rows), "ok": sum(r["ok"] for r in rows),
             "all_ok": all(r["ok"] for r in rows),
             "steps": sum(steps), "longest_flight_wall_s": max(walls) if walls else None,
             "aggregate_steps_per_s": (sum(steps) / max(walls)) if walls and steps else None,
             "position_rms_m_max": max(rms) if rms else None,
             "position_rms_m_mean": (sum(rms) / len(rms)) if rms else None,
             "overruns": sum(overruns) if overruns else None,
             "daemon_cpu_us_per_step": (sum(cpus) / sum(steps) * 1e6
                                        if steps and len(cpus) == len(rows) else None),
             "period_dev_p99_us_max": max((r["period_dev_p99_us"] for r in rows
                                           if r["period_dev_p99_us"] is not None), default=None),
             "wall_s": fleet_wall_s}
    return {"vehicles": rows, "fleet": fleet}

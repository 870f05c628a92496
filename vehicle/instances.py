"""``quadsto-vehicle --instances N``: the options of N vehicles hosted by one process (no I/O).

Instance j of the host is PX4 SITL instance ``--instance + j``: sysid, default ports, Zenoh
endpoint and name exactly as N separate ``quadsto-vehicle --instance i`` would have them, and a
spawn offset from ``--formation``/``--spacing-m`` (as ``quadsto-sitl fleet``: the home is
``--home`` moved by the offset, quadsto_sitl.formation; or N homes separated by ';'). An
option each vehicle needs its own value of takes one value per instance, comma-separated; one
value alone is refused where the vehicles would share it (a port, a controller, a file),
except port 0 (each binds a free one).
"""

from __future__ import annotations

import argparse

from quadsto_sitl.errors import ConfigError
from quadsto_sitl.formation import FORMATIONS, FleetHome, home_at, home_arg, offsets

MAX_INSTANCE = 254  # sysid 1 + instance <= 255
# options with one value per instance; binds may be one value with port 0 (a free port each)
PER_INSTANCE = ("gcs_bind", "offboard_bind", "offboard_target", "zenoh_endpoint",
                "vehicle_name", "tlog", "stats_file")
BINDS = ("gcs_bind", "offboard_bind")
SHARED = ("gcs_target",)  # one value for all (the one ground station) or one per instance
DEFAULT_FORMATION, DEFAULT_SPACING_M = "line", 5.0


def add_instance_options(add) -> None:
    """The host's options, for vehicle.cli's parser."""
    add("--instances", type=int, metavar="N",
        help="host N vehicles in this one process (instances --instance .. --instance+N-1, "
        "one event loop): per-vehicle options then take N comma-separated values")
    add("--formation", choices=FORMATIONS, default=None,
        help=f"with --instances: spawn offsets (default {DEFAULT_FORMATION}, as quadsto-sitl fleet)")
    add("--spacing-m", type=float, default=None,
        help=f"with --instances: neighbour distance (m, default {DEFAULT_SPACING_M:g})")


def _opt(name: str) -> str:
    return "--" + name.replace("_", "-")


def _values(name: str, value: str | None, n: int) -> list:
    """`value` of option `name` split into one value per instance (None: each its default)."""
    if value is None:
        return [None] * n
    parts = [v.strip() for v in str(value).split(",")] if n > 1 else [value]
    if len(parts) == n:
        return parts
    if len(parts) == 1 and name in SHARED:
        return parts * n
    if len(parts) == 1 and name in BINDS and value.rpartition(":")[2] == "0":
        return parts * n  # port 0: every instance binds a free port of its own
    if len(parts) == 1:
        raise ConfigError(f"conflicting options: {_opt(name)} {value} would be shared by the {n} "
                          f"instances; give {n} comma-separated values, one per instance")
    raise ConfigError(f"{_opt(name)}: {len(parts)} values for {n} instances")


def _home(text: str | None) -> tuple[float, float, float] | None:
    if text is None:
        return None
    try:
        lat, lon, alt = (float(v) for v in text.split(","))
    except ValueError:
        raise ConfigError(f"--home {text!r}: expected LAT,LON,ALT") from None
    return lat, lon, alt


def split_instances(ns: argparse.Namespace, default_home) -> list[argparse.Namespace]:
    """One Namespace per hosted instance (ConfigError if the options cannot be split);
    [ns] itself without --instances. `default_home`: the vehicle's Home when --home is absent."""
    n = ns.instances
    if n is None:
        if ns.formation is not None or ns.spacing_m is not None:
            raise ConfigError("conflicting options: --formation/--spacing-m need --instances N")
        return [ns]
    if n < 1:
        raise ConfigError(f"--instances must be >= 1, got {n}")
    last = ns.instance + n - 1
    if last > MAX_INSTANCE:
        raise ConfigError(f"--instances {n} from --instance {ns.instance}: instances up to "
                          f"{last} exceed {MAX_INSTANCE} (sysid 1..255)")
    values = {name: _values(name, getattr(ns, name), n) for name in PER_INSTANCE + SHARED}
    values["home"] = _homes(ns, n, default_home)
    return [argparse.Namespace(**dict(vars(ns), instance=ns.instance + j,
                                      **{k: v[j] for k, v in values.items()}))
            for j in range(n)]


def _homes(ns: argparse.Namespace, n: int, default_home) -> list[str | None]:
    """Each instance's --home: N given, separated by ';' (the fleet's own plan), or --home
    moved by each spawn offset of --formation/--spacing-m."""
    if ns.home is not None and ";" in ns.home:
        if ns.formation is not None or ns.spacing_m is not None:
            raise ConfigError("conflicting options: --home with one home per instance and "
                              "--formation/--spacing-m")
        homes = [h.strip() for h in ns.home.split(";")]
        if len(homes) != n:
            raise ConfigError(f"--home: {len(homes)} homes for {n} instances")
        return homes
    offs = offsets(n, ns.formation or DEFAULT_FORMATION,
                   DEFAULT_SPACING_M if ns.spacing_m is None else ns.spacing_m, "--instances")
    base = _home(ns.home) or (default_home.lat_deg, default_home.lon_deg, default_home.alt_m)
    return [ns.home if (north_m, east_m) == (0.0, 0.0)  # the origin keeps --home as given
            else home_arg(home_at(FleetHome(*base), north_m, east_m)) for north_m, east_m in offs]


def check_addresses(cfgs: list) -> None:
    """ConfigError if two hosted vehicles would bind the same UDP port, one would send its
    offboard link to another's socket or share its controller, or two share a Zenoh endpoint
    or name. `cfgs`: VehicleConfig of each instance."""
    if len(cfgs) < 2:
        return
    binds: dict[int, str] = {}
    for c in cfgs:
        gb, _, ob, _ = c.resolved()
        for what, (_, port) in (("GCS", gb), ("offboard", ob)):
            if port == 0:
                continue
            mine = f"instance {c.instance}'s {what} bind"
            if port in binds:
                raise ConfigError(f"--instances {len(cfgs)}: {mine} and {binds[port]} are both "
                                  f"UDP port {port}; give the ports")
            binds[port] = mine
    targets: dict[tuple, int] = {}
    for c in cfgs:
        target = c.resolved()[3]
        if target[1] in binds:
            raise ConfigError(f"--instances {len(cfgs)}: instance {c.instance}'s controller port "
                              f"{target[1]} is {binds[target[1]]} port (PX4's ports 14540+i "
                              f"reach 14580 past 40 instances); give --offboard-target")
        if target in targets:
            raise ConfigError(f"--instances {len(cfgs)}: instances {targets[target]} and "
                              f"{c.instance} would share the controller {target[0]}:{target[1]}")
        targets[target] = c.instance
    zen = [c for c in cfgs if c.zenoh]
    for label, key in (("Zenoh endpoint", lambda c: c.zenoh_listen_endpoint()),
                       ("vehicle name", lambda c: c.zenoh_name)):
        seen: dict = {}
        for c in zen:
            k = key(c)
            if k is not None and k in seen:
                raise ConfigError(f"--instances {len(cfgs)}: instances {seen[k]} and "
                                  f"{c.instance} would share the {label} {k}")
            seen[k] = c.instance

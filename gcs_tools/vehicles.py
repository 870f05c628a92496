"""`quadsto-gcs vehicles`: the vehicles alive, by Zenoh liveliness and by MAVLink HEARTBEAT.

Zenoh: each vehicle holds the liveliness token quadsto/<v>/alive on its own endpoint (instance
N listens on tcp/127.0.0.1:(7447+N)) and quadsto/<v>/alive/<its session id>; every endpoint
given with --zenoh-endpoint, else those the --zenoh-config file names, else those of instances
0..--max-instance, is asked in turn (a closed port answers at once). A token without one
session id behind it is listed with a warning (with the shipped access control only the
vehicle can declare one; on an open network anyone can).
MAVLink: HEARTBEATs from autopilots heard on --connect (default udpin:0.0.0.0:14550, where
every instance sends its ground-station link) for --listen-s. A port another ground station
holds is reported, not fatal. `disturb` and `monitor` use `zenoh_alive` in their errors.
"""

from __future__ import annotations

import argparse
import sys
import time
from dataclasses import dataclass

from quadsto_sitl.cli_vocab import (check_instance, check_mavlink_connect, check_zenoh_endpoint,
                                    open_error, zenoh_endpoint_for)
from quadsto_sitl.jsonout import dumps

CLI_DESCRIPTION = __doc__.rsplit(" `disturb` and", 1)[0]

__all__ = ["zenoh_alive", "mavlink_heartbeats", "add_arguments", "run", "alive_hint"]

EXIT_OK, EXIT_USAGE, EXIT_NONE = 0, 2, 3


@dataclass(frozen=True)
class AliveVehicle:
    """A vehicle's liveliness token seen through `endpoint`, and the session ids it claims."""
    name: str
    endpoint: str
    zenoh_ids: tuple[str, ...]

    @property
    def warning(self) -> str | None:
        """Why this token may not be a genuine vehicle (None when one session claims it)."""
        if len(self.zenoh_ids) == 1:
            return None
        if not self.zenoh_ids:
            return "advertises no Zenoh session id (not a quadsto vehicle, or forged)"
        return f"claimed by {len(self.zenoh_ids)} Zenoh sessions (one is an impostor)"


def zenoh_alive(endpoints: list[str], timeout_s: float = 1.0,
                config_path: str | None = None) -> list[AliveVehicle]:
    """The vehicle tokens visible through each endpoint (errors skipped).

    With `config_path`, each session is that file's (credentials, TLS) connecting to one
    endpoint and listening nowhere (a peer config must not take the vehicle's port).
    """
    import zenoh

    from vehicle.zenoh_channel import make_config
    from vehicle.zenoh_identity import alive_tokens
    found: list[AliveVehicle] = []
    for ep in endpoints:
        try:
            session = zenoh.open(make_config(mode="client", connect=[ep], config_path=config_path,
                                             listen=None if config_path is None else []))
        except Exception:
            continue  # nothing listens there, or it refused us
        try:
            for name, ids in alive_tokens(session, timeout_s).items():
                found.append(AliveVehicle(name, ep, tuple(ids)))
        except Exception:
            pass
        finally:
            session.close()
    return found


def config_endpoints(config_path: str) -> list[str]:
    """The endpoints a --zenoh-config file names: its connect ones, else its listen ones."""
    from vehicle.zenoh_channel import endpoints_of, make_config
    cfg = make_config(config_path=config_path)
    # a listen port 0 (Zenoh's default for a peer) names no place to ask
    return endpoints_of(cfg, "connect") or [e for e in endpoints_of(cfg, "listen")
                                            if not e.endswith(":0")]


def alive_hint(endpoints: list[str], wanted: str | None = None) -> str:
    """'; alive: quad10 at tcp/...' (or how to find one) for a 'no vehicle' message."""
    alive = zenoh_alive(endpoints, timeout_s=0.5)
    if not alive:
        span = endpoints[0] if len(endpoints) == 1 else f"{endpoints[0]} .. {endpoints[-1]}"
        return f"; no vehicle is alive on {span} (quadsto-gcs vehicles lists them)"
    listed = ", ".join(f"{v.name} at {v.endpoint}" for v in alive)
    return f"; alive: {listed}" + ("" if wanted is None else
                                   " (choose with --vehicle-name and --zenoh-endpoint, or "
                                   "--instance)")


def mavlink_heartbeats(connect: str, listen_s: float) -> tuple[dict, str | None]:
    """({sysid: info} of autopilots heard on `connect` within listen_s, error or None)."""
    from pymavlink import mavutil
    try:
        conn = mavutil.mavlink_connection(connect, dialect="common")
    except Exception as exc:
        return {}, open_error(connect, exc)
    seen: dict[int, dict] = {}
    deadline = time.monotonic() + listen_s
    try:
        while (left := deadline - time.monotonic()) > 0:
            m = conn.recv_match(type="HEARTBEAT", blocking=True, timeout=min(left, 0.2))
            if m is None or m.get_srcComponent() != 1 or m.type == mavutil.mavlink.MAV_TYPE_GCS:
                continue  # autopilots only
            addr = getattr(conn, "last_address", None)
            seen[m.get_srcSystem()] = {
                "sysid": m.get_srcSystem(), "type": mavutil.mavlink.enums["MAV_TYPE"][m.type].name,
                "armed": bool(m.base_mode & mavutil.mavlink.MAV_MODE_FLAG_SAFETY_ARMED),
                "status": mavutil.mavlink.enums["MAV_STATE"][m.system_status].name,
                "address": f"{addr[0]}:{addr[1]}" if addr else None}
    finally:
        conn.close()
    return seen, None


# ---------------------------------------------------------------------------- CLI

def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--zenoh-endpoint", action="append", default=None, metavar="ENDPOINT",
                   help="Zenoh endpoint to ask (repeatable; default --zenoh-config's, else "
                        "those of instances 0..--max-instance)")
    p.add_argument("--zenoh-config", default=None, metavar="JSON5",
                   help="Zenoh JSON5 config for the sessions (credentials, TLS); its connect "
                        "(else listen) endpoints are asked unless --zenoh-endpoint is given")
    p.add_argument("--max-instance", type=int, default=15,
                   help="highest instance whose default endpoint is asked (default 15)")
    p.add_argument("--connect", default="udpin:0.0.0.0:14550", metavar="ADDR",
                   help="where to hear MAVLink HEARTBEATs (default udpin:0.0.0.0:14550; "
                        "'none' skips MAVLink)")
    p.add_argument("--listen-s", type=float, default=2.0,
                   help="how long to listen for HEARTBEATs (default 2 s; they come at 1 Hz)")
    p.add_argument("--timeout-s", type=float, default=1.0,
                   help="liveliness query timeout per endpoint (default 1 s)")
    p.add_argument("--json", action="store_true", help="print the list as JSON")


def _validate(args) -> str | None:
    try:
        for ep in args.zenoh_endpoint or ():
            check_zenoh_endpoint(ep)
        check_instance(args.max_instance)
    except ValueError as exc:
        return str(exc)
    for name in ("listen_s", "timeout_s"):
        v = getattr(args, name)
        if not v > 0 or v != v or v == float("inf"):
            return f"--{name.replace('_', '-')} must be > 0, got {v}"
    if args.connect != "none":
        try:
            check_mavlink_connect(args.connect)
        except ValueError as exc:
            return str(exc)
    return None


def run(args) -> int:
    err = _validate(args)
    if err:
        print(f"quadsto-gcs vehicles: {err}", file=sys.stderr)
        return EXIT_USAGE
    endpoints = _endpoints(args)
    if isinstance(endpoints, str):
        print(f"quadsto-gcs vehicles: {endpoints}", file=sys.stderr)
        return EXIT_USAGE
    alive = zenoh_alive(endpoints, args.timeout_s, args.zenoh_config)
    hbs, mav_err = ({}, None) if args.connect == "none" else \
        mavlink_heartbeats(args.connect, args.listen_s)
    rows: dict[str, dict] = {}
    for v in alive:
        rows[v.name] = {"name": v.name, "zenoh": v.endpoint,
                        "zenoh_id": v.zenoh_ids[0] if len(v.zenoh_ids) == 1 else None,
                        "mavlink": None}
        if v.warning:
            rows[v.name]["warning"] = v.warning
    for sysid, info in sorted(hbs.items()):
        name = f"quad{sysid}"  # the vehicles' naming convention (--vehicle-name may differ)
        rows.setdefault(name, {"name": name, "zenoh": None, "zenoh_id": None})["mavlink"] = info
    out = sorted(rows.values(), key=lambda r: r["name"])
    if args.json:
        print(dumps({"vehicles": out, "mavlink_error": mav_err,
                     "zenoh_endpoints_asked": len(endpoints)}))
    else:
        _print(out, mav_err)
    return EXIT_OK if out else EXIT_NONE


def _endpoints(args) -> list[str] | str:
    """--zenoh-endpoint's, else the --zenoh-config file's, else the default instances' (or why
    not, as a message)."""
    if args.zenoh_endpoint:
        return list(args.zenoh_endpoint)
    if args.zenoh_config is None:
        return [zenoh_endpoint_for(i) for i in range(args.max_instance + 1)]
    from vehicle.zenoh_channel import ChannelError
    try:
        eps = config_endpoints(args.zenoh_config)
    except ChannelError as exc:
        return str(exc)
    return eps or (f"--zenoh-config {args.zenoh_config} names no connect or listen endpoint "
                   f"(give one with --zenoh-endpoint)")


def _print(rows: list[dict], mav_err: str | None) -> None:
    from rich.console import Console
    from rich.table import Table
    t = Table(title=f"{len(rows)} vehicle(s) alive")
    for col in ("name", "Zenoh endpoint", "sysid", "type", "armed", "status", "MAVLink from"):
        t.add_column(col)
    for r in rows:
        m = r.get("mavlink") or {}
        name = r["name"] + (f" ({r['warning']})" if r.get("warning") else "")
        t.add_row(name, r.get("zenoh") or "-", str(m.get("sysid", "-")),
                  m.get("type", "-").replace("MAV_TYPE_", ""), str(m.get("armed", "-")),
                  m.get("status", "-").replace("MAV_STATE_", ""), m.get("address") or "-")
    con = Console()
    con.print(t)
    if mav_err:
        con.print(f"MAVLink: {mav_err}")

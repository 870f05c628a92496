"""`quadsto-sitl fleet`: N vehicles and N offboard daemons flying offset copies of a trajectory.

One `quadsto-vehicle` per instance with PX4 multi-instance addressing (sysid, ports, Zenoh
endpoint and spawn offset from quadsto_sitl.fleet_plan), one `quadsto-sitl offboard` per
vehicle, bound to its sysid. Every vehicle sends its GCS link to one ground station (default
127.0.0.1:14550: QGroundControl or MAVProxy there see all N systems). A disturbance document
can go to one vehicle or all, over each one's Zenoh channel, before the daemons arm. At the
end: a row per vehicle (offset, exit, position RMS, steps/s, overruns in real time) and a fleet
row (aggregate control steps/s). Every process is started here and stopped by its PID.

    quadsto-sitl fleet --vehicles 4 --formation grid --duration-s 10 [--realtime] [--json]
"""

from __future__ import annotations

import json
import os
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

from .errors import ConfigError
from .jsonout import dumps
from .formation import home_arg
from .fleet_plan import FORMATIONS, PORT_MODES, Member, disturbed, plan, summary_rows

EXIT_OK, EXIT_FAILED = 0, 1


def add_fleet_parser(subparsers) -> None:
    p = subparsers.add_parser("fleet", help="fly N vehicles + N offboard daemons (PX4 "
                                            "multi-instance ports), one GCS sees them all")
    p.add_argument("--vehicles", type=int, default=2, metavar="N", help="fleet size (default 2)")
    p.add_argument("--formation", choices=FORMATIONS, default="line", help="spawn offsets")
    p.add_argument("--spacing-m", type=float, default=5.0, help="neighbour distance (m)")
    p.add_argument("--duration-s", type=float, default=15.0, help="trajectory length (s)")
    p.add_argument("--trajectory", default="helix", help="helix (default), hover or figure8")
    p.add_argument("--realtime", action="store_true", help="vehicles paced to the wall clock")
    p.add_argument("--one-process", action="store_true",
                   help="all N vehicles in one quadsto-vehicle --instances N process (one event "
                   "loop; the same ports, sysids, Zenoh endpoints and offsets), not one each")
    p.add_argument("--vehicles-per-process", type=int, metavar="K",
                   help="K vehicles in each quadsto-vehicle --instances process (instances "
                   "0..K-1 in the first, ...): e.g. N / cores; --one-process is K = N")
    p.add_argument("--control-ms", type=int, default=None, help="control step (vehicle default)")
    p.add_argument("--physics-hz", type=int, default=None, help="physics rate (vehicle default)")
    p.add_argument("--sensors", choices=("full", "partial"), default="partial")
    p.add_argument("--ports", choices=PORT_MODES, default="px4",
                   help="px4: 18570+i, 14580+i, 14540+i, Zenoh 7447+i; free: any free ports")
    p.add_argument("--gcs-target", default="127.0.0.1:14550", metavar="HOST:PORT",
                   help="the ground station every vehicle sends to")
    p.add_argument("--disturbance", metavar="case3|FILE.json",
                   help="a disturbance document (case3: the paper's, from t = 0)")
    p.add_argument("--disturb-vehicle", default="all", metavar="all|I",
                   help="which instance gets the disturbance (default all)")
    p.add_argument("--out", metavar="DIR", help="write fleet.json and each vehicle's tlog here")
    p.add_argument("--force", action="store_true",
                   help="write into an existing --out (its tlogs and fleet.json replaced)")
    p.add_argument("--timeout-s", type=float, default=None,
                   help="give up on the daemons after this long (default 4 x duration + 120 s)")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--cpu", default="auto", metavar="auto|none|N",
                   help="CPU placement: auto (default): in lockstep with one process per "
                        "vehicle, vehicle i and its daemon share a core (they take turns), the "
                        "pairs round robin over the cores; none: unpinned; N: everything on N")
    p.set_defaults(func=run_fleet)


def _document(spec: str | None) -> dict | None:
    from .disturbances import case3_document, load_document_file

    if spec is None:
        return None
    if spec == "case3":
        return case3_document(start_s=0.0, doc_id="fleet-case3")
    load_document_file(spec)  # validated here: a bad file is a one-line error before any start
    return json.loads(Path(spec).read_text())


def _placements(args, n: int) -> list[int | None]:
    """The CPU of each member's vehicle and daemon (procs.pair_placement; a vehicle process
    hosting several vehicles serves their daemons at once, so auto leaves hosts unpinned)."""
    from .procs import pair_placement, parse_cpu_choice

    try:
        choice = parse_cpu_choice(args.cpu)
        lockstep = not args.realtime and _per_process(args) is None
        return [pair_placement(choice, i, lockstep) for i in range(n)]
    except ValueError as exc:
        raise ConfigError(str(exc)) from None


def _vehicle_args(ms: list[Member], args, zenoh_endpoints: list[str], daemon_ports: list[int],
                  out: Path | None, cpu: int | None = None) -> list[str]:
    """The options of one vehicle process hosting `ms` (one member, or several: then the
    per-vehicle values comma-separated, the homes of the fleet's plan separated by ';')."""
    each = lambda f: ",".join(f(i, m) for i, m in enumerate(ms))  # noqa: E731
    a = ["--instance", str(ms[0].instance), "--clock", "realtime" if args.realtime else "lockstep",
         "--sensors", args.sensors, "--home", ";".join(home_arg(m.home) for m in ms),
         "--gcs-bind", each(lambda i, m: f"127.0.0.1:{m.gcs_bind_port}"),
         "--offboard-bind", each(lambda i, m: f"127.0.0.1:{m.offboard_bind_port}"),
         "--offboard-target", each(lambda i, m: f"127.0.0.1:{daemon_ports[i]}"),
         "--gcs-target", args.gcs_target, "--zenoh-endpoint", each(lambda i, m: zenoh_endpoints[i]),
         "--vehicle-name", each(lambda i, m: m.name)]
    if _per_process(args) is not None:
        a += ["--instances", str(len(ms))]
    if args.control_ms is not None:
        a += ["--control-ms", str(args.control_ms)]
    if args.physics_hz is not None:
        a += ["--physics-hz", str(args.physics_hz)]
    if out is not None:
        a += ["--tlog", each(lambda i, m: str(out / f"vehicle{m.instance}.tlog"))]
        if args.force:  # the run folder was checked (new, or --force) before the launch
            a.append("--force")
    if cpu is not None:
        a += ["--cpu", str(cpu)]
    return a


def _launch_vehicles(members: list[Member], args, zeps: list[str], dports: list[int],
                     out: Path | None, pool, cpus: list[int | None]) -> list:
    """One vehicle handle per member (a host's handle once for each vehicle it hosts)."""
    from vehicle.launch import launch_vehicle

    k = _per_process(args)
    size = 1 if k is None else k
    groups = [list(range(i, min(i + size, len(members)))) for i in range(0, len(members), size)]
    futs = [pool.submit(launch_vehicle, *_vehicle_args([members[i] for i in g], args,
                                                       [zeps[i] for i in g], [dports[i] for i in g],
                                                       out, cpus[g[0]]),
                        no_zenoh=False, instances=None if k is None else len(g)) for g in groups]
    handles, error = [], None
    for g, f in zip(groups, futs):
        try:
            handles += [f.result()] * len(g)
        except Exception as exc:  # stop the ones that did start, then say why
            error = error or exc
    if error is not None:
        for h in dict.fromkeys(handles):
            h.stop()
        raise error
    return handles


def _per_process(args) -> int | None:
    """Vehicles per vehicle process (None: one process each, without --instances)."""
    if args.one_process and args.vehicles_per_process is not None:
        raise ConfigError("conflicting options: --one-process and --vehicles-per-process")
    if args.one_process:
        return args.vehicles
    if args.vehicles_per_process is not None and args.vehicles_per_process < 1:
        raise ConfigError(f"--vehicles-per-process must be >= 1, got {args.vehicles_per_process}")
    return args.vehicles_per_process


def _stop_vehicles(vehicles: list, members: list[Member]) -> list[dict | None]:
    """Stop each vehicle process once (by PID); each member's stats line."""
    stats: dict[int, dict] = {}
    for v in dict.fromkeys(vehicles):  # the host once
        v.stop()
        for s in v.all_stats:
            stats[s.get("instance")] = s
    return [stats.get(m.instance) for m in members]


def _cpu_rss(pids) -> tuple[float | None, float | None]:
    """CPU seconds (user + system) and resident MB summed over `pids` (Linux /proc; None
    elsewhere or if a process is gone)."""
    try:
        cpu = rss = 0.0
        for pid in pids:
            with open(f"/proc/{pid}/stat") as fh:
                fields = fh.read().rsplit(")", 1)[1].split()
            cpu += (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")
            rss += int(fields[21]) * os.sysconf("SC_PAGE_SIZE") / 1e6
        return cpu, rss
    except (OSError, ValueError, IndexError):
        return None, None


def _disturb(m: Member, endpoint: str, doc: dict) -> dict:
    from gcs_tools.disturb import DisturbClient

    with DisturbClient(m.name, connect=endpoint) as client:
        if not client.wait_alive(20.0):
            return {"event": "no_answer", "reason": f"{m.name} not reachable at {endpoint}"}
        ev = client.send(dumps(doc).encode(), timeout_s=10.0, corr_id=doc.get("id"))
    return ev or {"event": "no_answer", "reason": "no answer within 10 s"}


def fly_fleet(args) -> dict:
    """Start everything, fly, stop everything by PID; the summary (fleet_plan.summary_rows)."""
    from gcs_tools.sitl import free_tcp_port
    from vehicle.launch import free_udp_port

    from .offboard_launch import launch_offboard
    from .safe_output import check_target, write_text

    members = plan(args.vehicles, args.formation, args.spacing_m, args.ports)
    cpus = _placements(args, len(members))
    doc = _document(args.disturbance)
    targets = {m.instance for m in disturbed(members, args.disturb_vehicle)} if doc else set()
    out = Path(args.out) if args.out else None
    if out is not None:  # refused before anything starts: an existing folder without --force
        check_target(out, kind="dir", force=args.force)
        out.mkdir(parents=True, exist_ok=True)
    timeout_s = args.timeout_s or args.duration_s * 4 + 120
    # Ports the daemons will listen on: PX4's, or just-freed ones (the vehicles must know them
    # before the daemons start, so that a disturbance is in place before anyone arms).
    dports = [m.daemon_port or free_udp_port() for m in members]
    zeps = [f"tcp/127.0.0.1:{m.zenoh_port or free_tcp_port()}" for m in members]
    vehicles, daemons = [None] * len(members), [None] * len(members)
    t0 = time.monotonic()
    pool = ThreadPoolExecutor(max_workers=min(8, len(members)))
    try:
        vehicles = _launch_vehicles(members, args, zeps, dports, out, pool, cpus)
        ready_s = time.monotonic() - t0
        pids = list(dict.fromkeys(v.pid for v in vehicles))
        events = [None] * len(members)
        if doc is not None:
            futs = {m.instance: pool.submit(_disturb, m, zeps[m.instance], doc)
                    for m in members if m.instance in targets}
            for i, f in futs.items():
                events[i] = f.result()
            bad = [f"{members[i].name}: {e.get('event')} {e.get('reason', '')}".strip()
                   for i, e in enumerate(events) if e is not None and e.get("event") != "accepted"]
            if bad:
                raise ConfigError("disturbance not accepted: " + "; ".join(bad))
        dargs = ["--json", "--duration-s", str(args.duration_s), "--trajectory", args.trajectory,
                 "--estimates-rate-hz", "0"]
        futs = [pool.submit(launch_offboard, *dargs, "--target-system", str(m.sysid),
                            "--connect", f"udpin:127.0.0.1:{dports[i]}",
                            *(() if cpus[i] is None else ("--cpu", str(cpus[i]))))
                for i, m in enumerate(members)]
        for i, f in enumerate(futs):
            daemons[i] = f.result()
        cpu0, _ = _cpu_rss(pids)
        results = []
        deadline = time.monotonic() + timeout_s
        for i, d in enumerate(daemons):
            try:
                summary = d.wait_json(max(1.0, deadline - time.monotonic()))
            except RuntimeError as exc:
                summary = {"error": str(exc).splitlines()[0]}
            results.append({"exit": d.returncode, "summary": summary, "disturbance": events[i]})
        cpu1, rss_mb = _cpu_rss(pids)
        for i, st in enumerate(_stop_vehicles(vehicles, members)):
            results[i]["vehicle_stats"] = st
    finally:
        for h in dict.fromkeys((*daemons, *vehicles)):
            if h is not None:
                h.stop()
        pool.shutdown(wait=True, cancel_futures=True)
    control_ms = args.control_ms or int(vehicles[0].ready["control_ms"])
    doc_out = summary_rows(members, results, control_ms, time.monotonic() - t0)
    doc_out["fleet"].update({"formation": args.formation, "realtime": args.realtime,
                             "ports": args.ports, "gcs_target": args.gcs_target,
                             "one_process": args.one_process,
                             "vehicles_per_process": _per_process(args) or 1,
                             "control_ms": control_ms, "duration_s": args.duration_s,
                             "disturbed": sorted(targets), "vehicle_processes": len(pids),
                             "cpus": cpus,
                             "vehicles_ready_s": ready_s, "vehicle_rss_mb": rss_mb})
    steps = doc_out["fleet"]["steps"]
    doc_out["fleet"]["vehicle_cpu_us_per_step"] = (  # the vehicle side, while the daemons flew
        (cpu1 - cpu0) / steps * 1e6 if None not in (cpu0, cpu1) and steps else None)
    if out is not None:
        # force: the folder is this run's own (checked above)
        write_text(out / "fleet.json", dumps(doc_out, indent=2), force=True)
    return doc_out


def run_fleet(args) -> int:
    if not (0 < args.duration_s <= 600):
        raise ConfigError("--duration-s must be in (0, 600] s")
    _per_process(args)  # conflicting options: one line before anything starts
    doc = fly_fleet(args)
    if args.json:
        print(dumps(doc))
    else:
        _print(doc)
    return EXIT_OK if doc["fleet"]["all_ok"] else EXIT_FAILED


def _fmt(v, spec: str) -> str:
    return "-" if v is None or v != v else format(v, spec)  # None or NaN


def _print(doc: dict) -> None:
    from rich.console import Console
    from rich.table import Table

    f = doc["fleet"]
    t = Table(title=f"fleet of {f['vehicles']} ({f['formation']}, "
                    f"{'real time' if f['realtime'] else 'lockstep'}, {f['control_ms']} ms control)")
    for col in ("veh", "sysid", "N m", "E m", "exit", "RMS cm", "steps", "steps/s", "RTF",
                "overrun", "dist."):
        t.add_column(col, justify="right")
    for r in doc["vehicles"]:
        rms = None if r["position_rms_m"] is None else r["position_rms_m"] * 100
        t.add_row(str(r["instance"]), str(r["sysid"]), f"{r['north_m']:.1f}", f"{r['east_m']:.1f}",
                  _fmt(r["exit"], "d"), _fmt(rms, ".2f"), _fmt(r["steps"], ".0f"),
                  _fmt(r["steps_per_s"], ".0f"), _fmt(r["real_time_factor"], ".2f"),
                  _fmt(r["overruns"], "d"), r["disturbance"] or "-")
    rms = None if f["position_rms_m_max"] is None else f["position_rms_m_max"] * 100
    t.add_row("fleet", "", "", "", f"{f['ok']}/{f['vehicles']}", _fmt(rms, ".2f"),
              _fmt(f["steps"], ".0f"), _fmt(f["aggregate_steps_per_s"], ".0f"), "",
              _fmt(f["overruns"], "d"), ",".join(map(str, f["disturbed"])) or "-",
              style="bold")
    Console().print(t)
    print("fleet row: vehicles ok, the largest RMS, steps of all, aggregate steps/s over the "
          "longest flight, overruns of all, disturbed instances")
    cpu = f.get("vehicle_cpu_us_per_step")
    print(f"vehicle processes {f['vehicle_processes']}, all ready {f['vehicles_ready_s']:.2f} s "
          f"after start, {_fmt(f.get('vehicle_rss_mb'), '.0f')} MB resident; CPU per step: "
          f"vehicle side {_fmt(cpu, '.0f')} us, daemon "
          f"{_fmt(f.get('daemon_cpu_us_per_step'), '.0f')} us; "
          + ("unpinned" if not any(c is not None for c in f.get("cpus", ())) else
             "vehicle i and its daemon on CPU " + ",".join(_fmt(c, "d") for c in f["cpus"])))
    for r in doc["vehicles"]:
        if r["error"]:
            print(f"vehicle {r['instance']}: {r['error']}", file=sys.stderr)

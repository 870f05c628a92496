"""`quadsto-sitl demo`: the whole system in one command, with a run folder to look at.

Real processes on loopback: the vehicle (`quadsto-vehicle`, lockstep unless --realtime), the
offboard daemon (`quadsto-sitl offboard`: STO + BSMC cascade) and a `quadsto-gcs disturb`
process that puts the paper's case-3 disturbance (0.5 sin(t) on all six velocity equations)
over Zenoh before the flight. The helix is flown while a progress bar follows the simulated
time on the ground-station link; then the tracking table is printed and the run folder holds
vehicle.tlog (every step, both links), gcs.tlog, metrics.json, report.md and the figures
tracking.png, path3d.png, errors.png, sto.png (gcs_tools.report on the vehicle's tlog).

Every process is stopped by its PID on success, failure and Ctrl-C. With --realtime the GCS
link is relayed to 127.0.0.1:14550, where QGroundControl or MAVProxy can watch.

The run folder is checked before anything starts (quadsto_sitl.safe_output): an existing one
is refused unless --force (then its files are replaced, each whole). The tlogs are streamed
into it (a failed run leaves them, as far as they got, to look at); the report files are
written whole (gcs_tools.report.write_report).
"""

from __future__ import annotations

import sys
import time
from datetime import datetime
from pathlib import Path

from rich.console import Console
from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn
from rich.table import Table

from gcs_tools import report, sitl

from . import jsonout
from .disturbances import case3_document
from .params import ConfigError
from .procs import pair_placement, parse_cpu_choice
from .safe_output import OutputError, check_target

EXIT_OK, EXIT_FAILED = 0, 1
GCS_WATCH_ADDR = ("127.0.0.1", 14550)


def add_demo_parser(subparsers) -> None:
    p = subparsers.add_parser("demo", help="fly the helix with vehicle, daemon and Zenoh "
                                           "disturbances as real processes; write a run folder")
    p.add_argument("--realtime", action="store_true",
                   help="pace the vehicle to the wall clock and relay it to UDP 14550 "
                        "(QGroundControl, MAVProxy) to watch")
    p.add_argument("--out", default=None, metavar="DIR",
                   help="run folder (default runs/demo-YYYYmmdd-HHMMSS)")
    p.add_argument("--json", action="store_true", help="print one JSON object at the end")
    p.add_argument("--force", action="store_true",
                   help="write into an existing run folder (its files replaced)")
    p.add_argument("--duration-s", type=float, default=15.0, help="helix length (default 15 s)")
    p.add_argument("--no-disturbance", action="store_true", help="fly case 2 conditions instead")
    p.add_argument("--cpu", default="auto", metavar="auto|none|N",
                   help="the CPU of the vehicle and daemon (auto, the default: one core in "
                        "lockstep, where they take turns; unpinned in real time)")
    p.set_defaults(func=run_demo)


def _watch_hint(con) -> None:
    con.print("[bold]Watch it live[/] (the GCS link is relayed to UDP 127.0.0.1:14550):\n"
              "  QGroundControl: start it; it listens on UDP 14550 and shows the vehicle\n"
              "  MAVProxy:       mavproxy.py --master=udpin:0.0.0.0:14550\n"
              "  terminal:       quadsto-gcs monitor --connect udpin:0.0.0.0:14550")


def _progress_until_done(con, duration_s: float, quiet: bool):
    """on_running callback: a progress bar on the simulated time until the daemon exits."""
    def follow(vehicle, daemon) -> None:
        with Progress(TextColumn("[bold]{task.description}"), BarColumn(),
                      TextColumn("{task.completed:5.2f} / {task.total:.1f} s simulated"),
                      TimeElapsedColumn(), console=con, disable=quiet, transient=False) as prog:
            task = prog.add_task("flying the helix", total=duration_s)
            while daemon.returncode is None:
                t = vehicle.gcs.latest_time_boot_s()
                if t is not None:
                    prog.update(task, completed=min(t, duration_s))
                time.sleep(0.1)
            prog.update(task, completed=duration_s)
    return follow


def run_demo(args) -> int:
    """`quadsto-sitl demo`; returns the exit code."""
    if not (0 < args.duration_s <= 120):
        raise ConfigError("--duration-s must be in (0, 120] s")
    try:
        cpu = pair_placement(parse_cpu_choice(args.cpu), 0, not args.realtime)
    except ValueError as exc:
        raise ConfigError(str(exc)) from None
    con = Console(stderr=args.json)
    out = Path(args.out or f"runs/demo-{datetime.now():%Y%m%d-%H%M%S}")
    try:
        check_target(out, kind="dir", force=args.force)
    except OutputError as exc:
        raise ConfigError(str(exc)) from None
    out.mkdir(parents=True, exist_ok=True)
    doc = None if args.no_disturbance else case3_document(start_s=0.0, doc_id="demo-case3")
    vehicle_args = ("--clock", "realtime" if args.realtime else "lockstep")
    clock = "real time" if args.realtime else "lockstep"
    if cpu is not None:
        clock += f", vehicle and daemon on CPU {cpu}"
    con.print(f"[bold]quadsto-sitl demo[/]: vehicle ({clock}), offboard daemon (STO + BSMC), "
              f"{'case-3 disturbance over Zenoh' if doc else 'no disturbance'}; run folder {out}")
    if args.realtime:
        _watch_hint(con)
    t0 = time.monotonic()
    try:
        # estimates at every control step: the report's roll/pitch references are exact
        daemon_args = ("--estimates-rate-hz", "1000")
        if cpu is not None:
            vehicle_args += ("--cpu", str(cpu))
            daemon_args += ("--cpu", str(cpu))
        if args.realtime:  # the STO estimates also go to whoever watches on 14550
            daemon_args += ("--estimates-to", "%s:%d" % GCS_WATCH_ADDR)
        flight = sitl.fly(out, duration_s=args.duration_s, vehicle_args=vehicle_args,
                          daemon_args=daemon_args,
                          disturbance=doc, disturb_process=True,
                          forward_gcs_to=GCS_WATCH_ADDR if args.realtime else None,
                          on_running=_progress_until_done(con, args.duration_s, args.json),
                          timeout_s=args.duration_s * 4 + 120, force=args.force)
    except KeyboardInterrupt:
        con.print("[yellow]interrupted: every process stopped[/]")
        raise
    except (sitl.SitlError, RuntimeError) as exc:
        con.print(f"[red]demo failed:[/] {exc}\nprocesses stopped; partial files in {out}")
        return EXIT_FAILED
    flight_wall_s = time.monotonic() - t0
    if flight.daemon_exit != 0 or "ise" not in flight.summary:
        con.print(f"[red]the offboard daemon failed[/] (exit {flight.daemon_exit}): "
                  f"{flight.summary.get('error', '')}")
        return EXIT_FAILED
    an = flight.analysis()
    extra = (f"Demo: helix {args.duration_s:g} s, "
             f"{'real time' if args.realtime else 'lockstep'}, STO + BSMC cascade, "
             + ("case-3 disturbance 0.5 sin(t) on all six channels from sim t = 0 s (Zenoh)"
                if doc else "no disturbance") + ".")
    # force: the run folder is this run's own (checked above: new, or --force)
    mdoc = report.write_report(an, out, "quadsto-sitl demo", extra, force=True, extra_doc={
        "demo": {"realtime": args.realtime, "duration_s": args.duration_s,
                 "disturbance": doc, "disturbance_event": flight.disturbance_event,
                 "flight_wall_s": flight_wall_s, "cpu": cpu,
                 "pids": {"vehicle": flight.vehicle.pid, "offboard": flight.daemon_pid,
                          "disturb": (flight.disturbance_event or {}).get("pid")}},
        "daemon": flight.summary, "vehicle_stats": flight.vehicle_stats})
    if args.json:
        print(jsonout.dumps(mdoc))
    else:
        _print_results(con, mdoc, flight.summary, out)
        con.print(f"total {time.monotonic() - t0:.1f} s wall")
    return EXIT_OK


def agreement(mdoc: dict, summary: dict) -> float:
    """Largest relative difference between the tlog's ISE/IAE and the daemon's own."""
    worst = 0.0
    for s, m in mdoc["metrics"].items():
        for k in ("ise", "iae"):
            ref = summary[k][s]
            worst = max(worst, abs(m[k] - ref) / abs(ref) if ref else abs(m[k]))
    return worst


def _print_results(con, mdoc: dict, summary: dict, out: Path) -> None:
    t = Table(title=f"Tracking, {mdoc['duration_s']:.1f} s of helix, from the vehicle's tlog "
                    f"(the daemon's own sums differ by at most "
                    f"{agreement(mdoc, summary):.1e} relative)")
    for col in ("state", "ISE", "IAE", "RMS", "max |e|"):
        t.add_column(col, justify="right")
    for s, m in mdoc["metrics"].items():
        t.add_row(s, f"{m['ise']:.6f}", f"{m['iae']:.6f}", f"{m['rms']:.6f}",
                  f"{mdoc['max_abs_error'][s]:.4f}")
    con.print(t)
    d = mdoc["demo"]
    con.print(f"3-D position RMS after {report.POSITION_RMS_FROM_S:g} s: "
              f"{report.rms_text(mdoc['position_rms_m'], 0.01, '.2f', 'cm')}; "
              f"telemetry lost {summary.get('telemetry_lost', 0)}, rejected "
              f"{summary.get('telemetry_rejected', 0)}; flight {d['flight_wall_s']:.1f} s wall")
    con.print(f"[bold green]results in {out}[/]: report.md, metrics.json, vehicle.tlog, "
              f"gcs.tlog, " + ", ".join(Path(f).name for f in mdoc["figures"]))
    con.print(f"  again from the tlog: quadsto-gcs report {out / 'vehicle.tlog'}")


if __name__ == "__main__":
    from .cli import main
    sys.exit(main(["demo", *sys.argv[1:]]))

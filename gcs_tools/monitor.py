"""`quadsto-gcs monitor`: a live terminal view of a vehicle over MAVLink.

Listens like a ground station (default `udpin:0.0.0.0:14550`; any pymavlink connection string
works; a .tlog file is replayed at once and its final state shown) and shows mode, armed
state, system status, attitude, position (NED as sent and in the paper frame), the setpoint
the vehicle applied (ACTUATOR_CONTROL_TARGET), the offboard controller's STO estimates
(DEBUG_FLOAT_ARRAY "sto", which the daemon sends to the vehicle and, with `--estimates-to`, to
this port), active disturbances (from STATUSTEXT, or from the vehicle's Zenoh queryable with
--zenoh) and link health (rates, sequence loss, gaps).

It only listens (sends nothing), so it can run next to QGroundControl on another port (e.g.
behind MAVProxy `--out`). --duration-s ends it for scripts; --json prints the final state.
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import time
from pathlib import Path

os.environ.setdefault("MAVLINK20", "1")
from pymavlink import mavutil  # noqa: E402
from rich import box  # noqa: E402
from rich.console import Console, Group  # noqa: E402
from rich.live import Live  # noqa: E402
from rich.panel import Panel  # noqa: E402
from rich.table import Table  # noqa: E402

from quadsto_sitl.cli_vocab import (add_alias, check_instance, check_mavlink_connect,  # noqa: E402
                                    check_zenoh_endpoint, open_error)
from quadsto_sitl.jsonout import dumps  # noqa: E402
from quadsto_sitl.mavwire.tlog import TlogError, iter_tlog  # noqa: E402

from .monitor_state import MonitorState  # noqa: E402

__all__ = ["render", "add_arguments", "run"]

EXIT_OK, EXIT_USAGE, EXIT_NOTHING_HEARD = 0, 2, 3
REFRESH_HZ = 8.0
ZENOH_PERIOD_S = 1.0
MAX_LINK_ROWS = 10      # rows of the link table (per column group)
LINK_GROUPS_MAX = 3     # message | rate | count groups side by side, as the width allows
LINK_GROUP_WIDTH = 40   # columns one group needs (ACTUATOR_CONTROL_TARGET, rate, count)
LINK_NAME_WIDTH = 23    # len("ACTUATOR_CONTROL_TARGET"), the longest type the vehicle sends
MAX_EVENT_ROWS = 5


def _f(v, fmt="{:+.3f}") -> str:
    return "-" if v is None or (isinstance(v, float) and not math.isfinite(v)) else fmt.format(v)


def _status(snap: dict) -> Panel:
    hb = snap["heartbeat"]
    if hb is None:
        text = "waiting for a HEARTBEAT..."
    else:
        armed = "[bold green]ARMED[/]" if hb["armed"] else "[yellow]DISARMED[/]"
        status = hb["system_status"]
        status = f"[bold red]{status}[/]" if status in ("CRITICAL", "EMERGENCY") else status
        text = (f"sysid {snap['sysid']}  {hb['type']} / {hb['autopilot']}   boot time "
                f"{_f(snap['time_boot_s'], '{:.3f} s')}\n"
                f"{hb['mode']}   {armed}   status {status}   landed {snap['landed_state'] or '-'}")
    unhealthy = snap["sensors_unhealthy"]
    text += "\nhealth: " + ("[red]" + ", ".join(unhealthy) + "[/]" if unhealthy
                            else "all enabled sensors ok")
    return Panel(text, title="vehicle", border_style="cyan")


def _state_table(snap: dict) -> Table:
    t = Table(title="state: NED/FRD as sent, paper frame z up (NWU/FLU), controller's STO",
              expand=True, padding=(0, 1))
    t.add_column("", no_wrap=True)
    for col in ("roll", "pitch", "yaw", "x", "y", "z"):
        t.add_column(col, justify="right")
    att, pos = snap["attitude_ned"], snap["position_ned"]
    if att:
        deg = [math.degrees(v) for v in att]
        t.add_row("NED  deg | m", *(_f(v, "{:+.2f}") for v in deg[:3]),
                  *(_f(v) for v in (pos[:3] if pos else (None,) * 3)))
        t.add_row("rate deg/s | m/s", *(_f(v, "{:+.2f}") for v in deg[3:]),
                  *(_f(v) for v in (pos[3:] if pos else (None,) * 3)))
    if snap["paper_q"]:
        t.add_row("paper rad | m", *(_f(v) for v in snap["paper_q"]))
        t.add_row("paper rad/s | m/s", *(_f(v) for v in snap["paper_v"]))
    if snap["sto_vhat"]:
        t.add_row("[magenta]STO v_hat[/]", *(_f(v) for v in snap["sto_vhat"]))
        t.add_row("[magenta]STO ref[/]", *(_f(v) for v in snap["sto_ref"]))
    return t


def _setpoint_line(snap: dict) -> str:
    sp = snap["setpoint"]
    values = ("-" if sp is None else
              f"roll {sp[0]:+.3f} pitch {sp[1]:+.3f} yaw {sp[2]:+.3f} thrust {sp[3]:.3f}")
    return f"[bold]setpoint applied[/], normalised: {values}"


def _disturbance_lines(snap: dict) -> str:
    lines = [f"[bold]disturbances[/] STATUSTEXT: {snap['disturbance']}"]
    if snap["zenoh_active"] is not None:
        lines[0] += f";  Zenoh query: {len(snap['zenoh_active'])} active"
        groups: dict[tuple, list[str]] = {}  # same waveform on several channels: one line
        for e in snap["zenoh_active"]:
            where = e.get("channel") or f"{e.get('target')} {e.get('axis')}"
            vals = " ".join(f"{k}={v:.3g}" if isinstance(v, float) else f"{k}={v}"
                            for k, v in e.items()
                            if k not in ("type", "target", "channel", "axis"))
            groups.setdefault((e.get("type"), vals), []).append(where)
        for (kind, vals), wheres in list(groups.items())[:6]:
            lines.append(f"  {kind} on {', '.join(wheres)}: {vals}")
    return "\n".join(lines)


def _link_table(snap: dict, width: int = 120) -> Table:
    """Rate and count of every message type, in side-by-side column groups as the width
    allows (a vehicle streams ~15 types: one long column would push the low-rate ones, e.g.
    HEARTBEAT, off a normal terminal). Beyond MAX_LINK_ROWS rows per group the rarest types are
    summed up in the last cell; HEARTBEAT is always shown."""
    lk = snap["link"]
    t = Table(title=f"link: {lk['messages']} msgs, seq lost {lk['seq_lost']} "
                    f"({lk['loss_fraction'] * 100:.2f} %), max gap {lk['max_gap_s']:.2f} s, "
                    f"silent {_f(lk['silent_s'], '{:.2f}')} s", expand=True,
              padding=(0, 1), box=box.SIMPLE_HEAD, show_edge=False)  # 2 groups fit 80 columns
    kinds = [k for k, _ in sorted(lk["counts"].items(), key=lambda kv: (-kv[1], kv[0]))]
    groups = max(1, min(LINK_GROUPS_MAX, width // LINK_GROUP_WIDTH))
    rows = max(1, min(MAX_LINK_ROWS, math.ceil(len(kinds) / groups)))
    if len(kinds) > rows * groups:  # keep the liveness row, sum up the rest in the last cell
        shown = kinds[:rows * groups - 1]
        if "HEARTBEAT" in kinds and "HEARTBEAT" not in shown:
            shown[-1] = "HEARTBEAT"
        rest = [k for k in kinds if k not in shown]
        cells = [(k, f"{lk['rates_hz'][k]:.1f}", str(lk["counts"][k])) for k in shown]
        cells.append((f"+{len(rest)} more types", "", str(sum(lk["counts"][k] for k in rest))))
    else:
        cells = [(k, f"{lk['rates_hz'][k]:.1f}", str(lk["counts"][k])) for k in kinds]
    groups = max(1, min(groups, math.ceil(len(cells) / rows))) if cells else 1
    for _ in range(groups):
        t.add_column("message", no_wrap=True, min_width=LINK_NAME_WIDTH)
        t.add_column("Hz", justify="right", no_wrap=True)
        t.add_column("count", justify="right", no_wrap=True)
    for r in range(rows if cells else 0):  # column-major: read down, then across
        row: list[str] = []
        for g in range(groups):
            i = g * rows + r
            row.extend(cells[i] if i < len(cells) else ("", "", ""))
        t.add_row(*row)
    return t


def _events(snap: dict) -> str:
    ev = snap["events"][-MAX_EVENT_ROWS:]
    body = "\n".join(f"  {_f(t, '{:8.3f}')} {sev:8s} {msg}" for t, sev, msg in ev)
    return "[bold]STATUSTEXT[/] (boot time, severity, text)\n" + (body or "  (none)")


def render(st: MonitorState, now_s: float, source: str, width: int = 120):
    """The whole screen as one rich renderable (about 40 lines) for a terminal `width` wide."""
    snap = st.snapshot(now_s)
    return Group(f"[bold]quadsto-gcs monitor[/] on {source}", _status(snap), _state_table(snap),
                 _setpoint_line(snap), _disturbance_lines(snap), _link_table(snap, width),
                 _events(snap))


# ---------------------------------------------------------------------------- CLI

def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--connect", default="udpin:0.0.0.0:14550", metavar="ADDR",
                   help="pymavlink connection string (default udpin:0.0.0.0:14550; also "
                        "udp:, udpout:, tcp:, a serial device; or a .tlog file to replay)")
    p.add_argument("--instance", type=int, default=None, metavar="N",
                   help="PX4 SITL instance N: show system 1+N (and, with --zenoh-endpoint "
                        "absent, no Zenoh); default: the first autopilot heard")
    p.add_argument("--sysid", type=int, default=None,
                   help="vehicle to show (default: 1+--instance, else the first autopilot heard)")
    p.add_argument("--duration-s", type=float, default=None, help="stop after this long")
    p.add_argument("--json", action="store_true",
                   help="no live view: print the final state as one JSON object")
    p.add_argument("--zenoh-endpoint", default=None, metavar="ENDPOINT",
                   help="also query the vehicle's active disturbances over Zenoh, e.g. "
                        "tcp/127.0.0.1:7447")
    p.add_argument("--vehicle-name", default=None, metavar="NAME",
                   help="Zenoh vehicle name (default quad<sysid>)")
    add_alias(p, "--zenoh", "--zenoh-endpoint", "zenoh_endpoint")
    add_alias(p, "--vehicle", "--vehicle-name", "vehicle_name")


class _ZenohPoller:
    """Queries the vehicle's disturbance queryable at most once per ZENOH_PERIOD_S."""

    def __init__(self, endpoint: str, vehicle: str | None) -> None:
        from .disturb import DisturbClient
        self._cls, self.endpoint, self.vehicle = DisturbClient, endpoint, vehicle
        self.client = None
        self.next_s = 0.0
        self.error: str | None = None

    def poll(self, st: MonitorState, now_s: float) -> None:
        if now_s < self.next_s or (self.vehicle is None and st.sysid is None):
            return
        self.next_s = now_s + ZENOH_PERIOD_S
        try:
            if self.client is None:
                self.client = self._cls(self.vehicle or f"quad{st.sysid}",
                                        connect=self.endpoint).open()
            st.set_zenoh_reply(self.client.show(timeout_s=0.5))
        except Exception as exc:  # a monitor keeps monitoring; the panel says why
            self.error = str(exc)
            st.disturbance = f"{st.disturbance} (Zenoh: {self.error})"

    def close(self) -> None:
        if self.client is not None:
            self.client.close()


def _loop(conn, st: MonitorState, deadline: float, on_tick, zen, heard: dict) -> None:
    next_tick = 0.0
    while True:
        now = time.monotonic()
        if now >= deadline:
            return
        msg = conn.recv_match(blocking=True, timeout=min(0.05, max(deadline - now, 0.001)))
        now = time.monotonic()
        if msg is not None:
            st.feed(msg, now)
            if msg.get_type() == "HEARTBEAT" and msg.get_srcComponent() == 1 \
                    and len(heard) < 256:
                heard[msg.get_srcSystem()] = f"quad{msg.get_srcSystem()}"
        if zen is not None:
            zen.poll(st, now)
        if now >= next_tick:
            next_tick = now + 1.0 / REFRESH_HZ
            on_tick(now)


def _replay(path: Path, st: MonitorState) -> float:
    """Feed a whole tlog, its record times as the clock (rates as recorded); returns the end."""
    t_end = 0.0
    for t_end, msg in iter_tlog(path):
        st.feed(msg, t_end)
    return t_end


def _checked(args) -> str | None:
    """What is wrong with the arguments (checked before any socket), or None."""
    if args.duration_s is not None and not (math.isfinite(args.duration_s) and args.duration_s > 0):
        return "--duration-s must be > 0"
    try:
        if args.instance is not None:
            check_instance(args.instance)
            if args.sysid is None:
                args.sysid = 1 + args.instance
        if args.sysid is not None and not 1 <= args.sysid <= 255:
            return f"--sysid must be in 1..255, got {args.sysid}"
        if args.zenoh_endpoint is not None:
            check_zenoh_endpoint(args.zenoh_endpoint)
        if not Path(args.connect).is_file():
            check_mavlink_connect(args.connect)
    except ValueError as exc:
        return str(exc)
    return None


def run(args) -> int:
    err = _checked(args)
    if err:
        print(f"quadsto-gcs monitor: {err}", file=sys.stderr)
        return EXIT_USAGE
    if Path(args.connect).is_file():
        st = MonitorState(sysid=args.sysid)
        try:
            end = _replay(Path(args.connect), st)
        except TlogError as exc:
            print(f"quadsto-gcs monitor: {exc}", file=sys.stderr)
            return EXIT_USAGE
        if args.json:
            print(dumps(st.snapshot(end), default=str))
        else:
            console = Console()
            console.print(render(st, end, args.connect, console.width))
        return EXIT_OK if st.heartbeat is not None else EXIT_NOTHING_HEARD
    try:
        conn = mavutil.mavlink_connection(args.connect, dialect="common", autoreconnect=True)
    except Exception as exc:
        print(f"quadsto-gcs monitor: {open_error(args.connect, exc)}", file=sys.stderr)
        return EXIT_USAGE
    if args.connect.startswith("udpin:"):  # say where we listen (port 0 = the kernel's pick)
        host, port = conn.port.getsockname()[:2]
        print(f"monitor: listening on {host}:{port}", file=sys.stderr, flush=True)
    st = MonitorState(sysid=args.sysid)
    zen = _ZenohPoller(args.zenoh_endpoint, args.vehicle_name) if args.zenoh_endpoint else None
    heard: dict[int, str] = {}  # every autopilot heard, for the "not this one" hint
    deadline = time.monotonic() + (args.duration_s if args.duration_s else math.inf)
    console = Console()
    try:
        if args.json or not console.is_terminal:
            _loop(conn, st, deadline, lambda now: None, zen, heard)
        else:
            with Live(render(st, time.monotonic(), args.connect, console.width),
                      console=console, refresh_per_second=REFRESH_HZ, screen=False) as live:
                _loop(conn, st, deadline, lambda now: live.update(
                    render(st, now, args.connect, console.width)), zen, heard)
    except KeyboardInterrupt:
        pass
    finally:
        conn.close()
        if zen is not None:
            zen.close()
    now = time.monotonic()
    if args.json:
        print(dumps(st.snapshot(now), default=str))
    elif not console.is_terminal:
        console.print(render(st, now, args.connect, console.width))
    if st.heartbeat is None:
        others = sorted(s for s in heard if s != st.sysid)
        print(f"quadsto-gcs monitor: no HEARTBEAT from "
              f"{'system ' + str(st.sysid) if st.sysid else 'a vehicle'} on {args.connect}"
              + (f"; heard systems {', '.join(map(str, others))} (--sysid or --instance "
                 f"chooses)" if others else "; nothing heard (quadsto-gcs vehicles lists the "
                                            "live vehicles)"), file=sys.stderr)
    return EXIT_OK if st.heartbeat is not None else EXIT_NOTHING_HEARD

"""`quadsto-gcs disturb`: push, clear, show and watch a vehicle's disturbances over Zenoh.

Library part: DisturbClient (disturb_client.py: a Zenoh session in client mode by default,
connecting to the vehicle or a router) and build_entry (a document entry from CLI-style
values). CLI part: add_arguments / run, dispatched by gcs_tools.cli; the command's options and
its checks before any network I/O stay together here.

The tool waits for the vehicle's answer to *its* document (the correlation id): exit 0 when
accepted (or applied with --wait-applied), 1 when rejected (the reason goes to stderr), 3 when
no vehicle answers in time. `show` prints only the vehicle's own reply (exit 3 when several
sessions claim the vehicle) and names any other session that answered.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
import uuid
from pathlib import Path

from quadsto_sitl.cli_vocab import (NoAbbrevParser, add_alias, check_instance, check_zenoh_endpoint,
                                    vehicle_name_for, zenoh_endpoint_for)
from quadsto_sitl.disturbances import DisturbanceBounds, DisturbanceError, parse_document
from quadsto_sitl.errors import OutputError
from quadsto_sitl.jsonout import dumps, sanitize
from quadsto_sitl.safe_output import write_text
from vehicle.zenoh_identity import OPEN_NETWORK_HINT, IdentityError

from .disturb_client import DEFAULT_CONNECT, DisturbClient

__all__ = ["DisturbClient", "build_entry", "add_arguments", "run", "DEFAULT_CONNECT"]

EXIT_OK, EXIT_REJECTED, EXIT_USAGE, EXIT_NO_ANSWER = 0, 1, 2, 3


# ---------------------------------------------------------------------------- documents

WAVEFORMS = {
    "sinusoid": (("amplitude", True), ("frequency_hz", True), ("phase_rad", False),
                 ("bias", False)),
    "step": (("amplitude", True),),
    "gust": (("amplitude", True), ("length_s", True)),
    "noise": (("amplitude", True), ("cutoff_hz", True), ("seed", False)),
}


FIELD_HELP = {
    "amplitude": "peak value (noise: RMS): rad/s^2 or m/s^2 (--channel), N (--force), "
                 "N m (--torque)",
    "frequency_hz": "sinusoid frequency (Hz)", "phase_rad": "phase (rad, default 0)",
    "bias": "constant added (default 0)", "length_s": "gust length (s): 1 - cos over it",
    "cutoff_hz": "noise band limit (Hz)", "seed": "noise seed (integer >= 0, default 0)",
}


def build_entry(kind: str, *, channel: str | None = None, force: str | None = None,
                torque: str | None = None, start_s: float | None = None,
                duration_s: float | None = None, **values) -> dict:
    """One document entry from CLI-style values (None = not given)."""
    entry: dict = {"type": kind}
    if force is not None:
        entry.update(target="force", axis=force)
    elif torque is not None:
        entry.update(target="torque", axis=torque)
    else:
        entry.update(target="accel", channel=channel)
    for name, _ in WAVEFORMS[kind]:
        if values.get(name) is not None:
            entry[name] = values[name]
    if start_s is not None:
        entry["start_s"] = start_s
    if duration_s is not None:
        entry["duration_s"] = duration_s
    return entry


# ---------------------------------------------------------------------------- CLI

def add_arguments(p: argparse.ArgumentParser) -> None:
    """The `disturb` subcommand's options and its own subcommands."""
    common = argparse.ArgumentParser(add_help=False, allow_abbrev=False)
    g = common.add_argument_group("Zenoh")
    g.add_argument("--zenoh-endpoint", default=None, metavar="ENDPOINT",
                   help="vehicle or router endpoint (default tcp/127.0.0.1:(7447 + "
                        "--instance), or as the --zenoh-config file says)")
    g.add_argument("--instance", type=int, default=0, metavar="N",
                   help="PX4 SITL instance: default endpoint 7447+N and vehicle name "
                        "quad(1+N) (default 0)")
    g.add_argument("--vehicle-name", default=None, metavar="NAME",
                   help="vehicle name <v> in quadsto/<v>/... (default quad(1+--instance))")
    g.add_argument("--zenoh-config", default=None, metavar="JSON5",
                   help="standard Zenoh JSON5 config replacing the default client session "
                        "(credentials, TLS: examples/zenoh/)")
    g.add_argument("--timeout-s", type=float, default=None,
                   help="how long to wait for the vehicle (default 5 s; watch: forever)")
    add_alias(g, "--connect", "--zenoh-endpoint", "zenoh_endpoint")
    add_alias(g, "--zenoh", "--zenoh-endpoint", "zenoh_endpoint")  # monitor's old spelling
    add_alias(g, "--vehicle", "--vehicle-name", "vehicle_name")
    sub = p.add_subparsers(dest="action", required=True, metavar="ACTION",
                           parser_class=NoAbbrevParser)

    f = sub.add_parser("file", parents=[common], allow_abbrev=False,
                       help="put a JSON document from a file ('-' = stdin)")
    f.add_argument("path")
    f.add_argument("--wait-applied", action="store_true",
                   help="wait until the vehicle applies it (not only accepts it)")

    helps = {"sinusoid": "bias + amplitude sin(2 pi f (t - start) + phase)",
             "step": "constant amplitude", "gust": "amplitude/2 (1 - cos(2 pi tau / length))",
             "noise": "band-limited noise, amplitude = RMS, repeatable by --seed"}
    for kind, fields in WAVEFORMS.items():
        w = sub.add_parser(kind, parents=[common], allow_abbrev=False, help=helps[kind])
        tgt = w.add_mutually_exclusive_group(required=True)
        tgt.add_argument("--channel", choices=("roll", "pitch", "yaw", "x", "y", "z"),
                         help="additive acceleration on this velocity state (the paper's d_j)")
        tgt.add_argument("--force", choices=("x", "y", "z"), metavar="AXIS",
                         help="world force in N along AXIS (paper frame NWU)")
        tgt.add_argument("--torque", choices=("x", "y", "z"), metavar="AXIS",
                         help="body torque in N m about AXIS (body FLU)")
        for name, required in fields:
            w.add_argument("--" + name.replace("_", "-"), dest=name, required=required,
                           type=int if name == "seed" else float, help=FIELD_HELP[name])
        w.add_argument("--start-s", type=float, default=None,
                       help="simulated start time (default: the vehicle's next step)")
        w.add_argument("--duration-s", type=float, default=None,
                       help="acts on [start, start + duration) (default: forever)")
        w.add_argument("--id", default=None, help="document id (default: a fresh one)")
        w.add_argument("--print", action="store_true", help="print the document sent")
        w.add_argument("--wait-applied", action="store_true",
                       help="wait until the vehicle applies it (not only accepts it)")

    sc = sub.add_parser("schema", allow_abbrev=False, help="print the document's JSON Schema (draft 2020-12); "
                                       "no network")
    sc.add_argument("--disturbance-bounds", default=None, metavar="TOML",
                    help="the bounds the vehicle was started with (default: the built-in ones)")
    sc.add_argument("--out", default=None, metavar="FILE", help="write it here, not to stdout")
    sc.add_argument("--force", action="store_true", dest="overwrite",
                    help="replace an existing --out file")
    sub.add_parser("clear", parents=[common], allow_abbrev=False,
                   help="remove every active disturbance")
    sub.add_parser("show", parents=[common], allow_abbrev=False,
                   help="print the active set and simulated time")
    wt = sub.add_parser("watch", parents=[common], allow_abbrev=False,
                        help="print the vehicle's events (JSON lines)")
    wt.add_argument("--count", type=int, default=None, help="stop after this many events")


def _document_id(raw: bytes) -> str | None:
    """The document's own "id" (to correlate by it), if it has a usable one."""
    try:
        doc = json.loads(raw)
    except ValueError:
        return None
    i = doc.get("id") if isinstance(doc, dict) else None
    return i if isinstance(i, str) and 0 < len(i) <= 128 and i.isprintable() else None


# Local validation checks what a document is, not the vehicle's bounds (which it may have
# widened with --disturbance-bounds): the vehicle still applies its own.
_STRUCTURAL = DisturbanceBounds(max_payload_bytes=2**31, max_entries=2**31, max_accel=1e300,
                                max_force_n=1e300, max_torque_nm=1e300, max_frequency_hz=1e300,
                                max_time_s=1e300, max_id_chars=2**31)


class LocalError(ValueError):
    """An argument that is wrong before anything is sent; exit 2."""


class LocalReject(ValueError):
    """A document rejected here, before anything is sent; exit 1 like a vehicle's rejection."""


def _payload_for(args) -> tuple[bytes, str | None]:
    if args.action == "file":
        where = "stdin" if args.path == "-" else args.path
        try:
            raw = sys.stdin.buffer.read() if args.path == "-" else Path(args.path).read_bytes()
        except OSError as exc:
            raise LocalError(f"{where}: {exc.strerror}") from None
        try:
            parse_document(raw, _STRUCTURAL)
        except DisturbanceError as exc:
            raise LocalReject(f"{where}: {exc} (checked here; nothing sent)") from None
        return raw, _document_id(raw)
    values = {name: getattr(args, name) for name, _ in WAVEFORMS[args.action]}
    entry = build_entry(args.action, channel=args.channel, force=args.force, torque=args.torque,
                        start_s=args.start_s, duration_s=args.duration_s, **values)
    corr = args.id or uuid.uuid4().hex[:12]
    doc = {"version": 1, "id": corr, "disturbances": [entry]}
    _, nonfinite = sanitize(doc)  # the channel takes finite numbers only: say which one is not
    if nonfinite:
        path, word = next(iter(nonfinite.items()))
        name = {"nan": "NaN", "inf": "Infinity", "-inf": "-Infinity"}[word]
        raise LocalReject(f"{path}: {name} is not a JSON number (numbers must be finite; "
                          f"checked here; nothing sent)")
    text = dumps(doc)
    try:
        parse_document(text, _STRUCTURAL)
    except DisturbanceError as exc:
        raise LocalReject(f"{exc} (checked here; nothing sent)") from None
    if args.print:
        print(text)
    return text.encode(), corr


def _schema(args) -> int:
    from quadsto_sitl.disturbance_schema import document_schema
    from quadsto_sitl.disturbances import DisturbanceError, load_bounds
    from quadsto_sitl.params import ConfigError
    try:
        bounds = load_bounds(args.disturbance_bounds)
    except (ConfigError, DisturbanceError) as exc:
        print(f"quadsto-gcs disturb schema: {exc}", file=sys.stderr)
        return EXIT_USAGE
    text = dumps(document_schema(bounds), indent=2) + "\n"
    if args.out is None:
        sys.stdout.write(text)
        return EXIT_OK
    try:
        write_text(args.out, text, inputs=[args.disturbance_bounds] if args.disturbance_bounds
                   else [], force=args.overwrite)
    except OutputError as exc:
        print(f"quadsto-gcs disturb schema: {exc}", file=sys.stderr)
        return EXIT_USAGE
    except OSError as exc:
        print(f"quadsto-gcs disturb schema: {args.out}: {exc.strerror}", file=sys.stderr)
        return EXIT_USAGE
    return EXIT_OK


def run(args) -> int:
    """Execute `quadsto-gcs disturb ACTION`; returns the exit status."""
    if args.action == "schema":
        return _schema(args)
    try:  # everything that can be checked here is, before any network I/O
        name, connect, timeout_s, payload = _checked(args)
    except LocalError as exc:
        print(f"quadsto-gcs disturb: {exc}", file=sys.stderr)
        return EXIT_USAGE
    except LocalReject as exc:
        print(f"rejected: {exc}", file=sys.stderr)
        return EXIT_REJECTED
    # a bad --zenoh-config raises ChannelError here (exit 3, as before), still before any I/O
    client = DisturbClient(name, connect=connect, config_path=args.zenoh_config)
    client.open()
    try:
        if args.action == "watch":
            return _watch(client, args.count, timeout_s)
        alive_s = 5.0 if timeout_s is None else timeout_s
        if not client.wait_alive(alive_s):
            from .vehicles import alive_hint
            where = connect or args.zenoh_config
            scan = ([connect] if connect else []) + [
                zenoh_endpoint_for(i) for i in range(16) if zenoh_endpoint_for(i) != connect]
            print(f"quadsto-gcs disturb: no vehicle {name!r} reachable at {where} within "
                  f"{alive_s:g} s" + alive_hint(scan, name), file=sys.stderr)
            return EXIT_NO_ANSWER
        if args.action == "show":
            return _show(client, name, timeout_s)
        if args.action == "clear":
            ev = client.send(b"", timeout_s=timeout_s, clear=True)
        else:
            payload, corr = payload
            ev = client.send(payload, timeout_s=timeout_s, corr_id=corr,
                             applied=getattr(args, "wait_applied", False))
        if getattr(args, "wait_applied", False) and ev is not None and ev["event"] == "accepted":
            print(f"quadsto-gcs disturb: accepted at sim time {ev['sim_time_s']:.6f} s but not "
                  f"applied within {timeout_s:g} s: is the vehicle stepping? (in lockstep it "
                  f"steps only when its controller answers)", file=sys.stderr)
            return EXIT_NO_ANSWER
        return _report(ev, timeout_s)
    finally:
        client.close()


def _checked(args) -> tuple[str, str | None, float | None, tuple | None]:
    """(vehicle name, endpoint, timeout, (payload, corr) or None), all checked locally."""
    try:
        check_instance(args.instance)
        if args.zenoh_endpoint is not None:
            check_zenoh_endpoint(args.zenoh_endpoint)
    except ValueError as exc:
        raise LocalError(str(exc)) from None
    if args.timeout_s is not None and not (math.isfinite(args.timeout_s) and args.timeout_s > 0):
        raise LocalError(f"--timeout-s must be > 0, got {args.timeout_s}")
    if getattr(args, "count", None) is not None and args.count < 1:
        raise LocalError(f"--count must be >= 1, got {args.count}")
    name = args.vehicle_name or vehicle_name_for(args.instance)
    if not name or any(c in name for c in "/*$?#") or not name.isprintable():
        raise LocalError(f"--vehicle-name {name!r} is not a valid key chunk (no / * $ ? #)")
    if args.zenoh_config is not None and not Path(args.zenoh_config).is_file():
        raise LocalError(f"--zenoh-config {args.zenoh_config}: no such file")
    connect = args.zenoh_endpoint or (None if args.zenoh_config
                                      else zenoh_endpoint_for(args.instance))
    timeout_s = args.timeout_s if args.timeout_s is not None else (
        None if args.action == "watch" else 5.0)
    payload = _payload_for(args) if args.action not in ("watch", "show", "clear") else None
    return name, connect, timeout_s, payload


def _show(client: DisturbClient, name: str, timeout_s: float) -> int:
    try:
        reply = client.show(timeout_s)
    except IdentityError as exc:
        print(f"quadsto-gcs disturb: {exc}", file=sys.stderr)
        return EXIT_NO_ANSWER
    if client.foreign_repliers:
        print(f"quadsto-gcs disturb: ignored {len(client.foreign_repliers)} reply(ies) from "
              f"Zenoh session(s) {', '.join(client.foreign_repliers)}, not vehicle {name!r}'s: "
              f"someone else answers on {client.keys['disturbance']} ({OPEN_NETWORK_HINT})",
              file=sys.stderr)
    if reply is None:
        print("quadsto-gcs disturb: the vehicle did not answer the query", file=sys.stderr)
        return EXIT_NO_ANSWER
    print(dumps(reply, indent=2))
    return EXIT_OK


def _report(ev: dict | None, timeout_s: float) -> int:
    if ev is None:
        print(f"quadsto-gcs disturb: no answer from the vehicle within {timeout_s:g} s (with "
              f"access control, this user may not be allowed to put)", file=sys.stderr)
        return EXIT_NO_ANSWER
    if ev["event"] == "rejected":
        print(f"rejected: {ev.get('reason')}", file=sys.stderr)
        return EXIT_REJECTED
    what = "clear" if ev.get("action") == "clear" else "document"
    print(f"{ev['event']}: {what} {ev.get('id')} at sim time {ev.get('sim_time_s'):.6f} s"
          + (f", starts {ev['start_s']}" if ev.get("start_s") else ""))
    return EXIT_OK


def _watch(client: DisturbClient, count: int | None, timeout_s: float | None) -> int:
    deadline = None if timeout_s is None else time.monotonic() + timeout_s
    n = 0
    while count is None or n < count:
        left = 1.0 if deadline is None else deadline - time.monotonic()
        if left <= 0:
            break
        ev = client.next_event(min(left, 1.0))
        if ev is None:
            continue
        print(dumps(ev), flush=True)
        n += 1
    return EXIT_OK

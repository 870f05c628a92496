"""`quadsto-gcs export RUN.tlog --to mcap|csv`: a flight for Foxglove, PlotJuggler or a spreadsheet.

Topics (one per message type and system, plus what the paper's figures show):

    /mavlink/sys<N>/<TYPE>   every MAVLink message as pymavlink decodes it (fields by name,
                             char arrays as text, NaN/inf as null), plus "compid"
    /paper/state             the vehicle's state in the paper frame (z up), one per
                             LOCAL_POSITION_NED step, with the latest ATTITUDE at or before it:
                             t_s (boot time), phi theta psi x y z, their rates (null where the
                             vehicle sends NaN, e.g. --sensors partial)
    /controller/estimate     the offboard controller's STO estimates (DEBUG_FLOAT_ARRAY "sto"
                             [0:12]: velocity then position estimates), when in the log
    /controller/reference    the references it tracked ([12:18]), when in the log

Every message's log time is the tlog record's time (receive/send time, Unix ns); "t_s" in the
derived topics is the vehicle's boot time (simulated time in lockstep). MCAP carries a JSON
Schema per topic (schema encoding "jsonschema", message encoding "json"), so Foxglove and
PlotJuggler show field names and types; CSV writes one file per topic into a directory, first
column log_time_s, arrays flattened as name[i].
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Iterator

from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from quadsto_sitl import frames, jsonout
from quadsto_sitl.mavwire.tlog import TlogError, TlogStats, iter_tlog
from quadsto_sitl.model import STATE_NAMES
from quadsto_sitl.safe_output import OutputError, atomic_dir, atomic_file, sigterm_as_exit

__all__ = ["Record", "records", "write_mcap", "write_csv", "add_arguments", "run"]

EXIT_OK, EXIT_BAD_INPUT = 0, 2
STO_NAME = "sto"
_RATE_NAMES = tuple("d" + n for n in STATE_NAMES)
_INT_TYPES = {"int8_t", "uint8_t", "int16_t", "uint16_t", "int32_t", "uint32_t", "int64_t",
              "uint64_t", "uint8_t_mavlink_version"}


@dataclass(frozen=True)
class Record:
    """One exported message: topic, its schema name, Unix time in ns, the JSON object."""

    topic: str
    schema_name: str
    log_time_ns: int
    data: dict


def _nullable(kind: str) -> dict:
    return {"type": [kind, "null"]}


def _number_obj(title: str, names) -> dict:
    props = {"t_s": {"type": "number", "description": "vehicle boot time, s"}}
    props.update({n: _nullable("number") for n in names})
    return {"type": "object", "title": title, "properties": props}


def _derived_schemas() -> dict[str, dict]:
    est = [f"{n}_rate_hat" for n in STATE_NAMES] + [f"{n}_hat" for n in STATE_NAMES]
    return {"quadsto.PaperState": _number_obj("paper-frame state (z up), rad and m",
                                              STATE_NAMES + _RATE_NAMES),
            "quadsto.StoEstimate": _number_obj("STO estimates: rates then positions", est),
            "quadsto.Reference": _number_obj("references the controller tracked", STATE_NAMES)}


def mavlink_schema(msg) -> dict:
    """The JSON Schema of a pymavlink message class (field types and units from the XML)."""
    props: dict = {"compid": {"type": "integer"}}
    units = getattr(msg, "fieldunits_by_name", {}) or {}
    alens = dict(zip(msg.ordered_fieldnames, msg.array_lengths))  # wire order, not XML order
    for name, ftype in zip(msg.fieldnames, msg.fieldtypes):
        alen = alens[name]
        if ftype == "char":
            s: dict = {"type": "string"}
        else:
            scalar = ("integer" if ftype in _INT_TYPES else "number")
            s = _nullable(scalar) if scalar == "number" else {"type": scalar}
            if alen:
                s = {"type": "array", "items": s, "maxItems": alen}
        if name in units:
            s["description"] = units[name]
        props[name] = s
    return {"type": "object", "title": f"MAVLink {msg.msgname}", "properties": props}


def _clean(v):
    if isinstance(v, float):
        return v if math.isfinite(v) else None
    if isinstance(v, (bytes, bytearray)):
        return list(v)
    if isinstance(v, (list, tuple)):
        return [_clean(x) for x in v]
    return v


def _mav_dict(m) -> dict:
    d = {"compid": m.get_srcComponent()}
    for name, ftype in zip(m.fieldnames, m.fieldtypes):
        v = getattr(m, name)
        if isinstance(v, bytes) and ftype == "char":
            v = v.decode("utf-8", "replace")
        d[name] = _clean(v)
    return d


def _opt(x: float):
    return float(x) if math.isfinite(x) else None


def records(path: str | Path, stats: TlogStats | None = None,
            sysid: int | None = None) -> Iterator[tuple[Record, object]]:
    """(Record, pymavlink class or None) for every frame and every derived sample, in file order.

    The paper state follows vehicle `sysid` (default: the first autopilot HEARTBEAT heard;
    before that, states are not derived).
    """
    att = None
    last_state_ms = None
    for wall_s, m in iter_tlog(path, stats):
        ns = int(round(wall_s * 1e9))
        kind = m.get_type()
        src = m.get_srcSystem()
        yield Record(f"/mavlink/sys{src}/{kind}", f"mavlink.{kind}", ns, _mav_dict(m)), type(m)
        if sysid is None and kind == "HEARTBEAT" and m.get_srcComponent() == 1 \
                and m.type != mavlink2.MAV_TYPE_GCS:
            sysid = src
        if kind == "DEBUG_FLOAT_ARRAY" and m.name == STO_NAME:
            t_s = m.time_usec * 1e-6
            vals = [_opt(x) for x in m.data[:18]]
            est = [f"{n}_rate_hat" for n in STATE_NAMES] + [f"{n}_hat" for n in STATE_NAMES]
            yield Record("/controller/estimate", "quadsto.StoEstimate", ns,
                         {"t_s": t_s, **dict(zip(est, vals[:12]))}), None
            yield Record("/controller/reference", "quadsto.Reference", ns,
                         {"t_s": t_s, **dict(zip(STATE_NAMES, vals[12:18]))}), None
            continue
        if src != sysid:
            continue
        if kind == "ATTITUDE":
            att = m
        elif kind == "LOCAL_POSITION_NED" and att is not None and \
                att.time_boot_ms <= m.time_boot_ms and m.time_boot_ms != last_state_ms:
            last_state_ms = m.time_boot_ms  # a vehicle sends each step on both links
            yield Record("/paper/state", "quadsto.PaperState", ns,
                         {"t_s": m.time_boot_ms * 1e-3, **_paper_state(att, m)}), None


def _paper_state(att, lpos) -> dict:
    phi, theta, psi = frames.euler_paper_from_ned(att.roll, att.pitch, att.yaw)
    rates = frames.euler_rates_from_body_rates(
        phi, theta, *frames.body_flu_from_frd((att.rollspeed, att.pitchspeed, att.yawspeed)))
    pos = frames.vec_paper_from_ned((lpos.x, lpos.y, lpos.z))
    vel = frames.vec_paper_from_ned((lpos.vx, lpos.vy, lpos.vz))
    vals = [phi, theta, psi, *pos, *rates, *vel]
    return {n: _opt(v) for n, v in zip(STATE_NAMES + _RATE_NAMES, vals)}


def _schema_for(rec: Record, cls) -> dict:
    return mavlink_schema(cls) if cls is not None else _derived_schemas()[rec.schema_name]


def _no_frames(tlog, st: TlogStats) -> TlogError:
    return TlogError(f"{tlog}: no MAVLink frame in this file (nothing written; "
                     f"{st.skipped_bytes} bytes skipped)")


def write_mcap(tlog: str | Path, out: str | Path, sysid: int | None = None,
               force: bool = False) -> dict:
    """Write the MCAP file; return {"messages": {topic: count}, "tlog": reader counters}.

    Written beside `out` and renamed when complete (quadsto_sitl.safe_output): `out` equal to
    `tlog` or existing (without `force`) is refused (OutputError), and a log without a frame
    raises TlogError with `out` untouched."""
    from mcap.writer import Writer
    st = TlogStats()
    counts: dict[str, int] = {}
    channels: dict[str, int] = {}
    with atomic_file(out, inputs=[tlog], force=force) as f:
        w = Writer(f)
        w.start(profile="", library="quadsto-sitl export")
        for rec, cls in records(tlog, st, sysid):
            ch = channels.get(rec.topic)
            if ch is None:
                sid = w.register_schema(rec.schema_name, "jsonschema",
                                        jsonout.dumps(_schema_for(rec, cls)).encode())
                ch = channels[rec.topic] = w.register_channel(rec.topic, "json", sid)
            w.add_message(ch, log_time=rec.log_time_ns, publish_time=rec.log_time_ns,
                          data=json.dumps(rec.data, allow_nan=False).encode(),
                          sequence=counts.get(rec.topic, 0))
            counts[rec.topic] = counts.get(rec.topic, 0) + 1
        if not counts:
            raise _no_frames(tlog, st)
        w.finish()
    return _summary(counts, st)


def _flat(data: dict) -> dict:
    out = {}
    for k, v in data.items():
        if isinstance(v, list):
            out.update({f"{k}[{i}]": x for i, x in enumerate(v)})
        else:
            out[k] = "" if v is None else v
    return out


def csv_name(topic: str) -> str:
    """/mavlink/sys1/ATTITUDE -> mavlink_sys1_ATTITUDE.csv"""
    return topic.strip("/").replace("/", "_") + ".csv"


def write_csv(tlog: str | Path, out_dir: str | Path, sysid: int | None = None,
              force: bool = False) -> dict:
    """One CSV per topic in `out_dir`; columns log_time_s then the (flattened) fields.

    Filled as a temporary folder beside `out_dir`, which becomes it when complete (with
    `force`, an existing `out_dir` gets each file replaced whole); refusals as write_mcap's."""
    with atomic_dir(out_dir, inputs=[tlog], force=force) as tmp:
        return _write_csv_into(tlog, tmp, sysid)


def _write_csv_into(tlog, out_dir: Path, sysid: int | None) -> dict:
    st = TlogStats()
    counts: dict[str, int] = {}
    files: dict[str, tuple] = {}
    try:
        for rec, cls in records(tlog, st, sysid):
            row = {"log_time_s": f"{rec.log_time_ns * 1e-9:.6f}", **_flat(rec.data)}
            if rec.topic not in files:
                # a new file in the writer's own temporary folder (safe_output.atomic_dir)
                fh = open(out_dir / csv_name(rec.topic), "x", newline="")
                cols = ["log_time_s"] + list(_flat(_columns(rec, cls)))
                wr = csv.DictWriter(fh, cols, extrasaction="ignore", restval="")
                wr.writeheader()
                files[rec.topic] = (fh, wr)
            files[rec.topic][1].writerow(row)
            counts[rec.topic] = counts.get(rec.topic, 0) + 1
    finally:
        for fh, _ in files.values():
            fh.close()
    if not counts:
        raise _no_frames(tlog, st)
    return _summary(counts, st)


def _columns(rec: Record, cls) -> dict:
    """A dict with every column of the topic (arrays at full length) for the CSV header."""
    props = _schema_for(rec, cls)["properties"]
    return {k: [None] * s["maxItems"] if s.get("type") == "array" else None
            for k, s in props.items()}


def _summary(counts: dict, st: TlogStats) -> dict:
    return {"messages": dict(sorted(counts.items())),
            "tlog": {"frames": st.frames, "unknown_frames": st.unknown,
                     "skipped_bytes": st.skipped_bytes,
                     "truncated_tail_bytes": st.truncated_tail_bytes}}


# ---------------------------------------------------------------------------- CLI

def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("tlog", help="telemetry log (quadsto, MAVProxy or QGroundControl .tlog)")
    p.add_argument("--to", required=True, choices=("mcap", "csv"),
                   help="mcap: one file for Foxglove / PlotJuggler; csv: a directory, one file "
                        "per topic")
    p.add_argument("--out", default=None, metavar="PATH",
                   help="output file (mcap, default RUN.mcap) or directory (csv, default "
                        "RUN_csv)")
    p.add_argument("--sysid", type=int, default=None,
                   help="vehicle whose paper-frame state is derived (default: the first "
                        "autopilot in the log)")
    p.add_argument("--force", action="store_true",
                   help="replace an existing --out (never the input tlog)")
    p.add_argument("--json", action="store_true", help="print the summary as JSON")


def run(args) -> int:
    tlog = Path(args.tlog)
    if not tlog.is_file():
        print(f"quadsto-gcs export: {tlog}: no such file", file=sys.stderr)
        return EXIT_BAD_INPUT
    out = Path(args.out) if args.out else tlog.with_name(
        tlog.stem + (".mcap" if args.to == "mcap" else "_csv"))
    try:
        with sigterm_as_exit():  # a stopped export removes its temporary, as on Ctrl-C
            doc = (write_mcap if args.to == "mcap" else write_csv)(tlog, out, args.sysid,
                                                                  force=args.force)
    except (TlogError, OutputError) as exc:
        print(f"quadsto-gcs export: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except OSError as exc:
        print(f"quadsto-gcs export: {exc.filename or out}: {exc.strerror}", file=sys.stderr)
        return EXIT_BAD_INPUT
    doc["out"] = str(out)
    if args.json:
        print(jsonout.dumps(doc))
    else:
        n = sum(doc["messages"].values())
        print(f"{out}: {n} messages on {len(doc['messages'])} topics "
              f"({doc['tlog']['skipped_bytes']} tlog bytes skipped)")
    return EXIT_OK

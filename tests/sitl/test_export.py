"""`quadsto-gcs export`: MCAP and CSV from a tlog, read back and checked against the tlog.

The MCAP file is read with the `mcap` package's reader: one channel per message type and
system with a JSON Schema that validates every message (jsonschema), message counts equal to
the tlog reader's, values equal to pymavlink's decode of the same frames (float32 as sent),
paper-frame states equal to quadsto_sitl.frames applied to the telemetry, the controller's
STO estimates and references when logged. CSV: the same counts and values per topic file.
"""

from __future__ import annotations

import csv
import json
import subprocess
import sys
from collections import Counter

import jsonschema
import numpy as np
import pytest
from mcap.reader import make_reader

from gcs_tools.cli import main as gcs_main
from gcs_tools.export import csv_name, write_csv, write_mcap
from quadsto_sitl.mavwire.tlog import TlogStats, iter_tlog
from quadsto_sitl import frames
from test_report import synthetic_tlog


def _tlog_counts(path) -> Counter:
    return Counter(f"/mavlink/sys{m.get_srcSystem()}/{m.get_type()}" for _, m in iter_tlog(path))


def _read_mcap(path):
    out: dict[str, list] = {}
    schemas: dict[str, dict] = {}
    with open(path, "rb") as f:
        reader = make_reader(f)
        for schema, channel, message in reader.iter_messages():
            assert channel.message_encoding == "json" and schema.encoding == "jsonschema"
            schemas.setdefault(channel.topic, json.loads(schema.data))
            out.setdefault(channel.topic, []).append((message.log_time,
                                                      json.loads(message.data)))
    return out, schemas


@pytest.fixture
def flight_tlog(tmp_path):
    path = tmp_path / "f.tlog"
    synthetic_tlog(path, sto=True, junk=True, duration_s=5.0)
    return path


def test_mcap_counts_values_and_schemas_match_the_tlog(flight_tlog, tmp_path):
    out = tmp_path / "f.mcap"
    doc = write_mcap(flight_tlog, out)
    msgs, schemas = _read_mcap(out)
    want = _tlog_counts(flight_tlog)
    assert {t: len(v) for t, v in msgs.items() if t.startswith("/mavlink/")} == dict(want)
    assert doc["messages"] == {t: len(v) for t, v in msgs.items()}
    assert doc["tlog"]["skipped_bytes"] > 0 and doc["tlog"]["unknown_frames"] == 1  # the junk
    for topic, items in msgs.items():
        v = jsonschema.Draft202012Validator(schemas[topic])
        for _, data in items:
            v.validate(data)
    # values: ATTITUDE as pymavlink decodes the same frames, log time = the record's time
    ref = [(ts, m) for ts, m in iter_tlog(flight_tlog)
           if m.get_type() == "ATTITUDE" and m.get_srcSystem() == 1]
    got = msgs["/mavlink/sys1/ATTITUDE"]
    assert [t for t, _ in got] == [int(round(ts * 1e9)) for ts, _ in ref]
    for (_, d), (_, m) in zip(got, ref):
        assert (d["time_boot_ms"], d["roll"], d["pitch"], d["yaw"], d["compid"]) == \
            (m.time_boot_ms, m.roll, m.pitch, m.yaw, 1)
    # the paper-frame state: one per LOCAL_POSITION_NED step, from frames' conversions
    states = msgs["/paper/state"]
    lpos = [m for _, m in iter_tlog(flight_tlog)
            if m.get_type() == "LOCAL_POSITION_NED" and m.get_srcSystem() == 1]
    atts = {m.time_boot_ms: m for _, m in ref}
    assert len(states) == len(lpos)
    for (_, s), p in zip(states, lpos):
        a = atts[p.time_boot_ms]
        assert s["t_s"] == p.time_boot_ms * 1e-3
        assert (s["phi"], s["theta"], s["psi"]) == pytest.approx(
            frames.euler_paper_from_ned(a.roll, a.pitch, a.yaw), abs=0)
        assert [s["x"], s["y"], s["z"]] == list(frames.vec_paper_from_ned((p.x, p.y, p.z)))
    # the controller's estimates and references (DEBUG_FLOAT_ARRAY "sto")
    sto = [m for _, m in iter_tlog(flight_tlog) if m.get_type() == "DEBUG_FLOAT_ARRAY"]
    est, refs = msgs["/controller/estimate"], msgs["/controller/reference"]
    assert len(est) == len(refs) == len(sto) > 0
    for (_, e), (_, r), m in zip(est, refs, sto):
        assert e["t_s"] == m.time_usec * 1e-6 and e["x_rate_hat"] == m.data[3]
        assert [r[n] for n in ("phi", "theta", "psi", "x", "y", "z")] == list(m.data[12:18])


def test_nan_telemetry_is_null_not_invalid_json(tmp_path):
    from pymavlink.dialects.v20 import common as m2
    from quadsto_sitl.mavwire.tlog import TlogWriter
    mav = m2.MAVLink(None, srcSystem=1, srcComponent=1)
    nan = float("nan")
    with TlogWriter(tmp_path / "n.tlog") as w:
        hb = mav.heartbeat_encode(2, 12, 0, 0, 3)
        hb.pack(mav)
        w.write_message(hb, 1.7e9)
        for k in range(3):
            a = mav.attitude_encode(k, 0.1, 0.0, 0.0, nan, nan, nan)
            a.pack(mav)
            p = mav.local_position_ned_encode(k, 1.0, 0.0, -2.0, nan, nan, nan)
            p.pack(mav)
            w.write_message(a, 1.7e9 + k)
            w.write_message(p, 1.7e9 + k)
    write_mcap(tmp_path / "n.tlog", tmp_path / "n.mcap")
    msgs, _ = _read_mcap(tmp_path / "n.mcap")
    assert msgs["/mavlink/sys1/ATTITUDE"][0][1]["rollspeed"] is None
    s = msgs["/paper/state"][0][1]
    assert s["dx"] is None and s["dphi"] is None and s["z"] == pytest.approx(2.0)


def test_csv_has_the_same_counts_and_values(flight_tlog, tmp_path):
    doc = write_csv(flight_tlog, tmp_path / "csv")
    want = _tlog_counts(flight_tlog)
    for topic, n in want.items():
        with open(tmp_path / "csv" / csv_name(topic), newline="") as f:
            rows = list(csv.DictReader(f))
        assert len(rows) == n == doc["messages"][topic]
    with open(tmp_path / "csv" / "mavlink_sys1_ATTITUDE.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    ref = [m for _, m in iter_tlog(flight_tlog)
           if m.get_type() == "ATTITUDE" and m.get_srcSystem() == 1]
    assert [float(r["roll"]) for r in rows] == [m.roll for m in ref]
    with open(tmp_path / "csv" / "mavlink_sys245_DEBUG_FLOAT_ARRAY.csv", newline="") as f:
        row = next(csv.DictReader(f))
    assert "data[57]" in row and row["name"] == "sto"
    with open(tmp_path / "csv" / "paper_state.csv", newline="") as f:
        assert len(list(csv.DictReader(f))) == doc["messages"]["/paper/state"]


def test_cli_export_and_its_errors(flight_tlog, tmp_path, capsys):
    assert gcs_main(["export", str(flight_tlog), "--to", "mcap", "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["out"] == str(flight_tlog.with_suffix(".mcap"))
    assert sum(doc["messages"].values()) > 1000
    assert gcs_main(["export", str(tmp_path / "missing.tlog"), "--to", "csv"]) == 2
    assert "missing.tlog: no such file" in capsys.readouterr().err
    empty = tmp_path / "empty.tlog"
    empty.write_bytes(b"\0" * 100)
    assert gcs_main(["export", str(empty), "--to", "mcap"]) == 2
    assert "no MAVLink frame" in capsys.readouterr().err
    assert not (tmp_path / "empty.mcap").exists()
    r = subprocess.run([sys.executable, "-m", "gcs_tools.cli", "export", str(flight_tlog),
                        "--to", "parquet"], capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and "invalid choice: 'parquet'" in r.stderr


@pytest.mark.sitl
def test_a_real_flight_exports_with_the_controller_topics(sitl_flight, tmp_path):
    flight = sitl_flight(duration_s=2.0)
    out = tmp_path / "v.mcap"
    doc = write_mcap(flight.tlog, out)
    msgs, _ = _read_mcap(out)
    st = TlogStats()
    n_frames = sum(1 for _ in iter_tlog(flight.tlog, st))
    assert sum(len(v) for t, v in msgs.items() if t.startswith("/mavlink/")) == n_frames
    n_sto = sum(1 for _, m in iter_tlog(flight.tlog) if m.get_type() == "DEBUG_FLOAT_ARRAY")
    assert len(msgs["/controller/estimate"]) == n_sto > 50  # the daemon's estimate stream
    # the derived state equals the measurement the daemon itself used (DEBUG_FLOAT_ARRAY [18:24])
    states = {round(s["t_s"], 6): s for _, s in msgs["/paper/state"]}
    meas = [(round(m.time_usec * 1e-6, 6), m.data[18:24]) for _, m in iter_tlog(flight.tlog)
            if m.get_type() == "DEBUG_FLOAT_ARRAY"]
    checked = 0
    for t, q in meas:
        if t in states:
            s = states[t]
            assert [s[n] for n in ("phi", "theta", "psi", "x", "y", "z")] == \
                pytest.approx(list(q), abs=1e-6)
            checked += 1
    assert checked > 50
    assert doc["tlog"]["skipped_bytes"] == 0

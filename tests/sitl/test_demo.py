"""`quadsto-sitl demo` end to end: real processes, the run folder, the metrics, the cleanup."""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from quadsto_sitl.procs import pair_cpu

pytestmark = [pytest.mark.sitl]

FIGURES = ("tracking.png", "path3d.png", "errors.png", "sto.png")


def _gone(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return True
    return Path(f"/proc/{pid}/stat").read_text().split(") ")[1].startswith("Z")


def _children(pid: int) -> set[int]:
    out = set()
    for task in Path(f"/proc/{pid}/task").glob("*"):
        try:
            out |= {int(c) for c in (task / "children").read_text().split()}
        except OSError:
            pass
    return out


def test_demo_writes_the_run_folder_and_stops_its_processes(tmp_path):
    out = tmp_path / "run"
    r = subprocess.run([sys.executable, "-m", "quadsto_sitl.cli", "demo", "--out", str(out),
                        "--json", "--duration-s", "8"], capture_output=True, text=True,
                       timeout=170)
    assert r.returncode == 0, r.stderr[-3000:]
    doc = json.loads(r.stdout)
    assert json.loads((out / "metrics.json").read_text()) == doc
    for name in ("vehicle.tlog", "gcs.tlog", "report.md", "disturbance.json", *FIGURES):
        assert (out / name).stat().st_size > 0, name
    for name in FIGURES:
        assert (out / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    d = doc["demo"]
    assert d["cpu"] == pair_cpu(0)  # lockstep: vehicle and daemon share one core by default
    assert d["disturbance_event"]["event"] == "accepted"
    assert [e["channel"] for e in d["disturbance"]["disturbances"]] == \
        ["roll", "pitch", "yaw", "x", "y", "z"]
    assert doc["observer_estimates"] and doc["attitude_reference"].startswith("controller")
    assert doc["samples"] == doc["daemon"]["steps"]  # every control step from the tlog
    for s, m in doc["metrics"].items():  # the report of the tlog = the daemon's own sums
        for k in ("ise", "iae"):
            assert m[k] == pytest.approx(doc["daemon"][k][s], rel=1e-5), (s, k)
    assert math.isfinite(doc["position_rms_m"]) and doc["position_rms_m"] < 0.1
    text = (out / "report.md").read_text()
    assert "case-3 disturbance" in text and "Disturbance applied: 6 entries" in text
    assert "![sto](sto.png)" in text
    for pid in d["pids"].values():
        assert pid is None or _gone(pid), pid


def test_ctrl_c_stops_every_process(tmp_path):
    out = tmp_path / "run"
    proc = subprocess.Popen([sys.executable, "-m", "quadsto_sitl.cli", "demo", "--out", str(out),
                             "--duration-s", "120"], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, start_new_session=True)
    try:
        deadline = time.monotonic() + 90
        kids: set[int] = set()
        while time.monotonic() < deadline:  # vehicle + daemon running, the flight under way
            kids |= _children(proc.pid)
            tlog = out / "vehicle.tlog"
            if len(kids) >= 2 and tlog.exists() and tlog.stat().st_size > 200_000:
                break
            assert proc.poll() is None, proc.communicate()[1][-3000:]
            time.sleep(0.1)
        else:
            pytest.fail("the demo never got flying")
        os.kill(proc.pid, signal.SIGINT)  # what Ctrl-C sends (to the demo only)
        _, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            os.kill(proc.pid, signal.SIGKILL)
            proc.wait()
    assert proc.returncode == 130, err[-3000:]
    assert "interrupted" in err
    assert kids and all(_gone(pid) for pid in kids), kids

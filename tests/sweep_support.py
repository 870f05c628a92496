"""Shared helpers for the sweep tests: small specs, the CLI in a subprocess, reading tables."""

from __future__ import annotations

import json
import os
import shlex
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq

from quadsto_sitl.sweep.store import deterministic_columns

REPO = Path(__file__).resolve().parents[1]

# 12 short runs: a 2-point controller grid x 6 samples of mass, inertia and disturbance.
SMALL_SPEC = """
[sweep]
name = "small"
base = "case3"
runs = {runs}
seed = 11
chunk_runs = {chunk}
settle_s = 1.0

[set]
"sim.duration_s" = {duration}
"sim.dt" = 0.0005
"observer.kind" = "implicit"

[vary."plant.mass_kg"]
dist = "uniform"
low = -0.3
high = 0.3
relative = true

[vary."plant.ixx_kgm2"]
dist = "normal"
mean = 0.0
std = 0.2
clip = [-0.5, 0.5]
relative = true

[vary."disturbance.frequency_hz"]
dist = "log-uniform"
low = 0.1
high = 5.0

[vary."controller.kind"]
grid = ["bsmc", "stc"]

[success]
position_rms_settled_m = {{ max = 0.05 }}
"""


def write_spec(folder: Path, runs: int = 12, chunk: int = 2, duration: float = 2.0,
               name: str = "spec.toml", text: str | None = None) -> Path:
    p = folder / name
    p.write_text(text if text is not None else SMALL_SPEC.format(runs=runs, chunk=chunk,
                                                                 duration=duration))
    return p


def env() -> dict:
    e = dict(os.environ)
    e["PYTHONPATH"] = str(REPO) + (os.pathsep + e["PYTHONPATH"] if e.get("PYTHONPATH") else "")
    return e


def cli(*args, timeout: float = 300) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "quadsto_sitl.cli", *map(str, args)],
                          capture_output=True, text=True, timeout=timeout, env=env(), cwd=REPO)


def table(out: Path):
    return pq.read_table(out / "runs.parquet")


def same_table(a, b) -> bool:
    """Every column but the wall time equal bit for bit (floats compared as their bits)."""
    a, b = deterministic_columns(a), deterministic_columns(b)
    if a.column_names != b.column_names or a.num_rows != b.num_rows:
        return False
    for name in a.column_names:
        x, y = a.column(name).to_numpy(), b.column(name).to_numpy()
        if x.dtype.kind == "f":
            if x.dtype != y.dtype or not np.array_equal(x.view(np.int64), y.view(np.int64)):
                return False
        elif list(x) != list(y):
            return False
    return True


def replay(command: str) -> dict:
    """Run a report's replay command (quadsto-sitl ... ) and return its JSON."""
    argv = shlex.split(command)
    assert argv[0] == "quadsto-sitl"
    p = cli(*argv[1:])
    assert p.returncode == 0, p.stderr
    return json.loads(p.stdout)


def children(pid: int) -> set[int]:
    """Every descendant of pid (from /proc/PID/task/*/children)."""
    out, todo = set(), [pid]
    while todo:
        p = todo.pop()
        try:
            tasks = os.listdir(f"/proc/{p}/task")
        except OSError:
            continue
        for t in tasks:
            try:
                with open(f"/proc/{p}/task/{t}/children") as fh:
                    kids = {int(x) for x in fh.read().split()}
            except OSError:
                continue
            todo += sorted(kids - out)
            out |= kids
    return out


def alive(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/stat") as fh:
            return fh.read().rsplit(")", 1)[1].split()[0] != "Z"
    except OSError:
        return False


def wait_chunks(out: Path, n: int, proc, timeout_s: float = 180) -> int:
    deadline = time.monotonic() + timeout_s
    chunks = out / "chunks"
    while time.monotonic() < deadline and proc.poll() is None:
        k = len(list(chunks.glob("[0-9]*.parquet"))) if chunks.exists() else 0
        if k >= n:
            return k
        time.sleep(0.05)
    raise AssertionError(f"{n} chunks not written (exit {proc.poll()})")

"""`--help` of the three commands loads none of the heavy libraries (numerics, MAVLink,
Zenoh, plotting), a chosen sub-command still gets its full parser, and `simulate` loads only
what it uses: no scipy.linalg (quadsto_sitl.jit_target defers it), no plotting, MAVLink, Zenoh
or data-frame libraries, with the same numbers as a process where numba imported SciPy."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

HEAVY = ("numpy", "numba", "pymavlink", "zenoh", "matplotlib", "scipy", "rich")

PROBE = r"""
import contextlib, io, json, os, sys
mod = __import__(sys.argv[1], fromlist=["main"])
out = io.StringIO()
with contextlib.redirect_stdout(out):
    try:
        code = mod.main(sys.argv[2:])
    except SystemExit as exc:
        code = exc.code
print(json.dumps({"code": code, "help": out.getvalue(), "modules": sorted(sys.modules),
                  "threads": len(os.listdir("/proc/self/task")),
                  "blas_env": "OPENBLAS_NUM_THREADS" in os.environ,
                  "loaded": sorted({m.split(".")[0] for m in sys.modules})}))
"""


def _probe(module: str, *argv: str, first: str = "") -> dict:
    out = subprocess.run([sys.executable, "-c", first + PROBE, module, *argv], capture_output=True,
                         text=True, timeout=120, check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


@pytest.mark.parametrize("module, words", [
    ("quadsto_sitl.cli", ("simulate", "paper", "offboard", "demo")),
    ("vehicle.cli", ("--clock", "--instance", "--sensors")),
    ("gcs_tools.cli", ("disturb", "monitor", "report")),
])
def test_help_loads_no_heavy_library(module, words):
    doc = _probe(module, "--help")
    assert doc["code"] == 0
    for w in words:
        assert w in doc["help"]
    assert not set(HEAVY) & set(doc["loaded"]), set(HEAVY) & set(doc["loaded"])


def test_subcommand_help_is_complete():
    doc = _probe("quadsto_sitl.cli", "offboard", "--help")
    assert doc["code"] == 0 and "--connect" in doc["help"] and "--estimator" in doc["help"]
    doc = _probe("gcs_tools.cli", "disturb", "--help")
    assert doc["code"] == 0 and "sinusoid" in doc["help"]


def test_unknown_subcommand_is_a_usage_error():
    out = subprocess.run([sys.executable, "-m", "quadsto_sitl.cli", "fly-me"],
                         capture_output=True, text=True, timeout=60)
    assert out.returncode == 2 and "invalid choice" in out.stderr


SIMULATE = ("simulate", "--scenario", "case2", "--json", "--set", "sim.duration_s=0.5")
NOT_FOR_SIMULATE = ("matplotlib", "rich", "pymavlink", "zenoh", "pyarrow", "polars", "mcap",
                    "dask", "distributed")


def test_simulate_loads_no_scipy_linalg_and_gives_the_same_numbers():
    doc = _probe("quadsto_sitl.cli", *SIMULATE)
    assert doc["code"] == 0
    assert "numba.np.arraymath" in doc["modules"]  # numba's target did initialise
    assert "scipy.linalg" not in doc["modules"]
    assert doc["threads"] == 1 and not doc["blas_env"]  # numpy without BLAS threads, env as given
    assert not set(NOT_FOR_SIMULATE) & set(doc["loaded"]), set(NOT_FOR_SIMULATE) & set(doc["loaded"])
    # numba's usual path: scipy.linalg already there, so its BLAS check imports nothing new;
    # numpy imported by it first, with OpenBLAS's threads
    ref = _probe("quadsto_sitl.cli", *SIMULATE, first="import scipy.linalg\n")
    assert "scipy.linalg" in ref["modules"]
    a, b = json.loads(doc["help"]), json.loads(ref["help"])
    for d in (a, b):
        del d["loop_wall_s"], d["steps_per_s"]
    assert a == b and a["steps"] == 5000


BLAS_AFTER_INIT = r"""
import json, sys
import numpy as np
from numba import njit
from quadsto_sitl import jit_target
first, again = jit_target.init(), jit_target.init()
from numba.np import arraymath
before = "scipy.linalg" in sys.modules

@njit
def blas(a, b, m):
    return np.dot(a, b), m @ a, np.correlate(a, b), np.linalg.solve(m, a)

a, b = np.arange(1.0, 6.0) * 1.1, np.arange(5.0, 0.0, -1.0) * 0.7
m = np.eye(5) * 3.0 + np.ones((5, 5))
got = blas(a, b, m)
want = (np.dot(a, b), m @ a, np.correlate(a, b), np.linalg.solve(m, a))
print(json.dumps({"first": first, "again": again, "have_blas": arraymath._HAVE_BLAS,
                  "before": before, "after": "scipy.linalg" in sys.modules,
                  "equal": all(np.allclose(g, w, rtol=1e-12, atol=0) for g, w in zip(got, want))}))
"""


def test_jit_target_defers_scipy_until_a_kernel_needs_blas():
    out = subprocess.run([sys.executable, "-c", BLAS_AFTER_INIT], capture_output=True, text=True,
                         timeout=300, check=True)
    doc = json.loads(out.stdout.strip().splitlines()[-1])
    assert doc == {"first": True, "again": False, "have_blas": True, "before": False,
                   "after": True, "equal": True}, doc


def test_vehicle_loads_no_scipy_linalg_nor_the_tlog_readers_dialect():
    doc = _probe("vehicle.cli", "--no-zenoh", "--max-steps", "3", "--gcs-bind", "127.0.0.1:0",
                 "--offboard-bind", "127.0.0.1:0", "--gcs-target", "127.0.0.1:9",
                 "--offboard-target", "127.0.0.1:9")
    lines = [json.loads(x) for x in doc["help"].splitlines()]
    assert doc["code"] == 0 and lines[0]["event"] == "ready"
    assert lines[-1]["event"] == "stats" and lines[-1]["steps"] == 3
    assert "numba.np.arraymath" in doc["modules"] and "scipy.linalg" not in doc["modules"]
    assert not doc["blas_env"]
    # the tlog reader's dialect (ardupilotmega) is not the vehicle's: it writes, in common
    assert "pymavlink.dialects.v20.ardupilotmega" not in doc["modules"]


SWEEP_WORKER = r"""
import json, sys
from quadsto_sitl.sweep.batch import run_chunk
task = {"chunk": 0, "base": "case3", "engine": "paper", "settle_s": 5.0,
        "diverge_abs_error": 10.0, "criteria": [], "vary_keys": [],
        "runs": [(0, 0, 0, [], ["sim.duration_s=0.2"])]}
cols = run_chunk(task)  # as a pool or Dask worker runs it
print(json.dumps({"runs": cols["columns"]["run"], "target": "numba.np.arraymath" in sys.modules,
                  "scipy_linalg": "scipy.linalg" in sys.modules}))
"""


def test_a_sweep_worker_loads_no_scipy_linalg():
    out = subprocess.run([sys.executable, "-c", SWEEP_WORKER], capture_output=True, text=True,
                         timeout=300, check=True)
    doc = json.loads(out.stdout.strip().splitlines()[-1])
    assert doc == {"runs": [0], "target": True, "scipy_linalg": False}, doc


RUN_AS_PROGRAM = r"""
import contextlib, gc, io, json, os, sys
module, sys.argv = sys.argv[1], ["prog", *sys.argv[2:]]
mod = __import__(module, fromlist=["main"])
out = io.StringIO()
with contextlib.redirect_stdout(out):
    code = mod.main()  # argv None: as the console scripts call it
print(json.dumps({"code": code, "out": out.getvalue(), "gc_enabled": gc.isenabled(),
                  "frozen": gc.get_freeze_count(), "threads": len(os.listdir("/proc/self/task")),
                  "blas_env": "OPENBLAS_NUM_THREADS" in os.environ}))
"""


@pytest.mark.parametrize("module, argv, code", [
    ("quadsto_sitl.cli", SIMULATE, 0),
    ("vehicle.cli", ("--no-zenoh", "--max-steps", "3", "--gcs-bind", "127.0.0.1:0",
                     "--offboard-bind", "127.0.0.1:0", "--gcs-target", "127.0.0.1:9",
                     "--offboard-target", "127.0.0.1:9"), 0),
    ("gcs_tools.cli", ("report", "/nonexistent/flight.tlog"), 2),  # a tool's error path too
])
def test_as_a_program_the_collector_is_held_over_the_start_up_only(module, argv, code):
    out = subprocess.run([sys.executable, "-c", RUN_AS_PROGRAM, module, *argv],
                         capture_output=True, text=True, timeout=120, check=True)
    doc = json.loads(out.stdout.strip().splitlines()[-1])
    assert doc["code"] == code and (doc["out"] or code)
    assert doc["gc_enabled"] and doc["frozen"] > 10_000  # released, start-up objects frozen
    assert doc["threads"] == 1 and not doc["blas_env"]  # no BLAS threads, env as given

"""`--help` of the three commands loads none of the heavy libraries (numerics, MAVLink,
Zenoh, plotting), and a chosen sub-command still gets its full parser."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

HEAVY = ("numpy", "numba", "pymavlink", "zenoh", "matplotlib", "scipy", "rich")

PROBE = r"""
import contextlib, io, json, sys
mod = __import__(sys.argv[1], fromlist=["main"])
out = io.StringIO()
with contextlib.redirect_stdout(out):
    try:
        mod.main(sys.argv[2:])
    except SystemExit as exc:
        code = exc.code
print(json.dumps({"code": code, "help": out.getvalue(),
                  "loaded": sorted({m.split(".")[0] for m in sys.modules})}))
"""


def _probe(module: str, *argv: str) -> dict:
    out = subprocess.run([sys.executable, "-c", PROBE, module, *argv], capture_output=True,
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

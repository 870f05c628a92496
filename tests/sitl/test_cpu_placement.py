"""CPU placement: `--cpu N` pins the vehicle and the daemon (as /proc sees it), the lockstep
demo/fleet pairs share a core (quadsto_sitl.procs.pair_placement), bad values are one-line
errors before anything starts, and a pinned lockstep flight flies the same numbers."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from gcs_tools import sitl
from quadsto_sitl.procs import (cpus_allowed, pair_cpu, pair_placement, parse_cpu_choice,
                                pin_to_cpu)
from vehicle.launch import launch_vehicle

pytestmark = [pytest.mark.sitl]
CPU = cpus_allowed()[-1]


def _allowed(pid: int) -> str:
    """The CPUs the kernel lets `pid` run on (its Cpus_allowed_list, e.g. "1" or "0-1")."""
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("Cpus_allowed_list:"):
            return line.split(":", 1)[1].strip()
    raise AssertionError("no Cpus_allowed_list")


def test_choices_and_round_robin():
    assert parse_cpu_choice("auto") == -1 and parse_cpu_choice(" NONE ") is None
    assert parse_cpu_choice("0") == 0
    for bad, why in (("x", "expected auto, none or a CPU number"), ("-2", "is >= 0"),
                     ("1.5", "expected auto")):
        with pytest.raises(ValueError, match=why):
            parse_cpu_choice(bad)
    cpus = cpus_allowed()
    pairs = [pair_cpu(i) for i in range(2 * len(cpus))]
    assert pairs[:len(cpus)] == cpus[::-1] and pairs[len(cpus):] == cpus[::-1]
    assert pair_placement(-1, 0, lockstep=True) == cpus[-1]
    assert pair_placement(-1, 0, lockstep=False) is None  # real time: unpinned unless told
    assert pair_placement(None, 3, lockstep=True) is None
    assert pair_placement(cpus[0], 5, lockstep=False) == cpus[0]
    with pytest.raises(ValueError, match="may run on CPU"):
        pair_placement(max(cpus) + 1, 0, lockstep=True)
    with pytest.raises(ValueError, match="may run on CPU"):
        pin_to_cpu(max(cpus) + 1)  # refused before any change: this process is as it was
    assert cpus_allowed() == cpus


def test_vehicle_cpu_pins_the_process_and_says_so():
    with launch_vehicle("--cpu", str(CPU), "--clock", "lockstep") as v:
        assert v.ready["cpu"] == CPU
        assert _allowed(v.pid) == str(CPU)
    with launch_vehicle("--clock", "lockstep") as v:  # no --cpu: left where it was
        assert v.ready["cpu"] is None and _allowed(v.pid) == _allowed(os.getpid())


@pytest.mark.parametrize("cmd, value, message", [
    (["-m", "vehicle.cli", "--no-zenoh"], "4096", "--cpu 4096: this process may run on CPU(s)"),
    (["-m", "vehicle.cli", "--no-zenoh"], "two", "argument --cpu: invalid int value"),
    (["-m", "quadsto_sitl.cli", "offboard"], "4096", "--cpu 4096: this process may run on CPU"),
    (["-m", "quadsto_sitl.cli", "offboard"], "-1", "--cpu must be a CPU number >= 0"),
    (["-m", "quadsto_sitl.cli", "demo"], "4096", "--cpu 4096: this process may run on CPU"),
    (["-m", "quadsto_sitl.cli", "demo"], "fast", "--cpu 'fast': expected auto, none or a CPU"),
], ids=["vehicle-range", "vehicle-type", "daemon-range", "daemon-negative", "demo-range",
        "demo-word"])
def test_bad_cpu_is_a_one_line_error(cmd, value, message, tmp_path):
    r = subprocess.run([sys.executable, *cmd, "--cpu", value], capture_output=True, text=True,
                       timeout=60, cwd=tmp_path)
    assert r.returncode == 2 and message in r.stderr and "Traceback" not in r.stderr
    assert not any(tmp_path.iterdir())  # the demo wrote no run folder: nothing started


def test_pinned_lockstep_flight_pins_both_and_flies_the_same_numbers(tmp_path):
    seen = {}

    def watch(vehicle, daemon):
        seen["vehicle"], seen["daemon"] = _allowed(vehicle.pid), _allowed(daemon.pid)

    flights = {}
    for name, extra in (("pinned", ("--cpu", str(CPU))), ("unpinned", ())):
        flights[name] = sitl.fly(tmp_path / name, duration_s=1.5,
                                 vehicle_args=("--clock", "lockstep", "--control-ms", "1", *extra),
                                 daemon_args=("--estimates-rate-hz", "0", *extra),
                                 on_running=watch if extra else None)
    assert seen == {"vehicle": str(CPU), "daemon": str(CPU)}
    a, b = (flights[n].summary for n in ("pinned", "unpinned"))
    assert a["steps"] == b["steps"] > 1000
    assert json.dumps([a["ise"], a["iae"]]) == json.dumps([b["ise"], b["iae"]])  # bit for bit

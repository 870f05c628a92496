"""The daemon's --log CSV is written as the flight goes: one row per control step, none in memory.

In-process: a real OffboardDaemon and OffboardCore fed telemetry samples through the daemon's
own per-sample path (no vehicle process needed to count rows).
"""

from __future__ import annotations

import csv
import gc
import math
import tracemalloc

import numpy as np

from quadsto_sitl.actuation import ActuationScales
from quadsto_sitl.cli import build_parser
from quadsto_sitl.offboard import LOG_HEADER, OffboardDaemon, build_trajectory, load_config
from quadsto_sitl.offboard_core import OffboardCore

NAN = math.nan


def _daemon(log_path):
    args = build_parser().parse_args(["offboard", "--connect", "udpin:127.0.0.1:0",
                                      "--log", str(log_path), "--estimates-rate-hz", "0",
                                      "--duration-s", "60"])
    airframe, cfg = load_config(args)
    d = OffboardDaemon(args, airframe, cfg)
    d.target = 1
    d.core = OffboardCore(airframe, build_trajectory("helix"), cfg,
                          ActuationScales.from_airframe(airframe), 60.0, 0.001)
    return d


def _feed(d, ms_from: int, n: int) -> None:
    """n samples of a vehicle at rest (partial sensors: NaN rates), 1 ms apart."""
    for ms in range(ms_from, ms_from + n):
        d._sample(ms, (0.0, 0.0, 0.0, NAN, NAN, NAN), (0.0, 0.0, 0.0, NAN, NAN, NAN))


def test_log_has_one_row_per_control_step_and_memory_holds_none(tmp_path):
    path = tmp_path / "run.csv"
    d = _daemon(path)
    try:
        _feed(d, 0, 20)               # pre-arm: no rows
        d.core.start()
        _feed(d, 20, 2000)            # warm up the path (allocations that stay)
        gc.collect()
        tracemalloc.start()
        before = tracemalloc.get_traced_memory()[0]
        n = 20001  # not a multiple of the flush period: a tail is left for the exit
        _feed(d, 2020, n)
        gc.collect()
        grown = tracemalloc.get_traced_memory()[0] - before
        tracemalloc.stop()
        # 20,001 rows of 29 floats kept as arrays would be > 6 MB; written rows cost nothing
        # but the file buffer (64 kB), which was already allocated.
        assert grown < 500_000, grown
        on_disk = path.stat().st_size
        assert on_disk > 0  # written while flying, not at exit
        doc = d.summary()     # at exit: flushed and closed
    finally:
        d.close()
    steps = 2000 + n
    assert doc["log"] == str(path) and doc["log_rows"] == steps == d.core.counters.accepted - 20
    with open(path) as fh:
        header = fh.readline().rstrip("\n")
        rows = list(csv.reader(fh))
    assert header == LOG_HEADER and len(header.split(",")) == 29
    assert len(rows) == steps  # one row per control step flown
    t = np.array([float(r[0]) for r in rows])
    ms = np.array([int(r[1]) for r in rows])
    assert t[0] == 0.0 and np.all(np.diff(ms) == 1) and ms[0] == 20 and ms[-1] == 20 + steps - 1
    assert abs(t[-1] - (steps - 1) * 1e-3) < 1e-6
    assert all(len(r) == 29 for r in rows)
    assert on_disk < path.stat().st_size  # the tail came with the flush at exit


def test_log_rows_match_savetxt_format(tmp_path):
    """Same CSV content as before (np.savetxt with fmt %.9g): one row checked value by value."""
    path = tmp_path / "run.csv"
    d = _daemon(path)
    try:
        _feed(d, 0, 5)
        d.core.start()
        _feed(d, 5, 3)
        core = d.core
        expect = np.concatenate([[core.t_s, 7], core.y, core.velocity_estimate,
                                 core.position_estimate, core.reference, core.controls[0:3]])
        d.summary()
    finally:
        d.close()
    ref = tmp_path / "ref.csv"
    np.savetxt(ref, expect[None, :], delimiter=",", fmt="%.9g")
    assert path.read_text().splitlines()[-1] == ref.read_text().splitlines()[0]


def test_unwritable_log_is_reported_and_the_flight_goes_on(tmp_path, capsys):
    d = _daemon(tmp_path / "no" / "such" / "dir.csv")
    try:
        d.core.start()
        _feed(d, 0, 50)
        doc = d.summary()
    finally:
        d.close()
    assert "run log disabled" in capsys.readouterr().err
    assert "log" not in doc and d.stats.setpoints_sent == 50

"""The daemon's --log CSV is written as the flight goes: one row per control step, none in memory.

In-process, no sockets: the daemon's OffboardSupervisor flown through its public events (the
vehicle's heartbeat, parameters, telemetry, the arm ack) and its LogRow actions written by the
daemon's RunLog, as the process shell does.
"""

from __future__ import annotations

import csv
import gc
import math
import tracemalloc

import numpy as np
import pytest

from quadsto_sitl.mavwire.dialect import mavlink
from quadsto_sitl.offboard import events as ev
from quadsto_sitl.offboard.config import DaemonConfig, load_config
from quadsto_sitl.offboard.runlog import LOG_HEADER, RunLog
from quadsto_sitl.offboard.supervisor import CMD_ARM, PERIOD_PARAM, SCALE_PARAMS, OffboardSupervisor
from quadsto_sitl.safe_output import OutputError

NAN = math.nan
PREARM = 20
VEHICLE = ("127.0.0.1", 18570)


class Flight:
    """A supervisor flown by a vehicle at rest, its LogRow actions into a RunLog."""

    def __init__(self, log_path) -> None:
        cfg = DaemonConfig(connect="udpin:127.0.0.1:0", log_path=str(log_path),
                           estimates_rate_hz=0.0, duration_s=60.0)
        self.sup = OffboardSupervisor(cfg, *load_config(cfg))
        self.log = RunLog(cfg.log_path)
        self.last = []
        self.t = 0.0
        self._do(self.sup.begin(0.0))
        self._send(ev.Heartbeat(1, 1, mavlink.MAV_TYPE_QUADROTOR, 0, mavlink.MAV_STATE_ACTIVE,
                                VEHICLE))
        for name, value in zip(SCALE_PARAMS + (PERIOD_PARAM,), (32.0, 8.0, 8.0, 0.8, 1.0)):
            self._send(ev.Parameter(1, name, value, VEHICLE))

    def _do(self, actions) -> None:
        self.last = actions
        for a in actions:
            if type(a) is ev.LogRow:
                self.log.write(a.values)

    def _send(self, event) -> None:
        self._do(self.sup.handle(event, self.t))

    def arm(self) -> None:
        self._send(ev.Ack(1, CMD_ARM, mavlink.MAV_RESULT_ACCEPTED, VEHICLE))

    def feed(self, ms_from: int, n: int) -> None:
        """n samples of a vehicle at rest (partial sensors: NaN rates), 1 ms apart."""
        for ms in range(ms_from, ms_from + n):
            self.t += 0.001
            self._send(ev.Sample(ms, (0.0, 0.0, 0.0, NAN, NAN, NAN), (0.0, 0.0, 0.0, NAN, NAN, NAN)))


def test_log_has_one_row_per_control_step_and_memory_holds_none(tmp_path):
    path = tmp_path / "run.csv"
    f = Flight(path)
    try:
        f.feed(0, PREARM)             # pre-arm: no rows
        f.arm()
        f.feed(20, 2000)              # warm up the path (allocations that stay)
        gc.collect()
        tracemalloc.start()
        before = tracemalloc.get_traced_memory()[0]
        n = 6001  # not a multiple of the flush period: a tail is left for the exit
        f.feed(2020, n)
        gc.collect()
        grown = tracemalloc.get_traced_memory()[0] - before
        tracemalloc.stop()
        # 6,001 rows of 29 floats kept as arrays would be > 1.3 MB, as Python floats in lists
        # > 4 MB; written rows cost nothing but the file buffer (64 kB), already allocated.
        assert grown < 500_000, grown
        on_disk = path.stat().st_size
        assert on_disk > 0  # written while flying, not at exit
        doc = f.sup.summary()
    finally:
        f.log.close()         # at exit: flushed and closed
    steps = 2000 + n
    assert f.log.rows == steps == doc["telemetry_accepted"] - PREARM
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
    f = Flight(path)
    try:
        f.feed(0, PREARM)
        f.arm()
        f.feed(PREARM, 3)
        core = f.sup.core
        expect = np.concatenate([[core.t_s, PREARM + 2], core.y, core.velocity_estimate,
                                 core.position_estimate, core.reference, core.controls[0:3]])
        setpoint = next(a for a in f.last if type(a) is ev.Setpoint)
        assert setpoint.controls[0:3] == tuple(core.controls[0:3])  # the row has what was sent
    finally:
        f.log.close()
    ref = tmp_path / "ref.csv"
    np.savetxt(ref, expect[None, :], delimiter=",", fmt="%.9g")
    assert path.read_text().splitlines()[-1] == ref.read_text().splitlines()[0]


def test_a_refused_log_path_fails_before_the_flight(tmp_path):
    (tmp_path / "afile").write_text("x")
    with pytest.raises(OutputError, match="not a folder"):
        RunLog(str(tmp_path / "afile" / "run.csv"))
    (tmp_path / "old.csv").write_text("an earlier run\n")
    with pytest.raises(OutputError, match="exists"):
        RunLog(str(tmp_path / "old.csv"))
    assert (tmp_path / "old.csv").read_text() == "an earlier run\n"  # nothing lost
    log = RunLog(str(tmp_path / "old.csv"), force=True)  # --force: replaced
    log.write([1.0, 2.0])
    log.close()
    assert (tmp_path / "old.csv").read_text().splitlines()[1] == "1,2"


def test_unwritable_log_is_reported_and_the_flight_goes_on(tmp_path, capsys):
    folder = tmp_path / "logs"
    f = Flight(folder / "dir.csv")  # checked and fine when the daemon starts...
    folder.rmdir()
    folder.write_text("")  # ...then its folder is gone before the first row
    try:
        f.feed(0, PREARM)
        f.arm()
        f.feed(PREARM, 50)
        doc = f.sup.summary()
    finally:
        f.log.close()
    assert capsys.readouterr().err.count("run log disabled") == 1
    assert f.log.disabled and f.log.rows == 0 and doc["setpoints_sent"] == PREARM + 50

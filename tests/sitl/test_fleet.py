"""`quadsto-sitl fleet`: the plan (PX4 multi-instance addressing, formations, homes, summary)
and a real fleet of two on free ports, seen by one ground station."""

from __future__ import annotations

import json
import math
import subprocess
import sys

import pytest

from quadsto_sitl.errors import ConfigError
from quadsto_sitl.formation import home_arg
from quadsto_sitl.procs import pair_cpu
from quadsto_sitl.fleet_plan import (FleetHome, disturbed, home_at, offsets, plan,
                                     summary_rows)


def _dist(a, b) -> float:
    return math.hypot(a[0] - b[0], a[1] - b[1])


@pytest.mark.parametrize("formation", ["line", "grid", "circle"])
@pytest.mark.parametrize("n", [1, 2, 5, 8])
def test_offsets_start_at_the_origin_and_neighbours_are_spacing_apart(formation, n):
    pts = offsets(n, formation, 3.0)
    assert len(pts) == n and pts[0] == pytest.approx((0.0, 0.0), abs=1e-12)
    assert len({(round(a, 6), round(b, 6)) for a, b in pts}) == n  # nobody spawns on another
    nearest = [min(_dist(p, q) for q in pts if q is not p) for p in pts] if n > 1 else []
    assert all(d == pytest.approx(3.0) for d in nearest)


def test_grid_is_rows_of_ceil_sqrt_n():
    assert offsets(5, "grid", 2.0) == [(0.0, 0.0), (0.0, 2.0), (0.0, 4.0), (2.0, 0.0), (2.0, 2.0)]


def test_px4_multi_instance_addressing():
    m = plan(3, ports="px4")
    assert [x.sysid for x in m] == [1, 2, 3] and [x.name for x in m] == ["quad1", "quad2", "quad3"]
    assert [(x.gcs_bind_port, x.offboard_bind_port, x.daemon_port, x.zenoh_port) for x in m] == [
        (18570 + i, 14580 + i, 14540 + i, 7447 + i) for i in range(3)]
    assert all((x.gcs_bind_port, x.offboard_bind_port, x.daemon_port, x.zenoh_port) == (0, 0, 0, 0)
               for x in plan(3, ports="free"))


def test_home_offset_inverts_the_vehicles_projection():
    from vehicle.telemetry import Home, _lat_lon

    fleet_home = FleetHome()
    for north, east in ((0.0, 0.0), (10.0, -4.0), (-250.0, 1234.5)):
        lat, lon, alt = home_at(fleet_home, north, east)
        # the vehicle at home_at(...) and local (0, 0) reports what the fleet's origin vehicle
        # reports at local (north, east)
        assert _lat_lon(Home(lat, lon, alt), 0.0, 0.0) == _lat_lon(Home(), north, east)


@pytest.mark.parametrize("call, message", [
    (lambda: offsets(0, "line", 1.0), "--vehicles"),
    (lambda: offsets(65, "line", 1.0), "--vehicles"),
    (lambda: offsets(2, "hexagon", 1.0), "formation"),
    (lambda: offsets(2, "line", 0.0), "--spacing-m"),
    (lambda: offsets(2, "line", float("nan")), "--spacing-m"),
    (lambda: plan(2, ports="ardupilot"), "ports"),
    (lambda: disturbed(plan(2), "2"), "instances 0..1"),
    (lambda: disturbed(plan(2), "-1"), "instances 0..1"),
    (lambda: disturbed(plan(2), "first"), "'all' or an instance"),
])
def test_bad_plans_are_one_clear_error(call, message):
    with pytest.raises(ConfigError, match=message):
        call()


def test_disturbance_targets():
    m = plan(3)
    assert disturbed(m, "all") == m and disturbed(m, "1") == [m[1]]


def test_summary_rows_and_the_fleet_row():
    m = plan(2)
    ok = {"position_rms_m": 0.01, "flight_sim_s": 2.0, "flight_wall_s": 1.0,
          "flight_cpu_s": 0.1, "real_time_factor": 2.0, "iae": {"x": 1.0}}
    slow = dict(ok, flight_wall_s=2.0, position_rms_m=0.03, real_time_factor=1.0)
    doc = summary_rows(m, [{"exit": 0, "summary": ok}, {"exit": 0, "summary": slow}], 4, 3.0)
    assert [r["steps"] for r in doc["vehicles"]] == [500.0, 500.0]
    assert [r["steps_per_s"] for r in doc["vehicles"]] == [500.0, 250.0]
    f = doc["fleet"]
    assert f["all_ok"] and f["ok"] == 2 and f["steps"] == 1000.0
    assert f["aggregate_steps_per_s"] == 500.0  # all steps over the longest flight
    assert f["position_rms_m_max"] == 0.03
    assert f["daemon_cpu_us_per_step"] == pytest.approx(200.0)  # 0.2 s CPU over 1000 steps
    assert f["overruns"] is None and f["period_dev_p99_us_max"] is None  # lockstep: no clock
    rt = [{"exit": 0, "summary": ok,
           "vehicle_stats": {"realtime": {"overruns": n, "abs_dev_p99_us": d}}}
          for n, d in ((0, 12.0), (2, 30.0))]
    f = summary_rows(m, rt, 4, 3.0)["fleet"]
    assert (f["overruns"], f["period_dev_p99_us_max"]) == (2, 30.0)
    failed = summary_rows(m, [{"exit": 0, "summary": ok},
                              {"exit": 1, "summary": {"error": "no heartbeat"}}], 4, 3.0)
    assert not failed["fleet"]["all_ok"] and failed["fleet"]["ok"] == 1
    assert failed["vehicles"][1]["error"] == "no heartbeat"


def _fleet(*args: str, timeout_s: float = 240.0) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "quadsto_sitl.cli", "fleet", *args],
                          capture_output=True, text=True, timeout=timeout_s)


@pytest.mark.sitl
@pytest.mark.parametrize("n, mode, processes", [
    (2, (), 2), (3, ("--one-process",), 1), (3, ("--vehicles-per-process", "2"), 2)],
    ids=["process-per-vehicle", "one-process", "two-per-process"])
def test_fleet_one_gcs_sees_all_and_one_is_disturbed(tmp_path, n, mode, processes):
    from gcs_tools.sitl import GcsRecorder

    gcs = GcsRecorder()
    try:
        r = _fleet("--vehicles", str(n), "--duration-s", "2", "--ports", "free", "--gcs-target",
                   f"127.0.0.1:{gcs.port}", "--disturbance", "case3", "--disturb-vehicle", "1",
                   "--out", str(tmp_path / "fleet"), "--json", *mode)
        assert r.returncode == 0, r.stderr
        doc = json.loads(r.stdout.strip().splitlines()[-1])
        hb = {m.get_srcSystem() for m in gcs.of("HEARTBEAT") if m.get_srcComponent() == 1}
        # at simulated time 0 (before arming) each vehicle is at its home
        homes = {m.get_srcSystem(): m for m in gcs.of("GLOBAL_POSITION_INT") if m.time_boot_ms == 0}
    finally:
        gcs.close()
    sysids = set(range(1, n + 1))
    assert hb == sysids                                  # one ground station, every system
    rows = doc["vehicles"]
    assert [(v["instance"], v["sysid"], v["ok"]) for v in rows] == [(i, i + 1, True)
                                                                    for i in range(n)]
    assert [v["disturbance"] for v in rows] == [None, "accepted"] + [None] * (n - 2)
    assert doc["fleet"]["disturbed"] == [1] and doc["fleet"]["all_ok"]
    assert doc["fleet"]["one_process"] == ("--one-process" in mode)
    assert doc["fleet"]["vehicle_processes"] == processes
    # lockstep, one process per vehicle: vehicle i and its daemon share pair_cpu(i); a host
    # serves several daemons at once and stays unpinned
    assert doc["fleet"]["cpus"] == ([pair_cpu(i) for i in range(n)] if not mode else [None] * n)
    for v in rows:  # 2 s at the vehicle's 4 ms steps (the daemon's shutdown may fly a few more)
        assert 490 <= v["steps"] <= 600 and v["steps_per_s"] > 0
    assert doc["fleet"]["steps"] == sum(v["steps"] for v in rows)
    # only the disturbed copy tracks differently (lockstep: the others fly the same numbers)
    assert rows[0]["iae"] != rows[1]["iae"]
    assert all(v["iae"] == rows[0]["iae"] for v in rows[2:])
    # spawn offset: vehicle 2's home is 5 m east of vehicle 1's, as the GCS sees it
    assert set(homes) == sysids
    dlon_deg = (homes[2].lon - homes[1].lon) / 1e7
    east_m = math.radians(dlon_deg) * 6378137.0 * math.cos(math.radians(homes[1].lat / 1e7))
    assert east_m == pytest.approx(5.0, abs=0.02)
    assert homes[2].lat == homes[1].lat
    if n > 2:  # the line: vehicle 3 is 10 m east, at the home the fleet's plan gives it
        lat, lon, _ = (float(v) for v in home_arg(plan(n, ports="free")[2].home).split(","))
        assert (homes[3].lat, homes[3].lon) == (round(lat * 1e7), round(lon * 1e7))
    assert {p.name for p in (tmp_path / "fleet").iterdir()} >= {"fleet.json"} | {
        f"vehicle{i}.tlog" for i in range(n)}
    saved = json.loads((tmp_path / "fleet" / "fleet.json").read_text())
    assert saved["vehicles"] == rows


@pytest.mark.parametrize("args, message", [
    (("--vehicles", "0"), "--vehicles must be"),
    (("--vehicles", "2", "--disturbance", "case3", "--disturb-vehicle", "2"), "instances 0..1"),
    (("--vehicles", "2", "--duration-s", "0"), "--duration-s"),
    (("--vehicles", "0", "--one-process"), "--vehicles must be"),
    (("--vehicles", "2", "--one-process", "--vehicles-per-process", "2"),
     "conflicting options: --one-process and --vehicles-per-process"),
    (("--vehicles", "2", "--vehicles-per-process", "0"), "--vehicles-per-process must be >= 1"),
    (("--vehicles", "2", "--cpu", "4096"), "--cpu 4096: this process may run on CPU(s)"),
    (("--vehicles", "2", "--cpu", "fast"), "--cpu 'fast': expected auto, none or a CPU number"),
    (("--vehicles", "2", "--cpu", "-1"), "--cpu '-1': a CPU number is >= 0"),
])
def test_fleet_bad_options_exit_2_before_starting_anything(args, message):
    r = _fleet(*args, "--ports", "free", timeout_s=60)
    assert r.returncode == 2 and message in r.stderr and "Traceback" not in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1

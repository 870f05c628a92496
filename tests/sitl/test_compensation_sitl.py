"""SITL with active compensation: a 30 %-of-weight world force gust pushed over Zenoh into the
lockstep vehicle, the daemon flying with --compensation; the flight equals its offline mirror
bit for bit (the compensation adds no bridge error either), and it beats the passive flight."""

import pytest

from gcs_tools.sitl import fly
from quadsto_sitl import disturbances
from quadsto_sitl.cascade import CascadeConfig
from quadsto_sitl.params import load_airframe
from quadsto_sitl.sitl_mirror import MirrorSetup, run_mirror
from quadsto_sitl.trajectories import helix

pytestmark = [pytest.mark.sitl, pytest.mark.slow]

AF = load_airframe()
GUST_N = round(0.3 * AF.mass_kg * AF.gravity_mps2, 3)  # 30 % of the weight
DOC = {"version": 1, "id": "gust30", "disturbances": [
    {"type": "gust", "target": "force", "axis": "x", "amplitude": GUST_N, "length_s": 1.0,
     "start_s": 2.0}]}
VEHICLE = ("--control-ms", "1", "--physics-hz", "4000", "--sensors", "partial")


@pytest.mark.parametrize("comp", ["eso"])
def test_compensated_lockstep_flight_under_a_zenoh_gust_equals_its_mirror(tmp_path, comp):
    duration_s = 4.0
    f = fly(tmp_path, duration_s=duration_s, vehicle_args=VEHICLE,
            daemon_args=("--compensation", comp, "--end", "hold"), disturbance=DOC)
    s = f.summary
    assert f.daemon_exit == 0 and f.disturbance_event["event"] == "accepted"
    assert s["compensation"] == comp and s["compensation_off_events"] == 0
    table = disturbances.parse_mapping(DOC).table
    cfg = CascadeConfig(compensation=comp)
    m = run_mirror(AF, helix(), cfg, duration_s, MirrorSetup(start_ms=s["start_ms"]), table)
    assert m["steps"] == s["steps"]
    assert s["ise"] == m["ise"] and s["iae"] == m["iae"]  # bit for bit
    assert s["compensation_off_events"] == m["compensation_off_events"]
    # The gust did act, and the compensated flight tracks it better than the passive twin.
    calm = run_mirror(AF, helix(), cfg, duration_s, MirrorSetup(start_ms=s["start_ms"]))
    passive = run_mirror(AF, helix(), CascadeConfig(), duration_s,
                         MirrorSetup(start_ms=s["start_ms"]), table)
    assert calm["iae"]["x"] != m["iae"]["x"]
    # (the whole-flight IAE includes the take-off transient both share; benchmarks/
    # bench_compensation.py measures the settled position RMS over a 15 s helix)
    assert m["iae"]["x"] < 0.75 * passive["iae"]["x"]

"""gcs_tools.lockstep_gate with real processes: a daemon flying a lockstep vehicle through it.

Paused at a simulated time the flight stands there (the vehicle's clock on its GCS link, the
daemon still answering the vehicle's re-sent step, nothing getting through) for as long as the
test takes, however loaded the machine; resumed, it flies on, bit for bit the flight without
the gate (its offline mirror).
"""

from __future__ import annotations

import pytest

from quadsto_sitl.cascade import CascadeConfig
from quadsto_sitl.offboard_launch import launch_offboard
from quadsto_sitl.params import load_airframe
from quadsto_sitl.sitl_mirror import MirrorSetup, run_mirror
from quadsto_sitl.trajectories import hover
from vehicle.launch import Peer, launch_vehicle

from gcs_tools.lockstep_gate import LockstepGate
from gcs_tools.sitl import VEHICLE_1KHZ, wait_until

pytestmark = pytest.mark.sitl
AF = load_airframe()
PAUSE_MS = 1500


def test_paused_flight_stands_at_its_step_and_resumes_unchanged():
    with Peer() as gcs, launch_offboard("--json", "--duration-s", "3",
                                        "--trajectory", "hover") as d, LockstepGate(d.port) as gate:
        gate.pause_at(PAUSE_MS)
        with launch_vehicle(*VEHICLE_1KHZ, "--sensors", "partial", gcs_target=gcs.port,
                            offboard_target=gate.port) as v:
            assert gate.wait_paused(60) == PAUSE_MS
            # the vehicle's re-sent step is answered, and the answers are held too
            wait_until(lambda: gate.held >= 3, 30, "the daemon did not answer the re-sent step")
            assert gate.wait_to_controller("HEARTBEAT", timeout_s=10) is not None
            gcs.drain()
            seen = [gcs.recv("LOCAL_POSITION_NED", 10) for _ in range(5)]
            assert all(m is not None and m.time_boot_ms == PAUSE_MS for m in seen), \
                [m and m.time_boot_ms for m in seen]
            assert d.returncode is None  # nothing ends while the flight stands
            gate.resume()
            # the rest of the trajectory as a window of simulated time (Peer.collect_sim)
            rest = gcs.collect_sim("LOCAL_POSITION_NED", PAUSE_MS + 1, 3000)
            assert all(PAUSE_MS < m.time_boot_ms < 3000 for m in rest)
            assert [m.time_boot_ms for m in rest] == sorted(m.time_boot_ms for m in rest)
            doc = d.wait_json(120)
            stats = v.stop()
    assert d.returncode == 0 and doc["steps"] == 3000 and stats["failsafe"] is None
    assert doc["setpoints_sent"] == doc["telemetry_received"]  # the re-sends answered, once
    assert doc["telemetry_gaps"] == 0  # the re-sent step kept the daemon's link alive
    m = run_mirror(AF, hover(), CascadeConfig(), 3.0, MirrorSetup(start_ms=doc["start_ms"]))
    assert doc["iae"] == m["iae"] and doc["ise"] == m["ise"]


def test_a_pause_never_reached_is_a_timeout_not_a_hang():
    with LockstepGate(9) as gate:  # nobody flies through it
        gate.pause_at(100)
        with pytest.raises(TimeoutError, match="did not reach 100 ms within 0.2 s"):
            gate.wait_paused(0.2)
        assert gate.wait_to_controller("HEARTBEAT", timeout_s=0.1) is None
    with Peer() as gcs:  # no flight: its simulated time never gets anywhere
        with pytest.raises(TimeoutError, match="no ATTITUDE stamped 50 ms within 0.2 s"):
            gcs.collect_sim("ATTITUDE", 0, 50, timeout_s=0.2)

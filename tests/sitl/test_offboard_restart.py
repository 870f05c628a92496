"""The vehicle restarted in flight: the daemon notices, re-arms it and flies again (or exits 3).

Real processes over UDP loopback, lockstep at 1 kHz (deterministic). The vehicle is SIGKILLed
in flight and a new one started that sends to the same daemon port (from new ports of its own,
with its clock starting again at 0 and disarmed, as after a reboot).
"""

from __future__ import annotations

import contextlib
import os
import signal

import pytest

from quadsto_sitl.cascade import CascadeConfig
from quadsto_sitl.offboard_launch import launch_offboard
from quadsto_sitl.params import load_airframe
from quadsto_sitl.sitl_mirror import MirrorSetup, run_mirror
from quadsto_sitl.trajectories import hover
from vehicle.launch import Peer, launch_vehicle

from gcs_tools.sitl import VEHICLE_1KHZ

pytestmark = pytest.mark.sitl
ARMED = 128  # MAV_MODE_FLAG_SAFETY_ARMED
AF = load_airframe()
VEHICLE = (*VEHICLE_1KHZ, "--sensors", "partial")


def _autopilot_hb(armed: bool):
    return lambda m: m.get_srcComponent() == 1 and bool(m.base_mode & ARMED) is armed


def _fly_and_kill(d, gcs: Peer) -> None:
    """Start a vehicle, let the daemon arm it and climb, SIGKILL it (by PID)."""
    v1 = launch_vehicle(*VEHICLE, gcs_target=gcs.port, offboard_target=d.port)
    try:
        assert gcs.recv("HEARTBEAT", 60, _autopilot_hb(True)) is not None, "never armed"
        assert gcs.recv("LOCAL_POSITION_NED", 30, lambda m: m.z < -0.8) is not None, \
            "never climbed"
        os.kill(v1.pid, signal.SIGKILL)
        v1.proc.wait(10)
    finally:
        v1.stop()
    gcs.drain()  # from here on, everything on the GCS port is the new vehicle's


def test_vehicle_restarted_in_flight_is_rearmed_and_flies_the_trajectory_again():
    # 30 s of trajectory: a 10 s flight of the first vehicle could end before its kill (the
    # daemon's lockstep lane; see the exit case below)
    with Peer() as gcs, launch_offboard("--json", "--duration-s", "30",
                                        "--trajectory", "hover") as d:
        _fly_and_kill(d, gcs)
        with launch_vehicle(*VEHICLE, gcs_target=gcs.port, offboard_target=d.port) as v2:
            # The new vehicle boots disarmed; the daemon arms it again and it climbs to 1 m.
            assert gcs.recv("HEARTBEAT", 60, _autopilot_hb(True)) is not None, "not re-armed"
            assert gcs.recv("LOCAL_POSITION_NED", 60, lambda m: m.z < -0.8) is not None, \
                "the new vehicle did not climb"
            doc = d.wait_json(120)
            stats = v2.stop()
    err = d.stderr()
    assert d.returncode == 0 and doc.get("error") is None, err[-2000:]
    assert "vehicle disarmed in flight" in err or "vehicle restarted in flight" in err, err
    assert "time_boot_ms went back" in err and "re-armed" in err, err
    assert doc["vehicle_restarts"] == 1 and doc["vehicle_disarmed_in_flight"] == 0
    (seg,) = doc["segments"]
    assert seg["ended_by"] == "vehicle restarted" and 0 < seg["t_s"] < 30.0
    # The last segment is a whole flight: trajectory clock from the new arming, 30 s at 1 kHz,
    # observer and filters fresh. It equals the offline mirror of a vehicle armed at start_ms,
    # so nothing of the first vehicle leaked into it.
    assert doc["steps"] == 30000 and doc["start_ms"] < seg["last_ms"]
    m = run_mirror(AF, hover(), CascadeConfig(), 30.0, MirrorSetup(start_ms=doc["start_ms"]))
    assert doc["iae"] == m["iae"] and doc["ise"] == m["ise"]
    assert doc["position_rms_m"] < 0.02
    # Every sample of both vehicles was answered once; the counters are totals.
    assert doc["setpoints_sent"] == doc["telemetry_received"]
    assert doc["telemetry_accepted"] > 30000 + seg["steps"] - 1
    c = stats["counters"]
    assert stats["armed"] and stats["failsafe"] is None
    assert c["setpoint_accepted"] >= 30000  # the new vehicle obeyed the second segment


def test_vehicle_restarted_in_flight_with_exit_option_is_exit_3():
    # 30 s of trajectory (it exits at the restart): with the daemon's lockstep lane a 10 s flight
    # could end while the test process waited its turn, before the kill (seen 1 in 4)
    with Peer() as gcs, launch_offboard("--json", "--duration-s", "30", "--trajectory", "hover",
                                        "--on-vehicle-restart", "exit") as d:
        _fly_and_kill(d, gcs)
        with launch_vehicle(*VEHICLE, gcs_target=gcs.port, offboard_target=d.port) as v2:
            doc = d.wait_json(60)
            stats = v2.stop()
    assert d.returncode == 3
    assert "vehicle restarted/disarmed in flight" in doc["error"]
    assert doc["vehicle_restarts"] == 1
    assert doc["segments"][0]["ended_by"] == "vehicle restarted"
    assert not stats["armed"]  # never re-armed


def test_vehicle_disarmed_in_flight_by_someone_else_is_counted_and_rearmed():
    """A GCS disarms the flying vehicle (same clock, no reboot): counted apart, re-armed."""
    # 30 s of trajectory: lockstep runs ~10x real time now, and a 10 s flight could end while
    # the test process waited its turn, before the disarm reached the vehicle
    with Peer() as gcs, launch_offboard("--json", "--duration-s", "30",
                                        "--trajectory", "hover") as d:
        with launch_vehicle(*VEHICLE, gcs_target=gcs.port, offboard_target=d.port) as v:
            assert gcs.recv("HEARTBEAT", 60, _autopilot_hb(True)) is not None, "never armed"
            assert gcs.recv("LOCAL_POSITION_NED", 30, lambda m: m.z < -0.8) is not None
            # Forced (21196): PX4 denies a plain disarm in the air.
            gcs.send_to(v.gcs_addr, gcs.mav.command_long_encode(1, 1, 400, 0, 0, 21196, 0, 0, 0, 0,
                                                                0))
            assert gcs.recv("HEARTBEAT", 30, _autopilot_hb(False)) is not None, "not disarmed"
            assert gcs.recv("HEARTBEAT", 60, _autopilot_hb(True)) is not None, "not re-armed"
            doc = d.wait_json(120)
            stats = v.stop()
    err = d.stderr()
    assert d.returncode == 0 and doc.get("error") is None, err[-2000:]
    assert "vehicle disarmed in flight" in err and "re-armed" in err
    assert doc["vehicle_disarmed_in_flight"] == 1 and doc["vehicle_restarts"] == 0
    assert doc["segments"][0]["ended_by"] == "vehicle disarmed"
    assert doc["steps"] == 30000 and doc["start_ms"] > doc["segments"][0]["last_ms"]
    assert doc["setpoints_sent"] == doc["telemetry_received"]
    assert doc["position_rms_m"] < 0.05  # flew the hover again from where it fell
    assert stats["armed"] and stats["failsafe"] is None


@pytest.mark.parametrize("argv, text", [
    (["--on-vehicle-restart", "ignore"], "--on-vehicle-restart"),
    (["--max-vehicle-restarts", "-1"], "--max-vehicle-restarts"),
])
def test_bad_restart_options(argv, text, capsys):
    from quadsto_sitl.cli import main as cli_main

    with pytest.raises(SystemExit) if "ignore" in argv else contextlib.nullcontext():
        assert cli_main(["offboard", *argv]) == 2
    assert text in capsys.readouterr().err

"""The vehicle restarted in flight: the daemon notices, re-arms it and flies again (or exits 3).

Real processes over UDP loopback, lockstep at 1 kHz (deterministic). The vehicle is SIGKILLed
in flight and a new one started that sends to the same daemon port (from new ports of its own,
with its clock starting again at 0 and disarmed, as after a reboot).

Every act on the flight (the SIGKILL, the GCS's disarm) lands while the flight stands paused
at a simulated time (gcs_tools.lockstep_gate on the offboard link), and the flight goes on only
once the daemon has seen what the act did: lockstep runs ~10x real time, and a wall-clock wait
could let a 30 s trajectory end before the act (seen: "not re-armed").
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

from gcs_tools.lockstep_gate import LockstepGate
from gcs_tools.sitl import VEHICLE_1KHZ, wait_until

pytestmark = pytest.mark.sitl
ARMED = 128  # MAV_MODE_FLAG_SAFETY_ARMED
AF = load_airframe()
VEHICLE = (*VEHICLE_1KHZ, "--sensors", "partial")
PAUSE_MS = 4000  # the acts land here: armed at ~20 ms, at 1 m (hover) by ~2 s, 30 s to fly


def _autopilot_hb(armed: bool):
    return lambda m: m.get_srcComponent() == 1 and bool(m.base_mode & ARMED) is armed


def _gated_vehicle(d, gcs: Peer, gate: LockstepGate):
    """A vehicle flown by `d` through `gate`, which will hold the flight at PAUSE_MS."""
    gate.pause_at(PAUSE_MS)  # before the vehicle starts: nothing flies past it
    return launch_vehicle(*VEHICLE, gcs_target=gcs.port, offboard_target=gate.port)


def _paused_in_flight(gate: LockstepGate, gcs: Peer) -> None:
    """The flight stands at PAUSE_MS of simulated time, armed and up there."""
    assert gate.wait_paused(60) == PAUSE_MS, "the flight never reached PAUSE_MS"
    assert gcs.recv("HEARTBEAT", 30, _autopilot_hb(True)) is not None, "never armed"
    assert gcs.recv("LOCAL_POSITION_NED", 30, lambda m: m.z < -0.8) is not None, \
        "never climbed"


def _fly_and_kill(d, gcs: Peer) -> None:
    """Start a vehicle, let the daemon arm it and climb, SIGKILL it (by PID) in the paused
    flight: the daemon saw its last step at PAUSE_MS, whatever the machine's speed."""
    with LockstepGate(d.port) as gate:
        v1 = _gated_vehicle(d, gcs, gate)
        try:
            _paused_in_flight(gate, gcs)
            os.kill(v1.pid, signal.SIGKILL)
            v1.proc.wait(10)
        finally:
            v1.stop()
    gcs.drain()  # from here on, everything on the GCS port is the new vehicle's


def test_vehicle_restarted_in_flight_is_rearmed_and_flies_the_trajectory_again():
    # 30 s of trajectory, the first vehicle killed at PAUSE_MS of it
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
    assert seg["ended_by"] == "vehicle restarted" and 0 < seg["t_s"] < PAUSE_MS / 1000
    assert seg["last_ms"] == PAUSE_MS  # the kill came in the paused step, not later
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
    # 30 s of trajectory (it exits at the restart), the first vehicle killed at PAUSE_MS of it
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
    assert doc["segments"][0]["last_ms"] == PAUSE_MS
    assert not stats["armed"]  # never re-armed


def test_vehicle_disarmed_in_flight_by_someone_else_is_counted_and_rearmed():
    """A GCS disarms the flying vehicle (same clock, no reboot): counted apart, re-armed."""
    # The disarm lands in the flight paused at PAUSE_MS, after the daemon was told the vehicle
    # is armed; the flight goes on once the daemon has seen the disarm (states, not wall time).
    with Peer() as gcs, launch_offboard("--json", "--duration-s", "30",
                                        "--trajectory", "hover") as d, LockstepGate(d.port) as gate:
        with _gated_vehicle(d, gcs, gate) as v:
            _paused_in_flight(gate, gcs)
            # the daemon counts a disarm only after an armed HEARTBEAT in flight
            assert gate.wait_to_controller("HEARTBEAT", _autopilot_hb(True), 30) is not None
            # Forced (21196): PX4 denies a plain disarm in the air.
            gcs.send_to(v.gcs_addr, gcs.mav.command_long_encode(1, 1, 400, 0, 0, 21196, 0, 0, 0, 0,
                                                                0))
            assert gcs.recv("HEARTBEAT", 30, _autopilot_hb(False)) is not None, "not disarmed"
            wait_until(lambda: "vehicle disarmed in flight" in d.stderr(), 30,
                       "the daemon never saw the disarm")
            gate.resume()
            assert gcs.recv("HEARTBEAT", 60, _autopilot_hb(True)) is not None, "not re-armed"
            doc = d.wait_json(120)
            stats = v.stop()
    err = d.stderr()
    assert d.returncode == 0 and doc.get("error") is None, err[-2000:]
    assert "vehicle disarmed in flight" in err and "re-armed" in err
    assert doc["vehicle_disarmed_in_flight"] == 1 and doc["vehicle_restarts"] == 0
    assert doc["segments"][0]["ended_by"] == "vehicle disarmed"
    assert doc["segments"][0]["last_ms"] == PAUSE_MS  # the disarm came in the paused step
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

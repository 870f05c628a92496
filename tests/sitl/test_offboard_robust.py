"""The daemon under trouble: gaps, signals, bad traffic, signing, landing, bad input."""

import os
import signal
import time

import pytest

from quadsto_sitl.cascade import CascadeConfig
from quadsto_sitl.cli import main as cli_main
from quadsto_sitl.offboard_launch import launch_offboard
from quadsto_sitl.params import load_airframe
from quadsto_sitl.sitl_mirror import MirrorSetup, run_mirror
from quadsto_sitl.trajectories import helix
from vehicle.launch import Peer, setpoint_message

from gcs_tools.lockstep_gate import gated_flight
from gcs_tools.sitl import VEHICLE_1KHZ, fly_daemon, wait_until
from gcs_tools.udp_proxy import UdpProxy
from vehicle.launch import launch_vehicle

pytestmark = [pytest.mark.sitl]

KEY = "5a" * 32
AF = load_airframe()
VEHICLE = (*VEHICLE_1KHZ, "--sensors", "partial")
PAUSE_MS = 2000  # where the lockstep tests act on their flight (gcs_tools.lockstep_gate)


def _armed(d):
    return any("armed: flying" in line for line in d.err_lines)


def test_telemetry_gap_stops_the_stream_and_it_resynchronises():
    # The vehicle is stopped (SIGSTOP) in the flight paused at PAUSE_MS of simulated time: the
    # gap lands there however fast lockstep runs, and the flight goes on once the daemon has
    # resynchronised.
    with gated_flight(VEHICLE, ("--duration-s", "4"), PAUSE_MS) as (d, v, gate, _):
        assert gate.wait_paused(60) == PAUSE_MS
        wait_until(lambda: _armed(d), 30, "daemon never armed")
        os.kill(v.pid, signal.SIGSTOP)  # no telemetry, not even the re-sent step
        try:
            time.sleep(1.0)  # of wall time: > the daemon's telemetry timeout (0.5 s, wall)
        finally:
            os.kill(v.pid, signal.SIGCONT)
        wait_until(lambda: "telemetry back after" in d.stderr(), 30, "gap never noticed")
        gate.resume()
        doc = d.wait_json(120)
    assert d.returncode == 0
    assert doc["telemetry_gaps"] == 1 and "telemetry back after" in d.stderr()
    # Every setpoint answered a sample: nothing was sent into the gap.
    assert doc["setpoints_sent"] == doc["telemetry_received"]
    # Lockstep: simulated time waited too, so the flight is unharmed (it equals the mirror).
    m = run_mirror(AF, helix(), CascadeConfig(), 4.0, MirrorSetup(start_ms=doc["start_ms"]))
    assert doc["iae"] == m["iae"]


def test_real_time_link_cut_triggers_vehicle_failsafe_and_daemon_resynchronises():
    """Real time, 4 ms: the link is cut for 1.5 s (> COM_OF_LOSS_T = 1 s) in both directions.
    The daemon calls 1 s without telemetry a gap (not the default 0.5 s): the cut still is one,
    while a scheduling stall over 0.5 s on a loaded machine (seen above load 6) is not a second."""
    with Peer() as gcs, launch_offboard("--json", "--duration-s", "5", "--trajectory", "hover",
                                        "--telemetry-timeout-s", "1.0") as d:
        with UdpProxy(("127.0.0.1", d.port)) as relay, launch_vehicle(
                "--clock", "realtime", "--control-ms", "4", "--sensors", "partial",
                "--failsafe", "land", gcs_target=gcs.port, offboard_target=relay.listen_port) as v:
            wait_until(lambda: _armed(d), 60, "daemon never armed")
            time.sleep(1.5)
            relay.cut.set()
            t_cut = time.monotonic()
            time.sleep(1.5)  # at least; a loaded machine wakes the test later
            relay.cut.clear()
            cut_s = time.monotonic() - t_cut  # what was cut, not what was asked
            doc = d.wait_json(60)
            stats = v.stop()
    assert relay.stats.dropped_cut > 300
    assert doc["telemetry_gaps"] == 1 and doc["resyncs"] == 1
    # the 4 ms samples of the cut (the margins of ~1.5 s's 300..420 around the cut measured)
    assert cut_s / 0.004 - 75 <= doc["telemetry_lost"] <= cut_s / 0.004 + 45, cut_s
    assert doc["setpoints_sent"] == doc["telemetry_received"]  # nothing sent into the gap
    assert stats["failsafe"] == "land" or not stats["armed"]  # the vehicle's failsafe acted
    assert doc["vehicle_failsafe_seen"] and doc["vehicle_failsafe_in_flight"]
    # the daemon does not call a flight the vehicle stopped obeying a success
    assert d.returncode == 3 and "failsafe in flight" in doc["error"]


def test_garbage_and_foreign_traffic_are_counted_and_harmless():
    # The intruding traffic comes while the flight stands at PAUSE_MS: the daemon reads its
    # socket in order, so all of it is handled inside the flight, before the steps after it.
    with gated_flight(VEHICLE, ("--duration-s", "4"), PAUSE_MS) as (d, v, gate, _):
        assert gate.wait_paused(60) == PAUSE_MS
        with Peer(sysid=7, compid=1) as intruder:
            addr = ("127.0.0.1", d.port)
            for i in range(20):
                intruder.send_raw(addr, os.urandom(40))
                intruder.send_raw(addr, b"\xfd\x09\x00\x00\x00\x01\x01\x1e\x00\x00" + b"\x00" * 11)
                intruder.send_to(addr, setpoint_message(0, (1, 1, 1, 1), target_system=1))
                intruder.send_to(addr, intruder.mav.attitude_encode(123, float("nan"), 0, 0, 0, 0, 0))
        gate.resume()
        doc = d.wait_json(120)
    assert doc["bad_packets"] >= 20
    assert doc["foreign_messages"] >= 40
    assert doc["telemetry_rejected"] == 0  # the NaN ATTITUDE came from system 7: never used
    m = run_mirror(AF, helix(), CascadeConfig(), 4.0, MirrorSetup(start_ms=doc["start_ms"]))
    assert doc["iae"] == m["iae"] and doc["ise"] == m["ise"]


@pytest.mark.parametrize("sig, disarm", [(signal.SIGTERM, True), (signal.SIGINT, False)])
def test_signals_end_cleanly(sig, disarm):
    # The signal comes while the flight stands at PAUSE_MS of its 60 s: mid-flight, always.
    extra = ("--disarm-at-exit",) if disarm else ()
    with gated_flight(VEHICLE, ("--duration-s", "60", *extra), PAUSE_MS) as (d, v, gate, _):
        assert gate.wait_paused(60) == PAUSE_MS
        d.signal(sig)
        doc = d.wait_json(30)  # the disarm (a command, not a setpoint) passes the gate
        stats = v.stop()
    assert d.returncode == 0
    assert doc["stopped_by"] == signal.Signals(sig).name
    assert doc["steps"] == PAUSE_MS - doc["start_ms"] + 1 and doc["setpoints_sent"] > 0
    assert stats["armed"] is (not disarm)


def test_signing_both_sides_flies_and_unsigned_daemon_cannot_arm():
    doc, stats, _, code = fly_daemon((*VEHICLE_1KHZ, "--sensors", "partial", "--signing-key", KEY),
                              ("--duration-s", "2", "--trajectory", "hover", "--signing-key", KEY))
    assert code == 0 and doc["steps"] == 2000
    assert stats["counters"]["setpoint_accepted"] >= 2000
    assert stats["counters"].get("unsigned_rejected", 0) == 0
    doc, stats, err, code = fly_daemon((*VEHICLE_1KHZ, "--sensors", "partial", "--signing-key", KEY),
                                ("--duration-s", "2", "--arm-timeout-s", "1.5"), timeout_s=60)
    assert code == 3 and "arm" in doc["error"]
    assert stats["counters"]["unsigned_rejected"] > 0 and not stats["armed"]


def test_land_at_end_lands_and_disarms():
    doc, stats, err, code = fly_daemon((*VEHICLE_1KHZ, "--sensors", "partial"),
                                ("--trajectory", "hover", "--duration-s", "3", "--land-at-end"))
    assert code == 0 and "disarmed" in err
    assert not stats["armed"] and stats["failsafe"] is None
    assert doc["flight_sim_s"] > 3.0 + 1.0  # descended from 1 m at 0.5 m/s


def test_no_vehicle_is_a_clear_error():
    with launch_offboard("--json", "--heartbeat-timeout-s", "0.5") as d:
        doc = d.wait_json(30)
    assert d.returncode == 3 and "vehicle heartbeat" in doc["error"]


@pytest.mark.parametrize("argv, text", [
    (["--connect", "tcp:1.2.3.4:5"], "--connect"),
    (["--connect", "udpin:127.0.0.1:99999"], "out of range"),
    (["--duration-s", "-1"], "--duration-s"),
    (["--control-rate-hz", "0"], "--control-rate-hz"),
])
def test_bad_command_line(argv, text, capsys):
    assert cli_main(["offboard", *argv]) == 2
    assert text in capsys.readouterr().err


def test_port_in_use_is_a_clear_error(capsys):
    with Peer() as busy:
        assert cli_main(["offboard", "--connect", f"udpin:127.0.0.1:{busy.port}"]) == 2
    assert "in use" in capsys.readouterr().err


def test_bad_config_file(tmp_path, capsys):
    p = tmp_path / "c.toml"
    p.write_text("[cascade]\nobserver = 'magic'\n")
    assert cli_main(["offboard", "--config", str(p)]) == 2
    assert "observer" in capsys.readouterr().err
    p.write_text("[cascade]\n[cascade.attitude]\ngama1 = 3\n")
    assert cli_main(["offboard", "--config", str(p)]) == 2
    assert "gama1" in capsys.readouterr().err
    p.write_text("[vehicle]\n")
    assert cli_main(["offboard", "--config", str(p)]) == 2
    assert "unknown table" in capsys.readouterr().err

"""`quadsto-vehicle --instances N`: N vehicles in one process, each with its own links, sysid
and lockstep; bad options are one clear line; stopping the host stops every vehicle."""

from __future__ import annotations

import subprocess
import sys

import pytest

from gcs_tools.sitl import wait_until
from vehicle.launch import Peer, drive_lockstep, launch_vehicle, setpoint_message

pytestmark = pytest.mark.sitl


@pytest.mark.parametrize("args, message", [
    (("--instances", "0"), "--instances must be >= 1, got 0"),
    (("--instances", "65"), "--instances must be 1..64"),
    (("--instance", "250", "--instances", "6"), "instances up to 255 exceed 254"),
    (("--instances", "41"), "instance 40's controller port 14580 is instance 0's offboard bind"),
    (("--instances", "2", "--offboard-target", "127.0.0.1:5000"),
     "conflicting options: --offboard-target 127.0.0.1:5000 would be shared by the 2 instances"),
    (("--instances", "2", "--gcs-bind", "127.0.0.1:18570"), "--gcs-bind 127.0.0.1:18570 would be"),
    (("--instances", "2", "--tlog", "x.tlog"), "--tlog x.tlog would be shared"),
    (("--instances", "3", "--offboard-target", "127.0.0.1:7001,127.0.0.1:7002"),
     "--offboard-target: 2 values for 3 instances"),
    (("--instances", "2", "--offboard-target", "127.0.0.1:7001,127.0.0.1:7001"),
     "instances 0 and 1 would share the controller 127.0.0.1:7001"),
    (("--instances", "2", "--vehicle-name", "a,a"), "would share the vehicle name a"),
    (("--formation", "grid"), "conflicting options: --formation/--spacing-m need --instances"),
    (("--instances", "2", "--spacing-m", "0"), "--spacing-m must be a finite number > 0"),
])
def test_bad_instances_options_are_one_line_exit_2(args, message):
    r = subprocess.run([sys.executable, "-m", "vehicle.cli", "--clock", "lockstep", *args],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and message in r.stderr, r.stderr
    assert len(r.stderr.strip().splitlines()) == 1 and "Traceback" not in r.stderr
    assert r.stdout == ""  # nothing started: no ready line


def test_host_vehicles_are_separate_systems_and_stop_cleanly():
    """Three vehicles, one process: each has its own sysid on the one GCS port, steps only on
    its own controller's setpoints (a setpoint for another sysid is refused, not forwarded),
    reaches --max-steps alone (its stats line while the others fly on), and SIGTERM stops the
    rest, each with its stats line, the process gone with status 0."""
    peers = [Peer() for _ in range(4)]
    gcs, ctl = peers[0], peers[1:]
    try:
        with launch_vehicle("--max-steps", "30", gcs_target=gcs.port,
                            offboard_target=[c.port for c in ctl], instances=3) as host:
            readies = host.readies
            assert [(r["instance"], r["sysid"]) for r in readies] == [(0, 1), (1, 2), (2, 3)]
            assert len({r["pid"] for r in readies}) == 1 == len({host.pid} | {r["pid"]
                                                                              for r in readies})
            binds = {tuple(r[k]["bind"]) for r in readies for k in ("gcs", "offboard")}
            assert len(binds) == 6  # every link its own socket
            addr = [tuple(r["offboard"]["bind"]) for r in readies]
            # vehicle 0 refuses a setpoint for sysid 2 (it is not forwarded to vehicle 1)
            ctl[0].send_to(addr[0], setpoint_message(0, [0.0] * 4, target_system=2))
            steps1 = drive_lockstep(ctl[1], addr[1], 12, target_system=2)
            assert [a.time_boot_ms for a, _ in steps1] == [4 * k for k in range(12)]
            drive_lockstep(ctl[2], addr[2], 30, target_system=3)  # to its --max-steps
            wait_until(lambda: host.all_stats, 10.0, "vehicle 3's stats line at --max-steps")
            assert [s["instance"] for s in host.all_stats] == [2]
            gcs.drain()  # what vehicle 3 sent before it closed
            hb = {m.get_srcSystem() for m in gcs.collect(1.5, "HEARTBEAT")}
            assert hb == {1, 2}  # vehicle 3 is done and closed; the others still stream
            assert host.all_stats[0]["steps"] == 30
            drive_lockstep(ctl[1], addr[1], 3, target_system=2)  # vehicle 2 flies on
            assert host.alive()
            stats = host.stop()
            assert host.proc.returncode == 0
        by_instance = {s["instance"]: s for s in host.all_stats}
        assert sorted(by_instance) == [0, 1, 2] and stats == host.all_stats[-1]
        assert [by_instance[i]["steps"] for i in range(3)] == [0, 15, 30]
        assert by_instance[0]["counters"].get("other_target", 0) == 1
        assert by_instance[1]["counters"].get("other_target", 0) == 0
        assert not host.alive()
    finally:
        for p in peers:
            p.close()

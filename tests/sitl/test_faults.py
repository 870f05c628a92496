"""Faults: the daemon killed and restarted, the vehicle killed and restarted, a lossy link.

Real processes, killed by PID with SIGKILL (no chance to say goodbye). Real time where the
vehicle's failsafe timer must run on its own; lockstep where the result must be exact.
"""

from __future__ import annotations

import math
import os
import re
import signal
import sys
import time
from pathlib import Path

import pytest

from gcs_tools.lockstep_gate import LockstepGate
from gcs_tools.udp_proxy import UdpProxy
from quadsto_sitl.cascade import CascadeConfig
from quadsto_sitl.offboard_launch import launch_offboard
from quadsto_sitl.params import load_airframe
from quadsto_sitl.sitl_mirror import MirrorSetup, run_mirror
from quadsto_sitl.trajectories import helix
from vehicle.launch import Peer, launch_vehicle

from gcs_tools.sitl import VEHICLE_1KHZ, wait_until

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "benchmarks"))
from bench_loss import lossy_flight  # noqa: E402  (one implementation: the benchmark's flight)

pytestmark = pytest.mark.sitl
AF = load_airframe()
ARMED = 128  # MAV_MODE_FLAG_SAFETY_ARMED
MAV_STATE_CRITICAL = 5


def _flying(d) -> bool:
    return any("armed: flying" in line for line in d.err_lines)


class GcsLog:
    """Questions to a GCS Peer: `seen` also searches what arrived before, `next` only new."""

    def __init__(self, peer: Peer) -> None:
        self.peer = peer

    def seen(self, types, cond, timeout_s: float, what: str):
        msg = self.peer.seen_or_recv(types, timeout_s, cond)
        if msg is None:
            raise TimeoutError(what)
        return msg

    def next(self, types, cond, timeout_s: float, what: str):
        msg = self.peer.recv(types, timeout_s, cond)
        if msg is None:
            raise TimeoutError(what)
        return msg


def test_daemon_killed_vehicle_fails_safe_and_lands_then_a_new_daemon_rearms():
    """Real time, 4 ms: SIGKILL the daemon in flight; COM_OF_LOSS_T = 1 s of simulated time."""
    with Peer() as gcs, launch_offboard("--json", "--duration-s", "60",
                                        "--trajectory", "hover") as d1:
        with UdpProxy(("127.0.0.1", d1.port)) as relay, launch_vehicle(
                "--clock", "realtime", "--control-ms", "4", "--sensors", "partial",
                "--setpoint-timeout-s", "1.0", "--failsafe", "land", gcs_target=gcs.port,
                offboard_target=relay.listen_port) as v:
            log = GcsLog(gcs)
            wait_until(lambda: _flying(d1), 60, "daemon never armed")
            # Up at the hover point (1 m): LOCAL_POSITION_NED z < -0.8.
            log.next("LOCAL_POSITION_NED", lambda m: m.z < -0.8, 30, "never climbed")
            os.kill(d1.pid, signal.SIGKILL)
            d1.proc.wait(10)
            fs = log.seen("STATUSTEXT", lambda m: m.text.startswith("Failsafe: no setpoint"),
                          10, "no failsafe STATUSTEXT")
            lost_s = float(re.search(r"for ([\d.]+) s", fs.text).group(1))
            # Simulated time: entered at the first step boundary after the 1 s timeout.
            assert 1.0 < lost_s <= 1.0 + 0.004 + 1e-9 and fs.text.endswith("landing")
            log.seen("HEARTBEAT", lambda m: m.system_status == MAV_STATE_CRITICAL and
                     m.get_srcComponent() == 1, 5, "HEARTBEAT not CRITICAL")
            log.seen("STATUSTEXT", lambda m: m.text == "Failsafe landing complete", 20,
                     "never landed")
            down = gcs.recv("LOCAL_POSITION_NED", 3)
            assert down.z > -0.05  # on the ground (NED z = -altitude)
            log.next("HEARTBEAT", lambda m: not (m.base_mode & ARMED) and
                     m.get_srcComponent() == 1, 5, "not disarmed after landing")
            # A new daemon on a new port: the relay now forwards to it.
            with launch_offboard("--json", "--duration-s", "3", "--trajectory", "hover") as d2:
                relay.peer_addr = ("127.0.0.1", d2.port)
                log.seen("STATUSTEXT", lambda m: m.text == "Failsafe cleared by re-arm", 60,
                         "new daemon did not re-arm")
                log.next("LOCAL_POSITION_NED", lambda m: m.z < -0.8, 30, "did not fly again")
                doc = d2.wait_json(60)
            stats = v.stop()
    assert d2.returncode == 0 and doc["steps"] > 0 and doc.get("error") is None
    assert stats["armed"] and stats["failsafe"] is None


def test_vehicle_killed_and_restarted_daemon_notices_and_follows_the_new_stream():
    """Lockstep: SIGKILL the vehicle in flight, start another on the same daemon port.

    The daemon counts the gap, sends nothing into it, survives the new vehicle's clock
    starting again at 0 (samples older than its last one are refused as stale, never flown
    on), and keeps answering every sample, so the new vehicle's lockstep runs; it sees the
    restart and re-arms the new vehicle (tests/sitl/test_offboard_restart.py flies it through).
    """
    args = (*VEHICLE_1KHZ, "--sensors", "partial")
    with Peer() as gcs, launch_offboard("--json", "--duration-s", "8") as d:
        with LockstepGate(d.port) as gate:
            # killed in the flight paused at 2.5 s of simulated time, well past RESTART_BACK_MS
            # (1 s): the new clock at 0 is then a restart, not a reordering; and the 8 s
            # trajectory cannot end first, however slow the machine
            gate.pause_at(2500)
            v1 = launch_vehicle(*args, gcs_target=gcs.port, offboard_target=gate.port)
            try:
                assert gate.wait_paused(60) == 2500, "the first vehicle never flew 2.5 s"
                wait_until(lambda: _flying(d), 30, "daemon never armed")
                os.kill(v1.pid, signal.SIGKILL)
                v1.proc.wait(10)
            finally:
                v1.stop()
        # The flight is over (its vehicle dead): 1 s of wall time is a gap to the daemon, whose
        # telemetry timeout (0.5 s) is wall time; a slower machine only makes it longer.
        time.sleep(1.0)
        gcs.drain()  # what the first vehicle sent: from here on, the new one only
        with launch_vehicle(*args, gcs_target=gcs.port, offboard_target=d.port) as v2:
            wait_until(lambda: "telemetry back after" in d.stderr(), 30, "gap never noticed")
            # the restart seen, the new vehicle re-armed (its HEARTBEAT at 1 Hz says so)
            wait_until(lambda: "re-armed: flying the trajectory again" in d.stderr(), 60,
                       "the daemon never re-armed the new vehicle")
            assert gcs.recv("HEARTBEAT", 30.0, lambda m: m.base_mode & ARMED
                            and m.get_srcComponent() == 1) is not None, "not armed"
            d.signal(signal.SIGTERM)
            doc = d.wait_json(30)
            stats = v2.stop()
    assert doc["telemetry_gaps"] >= 1
    assert doc["rejected"]["stale"] > 0  # the restarted clock: refused, not flown on
    assert doc["setpoints_sent"] == doc["telemetry_received"]  # every sample answered, no more
    c = stats["counters"]
    assert stats["steps"] > 100  # the new vehicle's lockstep ran on the daemon's replies
    assert c.get("setpoint_ignored_disarmed", 0) > 0  # it starts disarmed, as after a boot
    assert doc["vehicle_restarts"] == 1 and stats["armed"]  # ... and the daemon re-armed it


def test_lockstep_through_a_lossy_link_is_exact():
    """1 % loss each way, 4 ms jittered delay: re-sends recover every step, the flight is exact."""
    with Peer() as gcs, launch_offboard("--json", "--duration-s", "2") as d:
        with UdpProxy(("127.0.0.1", d.port), loss=0.01, delay_s=0.0005, jitter_s=0.0005,
                      seed=3) as proxy, launch_vehicle(
                *VEHICLE_1KHZ, "--sensors", "partial", "--resend-s", "0.02",
                gcs_target=gcs.port, offboard_target=proxy.listen_port) as v:
            doc = d.wait_json(180)
            stats = v.stop()
    assert proxy.stats.dropped_loss > 10
    assert stats["counters"]["resends"] > 0
    m = run_mirror(AF, helix(), CascadeConfig(), 2.0, MirrorSetup(start_ms=doc["start_ms"]))
    assert doc["iae"] == m["iae"] and doc["ise"] == m["ise"]


def test_real_time_flight_degrades_with_loss_but_flies():
    low = lossy_flight(0.05, duration_s=7.0)
    high = lossy_flight(0.30, duration_s=7.0)
    print(f"\nloss 5 %: {low}\nloss 30 %: {high}")
    for r in (low, high):
        assert r["error"] is None and r["failsafe"] is None
        assert math.isfinite(r["position_rms_m"])
        assert abs(r["dropped_fraction"] - r["loss"]) < 0.05  # the proxy did what it says
    assert low["position_rms_m"] < 0.10  # a modest loss still tracks the helix
    assert high["missed_setpoints"] > low["missed_setpoints"] > 0
    assert high["telemetry_lost"] > low["telemetry_lost"] > 0


def test_daemon_survives_estimates_beyond_float32():
    """Found by bench_loss at 50 % loss: a diverged STO estimate (finite, > 3.4e38) made the
    DEBUG_FLOAT_ARRAY pack raise OverflowError and killed the daemon in flight. The daemon's
    payload goes out through its shell (udpout to a peer) and is read back."""
    import types

    import numpy as np

    from quadsto_sitl.offboard import events as ev
    from quadsto_sitl.offboard.config import DaemonConfig
    from quadsto_sitl.offboard.shell import OffboardShell
    from quadsto_sitl.offboard.supervisor import estimates_payload

    huge = np.full(6, 1e300)
    core = types.SimpleNamespace(velocity_estimate=huge, position_estimate=-huge,
                                 reference=np.zeros(6), y=np.full(6, np.nan))
    with Peer() as peer:
        shell = OffboardShell(DaemonConfig(connect=f"udpout:127.0.0.1:{peer.port}"))
        try:
            shell.execute([ev.Estimates(5, estimates_payload(core))])
            msg = peer.recv("DEBUG_FLOAT_ARRAY", 2.0)
        finally:
            shell.close()
    assert msg is not None and msg.data[0] == math.inf and msg.data[6] == -math.inf
    assert math.isnan(msg.data[18]) and msg.time_usec == 5000

"""Fuzz during a lockstep flight: >100,000 hostile datagrams at the vehicle's and the daemon's
ports (gcs_tools.fuzz: random bytes, bad CRC, lying lengths, truncated frames, MAVLink 1,
hostile values, other systems, glued frames). Nothing crashes or stalls, every kind is counted,
and the flight is bit-identical to its offline twin (run_mirror = the same flight undisturbed).

Two flights, so both of the daemon's receive paths are fuzzed: signed (pymavlink's verifying
parser; the vehicle must refuse every unsigned hostile frame) and unsigned (the daemon's fast
telemetry decoder; the well-formed hostile frames at the vehicle address another system, since
an unsigned link obeys anyone's commands by design).
"""

from __future__ import annotations

import threading

import pytest

from gcs_tools.fuzz import blast
from quadsto_sitl.cascade import CascadeConfig
from quadsto_sitl.params import load_airframe
from quadsto_sitl.sitl_mirror import MirrorSetup, run_mirror
from quadsto_sitl.trajectories import helix

from gcs_tools.lockstep_gate import gated_flight
from gcs_tools.sitl import VEHICLE_1KHZ, wait_until

pytestmark = pytest.mark.sitl
AF = load_airframe()
KEY = "3c" * 32
DURATION_S = 20.0
N_PER_PORT = 30_000  # x 4 ports (vehicle GCS + offboard, daemon twice) = 120,000 per flight
RATE_HZ = 8_000.0    # per blaster: spread over the flight rather than overflow socket buffers


def _fuzz_flight(signed: bool) -> tuple[dict, dict, dict]:
    key = ("--signing-key", KEY) if signed else ()
    # Unsigned: hostile commands go to other systems (2..201, never 1 nor broadcast 0).
    vehicle_target = 1 if signed else 2
    # The gate holds the flight 1 s before its end until the blast is over: the fuzz runs
    # through the flight's steps, and the flight cannot end first, however the machine runs.
    with gated_flight((*VEHICLE_1KHZ, "--sensors", "partial", *key),
                      ("--duration-s", f"{DURATION_S:g}", *key),
                      int((DURATION_S - 1.0) * 1000)) as (d, v, gate, _gcs):
        wait_until(lambda: any("armed: flying" in x for x in d.err_lines), 60, "never armed")
        daemon = ("127.0.0.1", d.port)
        jobs = [(v.offboard_addr, 11, vehicle_target), (v.gcs_addr, 12, vehicle_target),
                (daemon, 13, 1), (daemon, 14, 1)]
        sent: dict = {}

        def run(i, addr, seed, target):
            sent[i] = blast(addr, N_PER_PORT, seed=seed, target_system=target,
                            max_seconds=40.0, rate_hz=RATE_HZ)

        threads = [threading.Thread(target=run, args=(i, *j)) for i, j in enumerate(jobs)]
        for t in threads:
            t.start()
        for t in threads:
            t.join(60)
        alive_after_blast = d.returncode is None and v.alive()
        gate.resume()  # (paused or not yet: the rest of the flight is free)
        doc = d.wait_json(180)
        stats = v.stop()
    assert alive_after_blast, "a process died during the fuzz"
    totals = {"vehicle": sum(sum(sent[i].values()) for i in (0, 1)),
              "daemon": sum(sum(sent[i].values()) for i in (2, 3))}
    return doc, stats, totals


@pytest.mark.parametrize("signed", [True, False], ids=["signed", "unsigned"])
def test_fuzz_during_lockstep_flight_changes_nothing(signed):
    doc, stats, sent = _fuzz_flight(signed)
    assert sent["vehicle"] + sent["daemon"] >= 100_000
    assert doc.get("error") is None and doc["steps"] == int(DURATION_S * 1000)
    c = stats["counters"]
    refused = sum(c.get(k, 0) for k in ("malformed", "mavlink1", "other_target",
                                        "unsigned_rejected", "bad_signature", "replayed"))
    received = c["gcs.rx_datagrams"] + c["offboard.rx_datagrams"]
    print(f"\nsigned={signed}: vehicle sent {sent['vehicle']}, received {received}, refused "
          f"{refused} {({k: v for k, v in c.items() if 'rx' not in k})}; daemon sent "
          f"{sent['daemon']}, bad_packets {doc['bad_packets']}, foreign "
          f"{doc['foreign_messages']}, telemetry gaps {doc['telemetry_gaps']}")
    # The kernel may drop datagrams when a socket buffer is full; most must have been handled.
    assert received >= 0.3 * sent["vehicle"] and refused >= 0.8 * (received - c["steps"] - 50)
    assert c["malformed"] > 0
    assert c.get("mavlink1", 0) > 0 or signed  # signed: a MAVLink 1 frame is an unsigned one
    assert c.get("unsigned_rejected" if signed else "other_target", 0) > 1000
    assert doc["bad_packets"] + doc["foreign_messages"] >= 0.3 * sent["daemon"]
    assert doc["telemetry_rejected"] == 0
    # Nothing the fuzz sent reached the plant or the controller: equal to the clean twin.
    m = run_mirror(AF, helix(), CascadeConfig(), DURATION_S, MirrorSetup(start_ms=doc["start_ms"]))
    assert doc["iae"] == m["iae"] and doc["ise"] == m["ise"]
    assert stats["armed"] and stats["failsafe"] is None

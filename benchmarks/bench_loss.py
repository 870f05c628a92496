"""Tracking vs packet loss: real-time helix flights through a lossy UDP proxy, one per loss rate.

Each flight: `quadsto-vehicle --clock realtime --control-ms 4 --sensors partial` and the
`quadsto-sitl offboard` daemon (STO + BSMC, the paper's helix), with gcs_tools.udp_proxy.UdpProxy
on the offboard link dropping each datagram, in both directions, with probability `loss` (seeded)
and optionally delaying it. A telemetry sample is usable only if both its ATTITUDE and its
LOCAL_POSITION_NED arrive, and the reply can be lost too, so a step keeps its setpoint with
probability about (1 - loss)^3.

Prints one row per loss rate: the daemon's position RMS over [5 s, end] (cm), the IAE on x, y,
z, telemetry samples lost (holes in time_boot_ms as the daemon sees them), steps the vehicle
ran without a fresh setpoint, the fraction the proxy really dropped, and whether the vehicle's
setpoint-loss failsafe fired.

    python benchmarks/bench_loss.py [--loss 0,0.02,0.05,0.1,0.2,0.3,0.5] [--delay-ms 0]
                                    [--duration-s 10] [--seed 1] [--json]

Loopback only, free ports, every process stopped by its PID.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
os.environ["MAVLINK20"] = "1"

from gcs_tools.udp_proxy import UdpProxy  # noqa: E402
from quadsto_sitl.offboard_launch import launch_offboard  # noqa: E402
from vehicle.launch import Peer, launch_vehicle  # noqa: E402


def lossy_flight(loss: float, *, seed: int = 1, duration_s: float = 10.0, delay_s: float = 0.0,
                 jitter_s: float = 0.0, control_ms: int = 4) -> dict:
    """One real-time flight through UdpProxy(loss, delay); returns its figures (see module)."""
    # --param-timeout-s 15: the flight measures tracking under loss; at 30 % loss each way the
    # parameter phase can outlast the default 5 s when the machine is loaded (seen in CI runs)
    with Peer() as gcs, launch_offboard("--json", "--duration-s", f"{duration_s:g}",
                                        "--telemetry-timeout-s", "2",
                                        "--param-timeout-s", "15") as d:
        with UdpProxy(("127.0.0.1", d.port), loss=loss, delay_s=delay_s, jitter_s=jitter_s,
                      seed=seed) as proxy, launch_vehicle(
                "--clock", "realtime", "--control-ms", str(control_ms), "--sensors", "partial",
                gcs_target=gcs.port, offboard_target=proxy.listen_port) as v:
            try:
                doc = d.wait_json(60 + 3 * duration_s)
            except RuntimeError as exc:  # the daemon died or hung: a row that says so
                doc = {"error": f"daemon: {str(exc).splitlines()[0]}"}
            stats = v.stop()
    c = stats["counters"]
    steps = stats["steps"]  # (the vehicle is stopped by PID either way)
    fresh = c.get("setpoint_accepted", 0) + c.get("setpoint_ignored_disarmed", 0) + \
        c.get("setpoint_ignored_failsafe", 0)
    total = proxy.stats.to_peer + proxy.stats.to_vehicle
    return {"loss": loss, "delay_ms": delay_s * 1e3, "position_rms_m": doc.get("position_rms_m"),
            "iae": doc.get("iae"), "error": doc.get("error"),
            "telemetry_lost": doc.get("telemetry_lost"),
            "telemetry_received": doc.get("telemetry_received"),
            "steps": steps, "missed_setpoints": max(0, steps - fresh),
            "dropped_fraction": proxy.stats.dropped_loss / max(total, 1),
            "failsafe": stats["failsafe"], "vehicle_failsafe_seen": doc.get("vehicle_failsafe_seen")}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--loss", default="0,0.02,0.05,0.1,0.2,0.3,0.5",
                    help="comma-separated loss probabilities per datagram")
    ap.add_argument("--delay-ms", type=float, default=0.0, help="one-way proxy delay")
    ap.add_argument("--jitter-ms", type=float, default=0.0)
    ap.add_argument("--duration-s", type=float, default=10.0)
    ap.add_argument("--control-ms", type=int, default=4)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args(argv)
    try:
        rates = [float(x) for x in a.loss.split(",") if x.strip()]
    except ValueError:
        ap.error(f"--loss: not a list of numbers: {a.loss!r}")
    if not rates or any(not 0.0 <= r <= 1.0 for r in rates):
        ap.error("--loss values must be in [0, 1]")
    rows = []
    print(f"real time, {a.control_ms} ms control, helix {a.duration_s:g} s, delay "
          f"{a.delay_ms:g} ms + jitter {a.jitter_ms:g} ms, seed {a.seed}")
    print(f"{'loss':>6} {'dropped':>8} {'pos RMS cm':>10} {'IAE x':>8} {'IAE y':>8} {'IAE z':>8} "
          f"{'tlm lost':>9} {'missed sp':>10} {'steps':>7} {'failsafe':>9}")
    for r in rates:
        row = lossy_flight(r, seed=a.seed, duration_s=a.duration_s, delay_s=a.delay_ms / 1e3,
                           jitter_s=a.jitter_ms / 1e3, control_ms=a.control_ms)
        rows.append(row)
        rms = row["position_rms_m"]
        iae = row["iae"] or {}
        f = lambda k: f"{iae[k]:8.4f}" if k in iae else f"{'-':>8}"  # noqa: E731
        print(f"{r:6.2f} {row['dropped_fraction']:8.3f} "
              f"{(rms * 100 if rms is not None else float('nan')):10.3f} {f('x')} {f('y')} "
              f"{f('z')} {row['telemetry_lost']!s:>9} {row['missed_setpoints']:>10} "
              f"{row['steps']:>7} {str(row['failsafe'] or row['vehicle_failsafe_seen']):>9}"
              + (f"  error: {row['error']}" if row["error"] else ""), flush=True)
    print("dropped: fraction of datagrams the proxy dropped (both directions); tlm lost: samples "
          "missing in the daemon's time_boot_ms sequence; missed sp: vehicle steps run without a "
          "fresh setpoint")
    if a.json:
        print(json.dumps(rows))
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""Fleet cost: aggregate lockstep control steps/s of N vehicle + daemon pairs, and the largest N
that holds real time on this machine.

Each fleet is `quadsto-sitl fleet` (one process per vehicle and per daemon, free ports, the GCS
link to a sink socket), the helix at 1 ms control. Lockstep: N = 1, 2, 4, 8 with 4 kHz physics
(bench_lockstep's settings); the aggregate is every vehicle's steps over the longest flight,
and each N is also given as a multiple of N = 1 measured in the same run. Real time: 1 kHz
physics at 1 ms control, N = 1, 2, 4, ... while every vehicle flies with no overrun (the
vehicle's real-time clock counts a step that started a whole period late) and every daemon
succeeds.

    python benchmarks/bench_fleet.py [--sizes 1,2,4,8] [--duration-s 6] [--realtime-max 8]
"""

from __future__ import annotations

import argparse
import os
import socket
import statistics
import sys

sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))

from quadsto_sitl.cli import build_parser  # noqa: E402
from quadsto_sitl.fleet import fly_fleet  # noqa: E402


def fleet(n: int, duration_s: float, realtime: bool, gcs_port: int) -> dict:
    argv = ["fleet", "--vehicles", str(n), "--duration-s", str(duration_s), "--ports", "free",
            "--gcs-target", f"127.0.0.1:{gcs_port}", "--control-ms", "1",
            "--physics-hz", "1000" if realtime else "4000",
            "--timeout-s", str(duration_s * 10 + 120)]
    if realtime:
        argv.append("--realtime")
    return fly_fleet(build_parser("fleet").parse_args(argv))


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--sizes", default="1,2,4,8", help="lockstep fleet sizes")
    ap.add_argument("--duration-s", type=float, default=6.0)
    ap.add_argument("--repeats", type=int, default=1, help="lockstep flights per size")
    ap.add_argument("--realtime-max", type=int, default=8, help="largest real-time N tried")
    a = ap.parse_args()
    sink = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)  # the GCS: receives, never reads
    sink.bind(("127.0.0.1", 0))
    port = sink.getsockname()[1]
    print(f"fleet, lockstep, 1 ms control, 4 kHz physics, {a.duration_s:g} s helix, "
          f"{os.cpu_count()} cores")
    base = None
    for n in (int(v) for v in a.sizes.split(",")):
        rates, per = [], []
        for _ in range(a.repeats):
            f = fleet(n, a.duration_s, False, port)
            rates.append(f["fleet"]["aggregate_steps_per_s"] or 0.0)
            per += [r["steps_per_s"] or 0.0 for r in f["vehicles"]]
            ok = f["fleet"]["all_ok"]
        agg = statistics.median(rates)
        base = base or agg
        print(f"  N = {n}: aggregate {agg:8.0f} steps/s ({agg / base:4.2f}x N = 1), per vehicle "
              f"median {statistics.median(per):6.0f} steps/s, all ok: {ok}; load "
              f"{os.getloadavg()[0]:.2f}")
    print(f"real time, 1 ms control, 1 kHz physics, {a.duration_s:g} s helix:")
    held = 0
    n = 1
    while n <= a.realtime_max:
        f = fleet(n, a.duration_s, True, port)["fleet"]
        good = f["all_ok"] and f["overruns"] == 0
        print(f"  N = {n}: {f['ok']}/{n} daemons ok, overruns {f['overruns']}, position RMS max "
              f"{(f['position_rms_m_max'] or float('nan')) * 100:.2f} cm -> "
              f"{'holds' if good else 'does not hold'} real time; load {os.getloadavg()[0]:.2f}")
        if not good:
            break
        held = n
        n *= 2
    print(f"largest N holding real time: {held}" + (" (or more: not tried)" if n > a.realtime_max
                                                   else ""))
    sink.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())

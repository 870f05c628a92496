"""Fleet cost, three vehicle hostings in the same run: one `quadsto-vehicle` process per vehicle
(the default; in lockstep vehicle i and its daemon on one core), the same unpinned
(`--cpu none`), one process hosting all N (`quadsto-sitl fleet --one-process`), and two hosts of
N/2 (`--vehicles-per-process ceil(N/2)`: one per core here).

Each fleet is `quadsto-sitl fleet` (one offboard daemon per vehicle in every mode, free ports,
the GCS link to a sink socket), the helix at 1 ms control. Lockstep: N = 1, 2, 4, 8 with 4 kHz
physics (bench_lockstep's settings), the modes alternating flight by flight; the aggregate is
every vehicle's steps over the longest flight, the median over the repeats, each mode also as a
multiple of its own N = 1 and as a ratio to process-per-vehicle at the same N, with the
vehicle side's CPU per step, resident MB and seconds to all vehicles ready.
Real time: 1 kHz physics at 1 ms control, N growing (the hostings alternating flight by
flight) while the median of --realtime-repeats flights has every daemon ok and 0 overruns (the vehicle's real-time clock counts a step more
than 0.1 s late); the p99 step-period deviation is printed too. Last, the compiled physics of one vehicle step
in-process: what a batched compiled step over N plants could save at most.

    python benchmarks/bench_fleet.py [--sizes 1,2,4,8] [--duration-s 6] [--repeats 3]
                                     [--realtime-sizes 1,2,3,4,6,8] [--realtime-repeats 3]
"""

from __future__ import annotations

import argparse
import math
import os
import socket
import statistics
import sys
import time

sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))

from quadsto_sitl.cli import build_parser  # noqa: E402
from quadsto_sitl.errors import ConfigError  # noqa: E402
from quadsto_sitl.fleet import fly_fleet  # noqa: E402

# how the N vehicles are hosted: the fleet's options for a fleet of n
# (per-vehicle: in lockstep vehicle i and its daemon share a core, fleet's --cpu auto;
# unpinned: the same with --cpu none; in real time auto is unpinned, so that mode is skipped)
MODES = {"per-vehicle": lambda n: (), "unpinned": lambda n: ("--cpu", "none"),
         "one-process": lambda n: ("--one-process",),
         "two hosts": lambda n: ("--vehicles-per-process", str(-(-n // 2)))}
LOCKSTEP_ONLY = ("unpinned",)


def fleet(n: int, duration_s: float, realtime: bool, gcs_port: int, mode: tuple) -> dict:
    """One fleet's summary; a fleet that could not start (e.g. a just-freed port taken by
    another program meanwhile) is a failed flight, said on stderr, not the end of the run."""
    try:
        return _fleet(n, duration_s, realtime, gcs_port, mode)
    except (RuntimeError, ConfigError) as exc:
        print(f"  (N = {n} {' '.join(mode)}: {str(exc).splitlines()[-1]})", file=sys.stderr)
        return {"fleet": {"aggregate_steps_per_s": None, "vehicle_cpu_us_per_step": None,
                          "vehicle_rss_mb": None, "vehicles_ready_s": None, "all_ok": False,
                          "ok": 0, "overruns": None, "period_dev_p99_us_max": None}}


def _fleet(n: int, duration_s: float, realtime: bool, gcs_port: int, mode: tuple) -> dict:
    argv = ["fleet", "--vehicles", str(n), "--duration-s", str(duration_s), "--ports", "free",
            "--gcs-target", f"127.0.0.1:{gcs_port}", "--control-ms", "1",
            "--physics-hz", "1000" if realtime else "4000",
            "--timeout-s", str(duration_s * 10 + 120), *mode]
    if realtime:
        argv.append("--realtime")
    return fly_fleet(build_parser("fleet").parse_args(argv))


def physics_us_per_step(physics_hz: int, n: int = 20000) -> float:
    """Wall time of the vehicle's compiled plant step (1 ms of flight), in-process."""
    from quadsto_sitl.params import load_airframe
    from vehicle.core import CoreConfig, VehicleCore
    from vehicle.params_table import ParamTable, default_specs

    af = load_airframe()
    cfg = CoreConfig(control_ms=1, physics_hz=physics_hz, sensors="partial")
    core = VehicleCore(af, cfg, ParamTable(default_specs(af, 1, 1, physics_hz)))
    core.arm()
    core.submit_setpoint([0.0, 0.0, 0.0, 0.5])
    core.step(None)
    t = time.perf_counter()
    for _ in range(n):
        core.plant.advance(0.001, cfg.n_substeps, t0_s=0.0, table=None)
    return (time.perf_counter() - t) / n * 1e6


def lockstep(sizes: list[int], a, port: int) -> None:
    print(f"lockstep, 1 ms control, 4 kHz physics, {a.duration_s:g} s helix, median of "
          f"{a.repeats}, {os.cpu_count()} cores; the modes alternate flight by flight")
    print(f"  {'N':>3} {'hosting':12s} {'aggregate steps/s':>17} {'x N=1':>6} "
          f"{'x per-vehicle':>13} {'vehicle CPU us/step':>19} {'RSS MB':>7} {'ready s':>7}  ok"
          f"    load")
    base: dict[str, float] = {}
    keys = ("aggregate_steps_per_s", "vehicle_cpu_us_per_step", "vehicle_rss_mb",
            "vehicles_ready_s")
    for n in sizes:
        got = {m: {k: [] for k in keys} for m in MODES}
        ok = {m: True for m in MODES}
        for _ in range(a.repeats):
            for mode, flags in MODES.items():  # alternating: all see the same load
                f = fleet(n, a.duration_s, False, port, flags(n))["fleet"]
                for k in keys:  # a failed flight counts in "ok", not in the medians
                    if f[k] is not None:
                        got[mode][k].append(f[k])
                ok[mode] = ok[mode] and f["all_ok"]
        med = {m: {k: statistics.median(v) if v else math.nan for k, v in d.items()}
               for m, d in got.items()}
        for mode, m in med.items():
            rate = m[keys[0]]
            base.setdefault(mode, rate)
            print(f"  {n:3d} {mode:12s} {rate:17.0f} {rate / base[mode]:5.2f}x "
                  f"{rate / med['per-vehicle'][keys[0]]:12.2f}x {m[keys[1]]:19.0f} "
                  f"{m[keys[2]]:7.0f} {m[keys[3]]:7.2f}  {str(ok[mode]):5s} "
                  f"{os.getloadavg()[0]:5.2f}", flush=True)


def realtime(sizes: list[int], a, port: int) -> None:
    print(f"real time, 1 ms control, 1 kHz physics, {a.duration_s:g} s helix, "
          f"{a.realtime_repeats} flights per N and hosting, the hostings alternating flight by "
          f"flight (N holds if the median flight has every daemon ok and 0 overruns):")
    held = {m: 0 for m in MODES if m not in LOCKSTEP_ONLY}
    alive = list(held)  # the hostings that held every N so far
    for n in sizes:
        fs: dict[str, list[dict]] = {m: [] for m in alive}
        for _ in range(a.realtime_repeats):
            for mode in alive:
                fs[mode].append(fleet(n, a.duration_s, True, port, MODES[mode](n))["fleet"])
        for mode in list(alive):
            bad = [0 if f["all_ok"] and f["overruns"] == 0 else (f["overruns"] or 1)
                   for f in fs[mode]]
            good = statistics.median(bad) == 0
            devs = [f.get("period_dev_p99_us_max") for f in fs[mode]]
            print(f"  N = {n} {mode:12s}: daemons ok {[f['ok'] for f in fs[mode]]}, overruns "
                  f"{[f['overruns'] for f in fs[mode]]}, step period |dev| p99 max "
                  f"{[d if d is None else round(d) for d in devs]} us -> "
                  f"{'holds' if good else 'does not hold'}; load {os.getloadavg()[0]:.2f}",
                  flush=True)
            if good:
                held[mode] = n
            else:
                alive.remove(mode)
        if not alive:
            break
    for mode, n in held.items():
        more = " (or more: not tried)" if n == sizes[-1] else ""
        print(f"largest N holding real time, {mode}: {n}{more}")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--sizes", default="1,2,4,8", help="lockstep fleet sizes")
    ap.add_argument("--duration-s", type=float, default=6.0)
    ap.add_argument("--repeats", type=int, default=3, help="lockstep flights per size and mode")
    ap.add_argument("--realtime-sizes", default="1,2,3,4,6,8", help="real-time N tried, in order")
    ap.add_argument("--realtime-repeats", type=int, default=3, help="real-time flights per N")
    a = ap.parse_args()
    sink = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)  # the GCS: receives, never reads
    sink.bind(("127.0.0.1", 0))
    port = sink.getsockname()[1]
    try:
        lockstep([int(v) for v in a.sizes.split(",")], a, port)
        realtime([int(v) for v in a.realtime_sizes.split(",")], a, port)
    finally:
        sink.close()
    p1, p4 = physics_us_per_step(1000), physics_us_per_step(4000)
    print(f"compiled physics of one vehicle step (1 ms), in-process: {p1:.1f} us at 1 kHz, "
          f"{p4:.1f} us at 4 kHz: the most a batched compiled step over the N plants could "
          f"save per vehicle step")
    return 0


if __name__ == "__main__":
    sys.exit(main())

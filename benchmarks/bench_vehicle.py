"""Vehicle benchmarks (printed, never asserted).

1. Physics steps/s of the rigid-body plant alone: RK4 sub-steps through the compiled kernel
   (advance_rows) and through RigidBodyPlant.advance per 4 ms control step, numba vs the same
   code with NUMBA_DISABLE_JIT=1 in a subprocess (the baseline), and their ratio.
2. Real-time mode: step-period jitter (p50/p99 of |period - 1 ms|) of the vehicle process at
   1 kHz physics with 1 ms control steps, idle and with a controller answering every step.
3. Lockstep throughput: control steps/s against a pymavlink controller (drive_lockstep).

Medians over repeats. Usage: python benchmarks/bench_vehicle.py [--quick]
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import threading
import time

PLANT_CODE = r"""
import json, sys, time
import numpy as np
from quadsto_sitl.params import Airframe
from quadsto_sitl.rigidbody import N_STATE, RigidBodyPlant, advance_rows, pack_params
n_sub, n_ctrl, repeats = int(sys.argv[1]), int(sys.argv[2]), int(sys.argv[3])
af = Airframe()
prm = pack_params(af)
x = np.zeros(N_STATE); x[2] = 1e6; x[6] = 1.0; x[10:13] = (0.3, -0.2, 0.1)
f = np.full(4, af.hover_thrust_n / 4); work = np.zeros((5, N_STATE))
rows = np.zeros((n_sub, 12))
advance_rows(x, f, prm, 1e-3, rows[:1], work)  # compile / warm
kern = []
for _ in range(repeats):
    t0 = time.perf_counter(); advance_rows(x, f, prm, 1e-3, rows, work)
    kern.append(n_sub / (time.perf_counter() - t0))
p = RigidBodyPlant(af); p.reset(position_m=(0, 0, 1e6))
p.set_command(af.hover_thrust_n, (0.01, 0.0, 0.0)); p.advance(0.004, 4)
plant = []
for _ in range(repeats):
    t0 = time.perf_counter()
    for _ in range(n_ctrl):
        p.set_command(af.hover_thrust_n, (0.01, 0.0, 0.0)); p.advance(0.004, 4)
    plant.append(4 * n_ctrl / (time.perf_counter() - t0))
print(json.dumps({"kernel": kern, "plant": plant}))
"""


def plant_rates(jit: bool, n_sub: int, n_ctrl: int, repeats: int) -> dict:
    env = dict(os.environ)
    if not jit:
        env["NUMBA_DISABLE_JIT"] = "1"
    r = subprocess.run([sys.executable, "-c", PLANT_CODE, str(n_sub), str(n_ctrl), str(repeats)],
                       capture_output=True, text=True, env=env, timeout=600, check=True)
    d = json.loads(r.stdout.strip().splitlines()[-1])
    return {k: statistics.median(v) for k, v in d.items()}


def realtime_jitter(seconds: float, with_controller: bool) -> dict:
    from vehicle.launch import Peer, launch_vehicle, setpoint_message
    with Peer() as ctl:
        with launch_vehicle("--clock", "realtime", "--control-ms", "1", "--physics-hz", "1000",
                            "--max-wall-s", str(seconds), offboard_target=ctl.port) as v:
            stop = threading.Event()

            def answer():  # a controller: one setpoint per LOCAL_POSITION_NED
                while not stop.is_set():
                    m = ctl.recv("LOCAL_POSITION_NED", 0.2)
                    if m is not None:
                        ctl.send_to(v.offboard_addr, setpoint_message(m.time_boot_ms * 1000,
                                                                      (0, 0, 0, 0)))
            th = threading.Thread(target=answer, daemon=True)
            if with_controller:
                th.start()
            v.proc.wait(seconds + 30)
            stop.set()
            stats = v.stop()
    return stats["realtime"]


def lockstep_rate(n_steps: int) -> float:
    from vehicle.launch import Peer, drive_lockstep, launch_vehicle
    with Peer() as ctl:
        with launch_vehicle(offboard_target=ctl.port) as v:
            drive_lockstep(ctl, v.offboard_addr, 50)
            t0 = time.perf_counter()
            drive_lockstep(ctl, v.offboard_addr, n_steps)
            return n_steps / (time.perf_counter() - t0)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true")
    a = ap.parse_args()
    reps = 3 if a.quick else 5
    print(f"# bench_vehicle  (python {sys.version.split()[0]}, {os.cpu_count()} cpus, "
          f"medians of {reps})")
    jit = plant_rates(True, 200_000, 5_000, reps)
    nojit = plant_rates(False, 2_000, 200, reps)
    print("plant physics steps/s (RK4 sub-steps)")
    print(f"  compiled kernel  numba {jit['kernel']:12.0f}   no-JIT {nojit['kernel']:9.0f}"
          f"   ratio {jit['kernel'] / nojit['kernel']:7.1f}x")
    print(f"  RigidBodyPlant   numba {jit['plant']:12.0f}   no-JIT {nojit['plant']:9.0f}"
          f"   ratio {jit['plant'] / nojit['plant']:7.1f}x   (4 sub-steps per advance call)")
    seconds = 2.0 if a.quick else 4.0
    for ctl in (False, True):
        runs = [realtime_jitter(seconds, ctl) for _ in range(3 if not a.quick else 1)]
        med = {k: statistics.median(r[k] for r in runs)
               for k in ("period_p50_us", "period_p99_us", "abs_dev_p50_us", "abs_dev_p99_us",
                         "abs_dev_max_us")}
        print(f"real-time 1 ms step, 1 kHz physics, {'controller answering' if ctl else 'idle'}"
              f" ({runs[0]['steps']} steps/run): period p50 {med['period_p50_us']:.1f} us, "
              f"p99 {med['period_p99_us']:.1f} us; |jitter| p50 {med['abs_dev_p50_us']:.1f} us, "
              f"p99 {med['abs_dev_p99_us']:.1f} us, max {med['abs_dev_max_us']:.0f} us, "
              f"overruns {max(r['overruns'] for r in runs)}")
    rates = [lockstep_rate(1000 if a.quick else 3000) for _ in range(reps if not a.quick else 1)]
    print(f"lockstep control steps/s with a pymavlink controller (4 ms step, 4 sub-steps): "
          f"{statistics.median(rates):.0f} ({statistics.median(rates) * 0.004:.1f}x real time)")


if __name__ == "__main__":
    main()

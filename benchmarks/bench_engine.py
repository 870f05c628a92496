"""Offline engine speed: compiled loop vs the same code as plain per-step NumPy.

Prints steps/s of one paper scenario (case 2: 15 s at dt = 1e-4, observer on), the ratio
against the same loop run with NUMBA_DISABLE_JIT=1 (the identical source as plain Python and
NumPy, measured in this run on fewer steps), and the wall time of all of `quadsto-sitl paper`
including process start. Start-up, split: importing the library (numpy + numba + our
modules), the first call (numba loads its target and the cached kernels: the one-off cost of
a process), the warm loop; and whole processes (`quadsto-sitl --help`, `simulate --scenario
case2 --json`) against a bare `python -c pass` in the same run, and `quadsto-vehicle`'s start
-> ready line with and without Zenoh. Medians over repeats.

    python benchmarks/bench_engine.py [--repeats 5]
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import time

sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))
from quadsto_sitl.procs import stop_process  # noqa: E402

CHILD = r"""
import time
t0 = time.perf_counter()
import json, sys
from quadsto_sitl.scenario import load_scenario, run_scenario
t1 = time.perf_counter()
sc = load_scenario("case2", ["sim.duration_s=%s" % sys.argv[1]])
run_scenario(sc)  # warm (compile or cache load)
t2 = time.perf_counter()
walls = []
for _ in range(int(sys.argv[2])):
    r = run_scenario(sc)
    walls.append(r.loop_wall_s)
print(json.dumps({"steps": r.steps, "walls": walls, "import_s": t1 - t0,
                  "first_call_s": t2 - t1}))
"""


def child(duration_s: float, repeats: int, nojit: bool) -> dict:
    env = dict(os.environ)
    if nojit:
        env["NUMBA_DISABLE_JIT"] = "1"
    out = subprocess.run([sys.executable, "-c", CHILD, str(duration_s), str(repeats)], env=env,
                         capture_output=True, text=True, check=True, timeout=1200)
    return json.loads(out.stdout.strip().splitlines()[-1])


PROCESSES = (("python -c pass (baseline)", ["-c", "pass"]),
             ("quadsto-sitl --help", ["-m", "quadsto_sitl.cli", "--help"]),
             ("quadsto-vehicle --help", ["-m", "vehicle.cli", "--help"]),
             ("quadsto-sitl simulate --scenario case2 --json",
              ["-m", "quadsto_sitl.cli", "simulate", "--scenario", "case2", "--json"]))


def _wall(cmd: list[str]) -> float:
    t0 = time.perf_counter()
    subprocess.run(cmd, capture_output=True, check=True, timeout=600)
    return time.perf_counter() - t0


def vehicle_ready_s(zenoh: bool) -> float:
    """Seconds from starting `quadsto-vehicle` (free ports) to its JSON ready line."""
    cmd = [sys.executable, "-m", "vehicle.cli", "--gcs-bind", "127.0.0.1:0", "--offboard-bind",
           "127.0.0.1:0", "--gcs-target", "127.0.0.1:9", "--offboard-target", "127.0.0.1:9"]
    cmd += ["--zenoh-endpoint", "tcp/127.0.0.1:0"] if zenoh else ["--no-zenoh"]
    t0 = time.perf_counter()
    p = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
    try:
        line = p.stdout.readline()
        dt = time.perf_counter() - t0
        if '"ready"' not in line:
            raise RuntimeError(f"no ready line: {line!r}")
        return dt
    finally:
        stop_process(p, 10.0)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--repeats", type=int, default=5)
    args = ap.parse_args()

    jit = child(15.0, args.repeats, nojit=False)
    base = child(0.5, max(1, args.repeats // 2), nojit=True)
    jit_med = statistics.median(jit["walls"])
    base_med = statistics.median(base["walls"])
    jit_sps = jit["steps"] / jit_med
    base_sps = base["steps"] / base_med

    walls = [_wall([sys.executable, "-m", "quadsto_sitl.cli", "paper", "--json"]) for _ in range(3)]
    firsts = [child(15.0, 1, nojit=False) for _ in range(args.repeats)]
    procs = {name: [_wall([sys.executable, *argv]) for _ in range(args.repeats)]
             for name, argv in PROCESSES}

    print(f"paper scenario (case 2, {jit['steps']} steps, observer on), median of {len(jit['walls'])}:")
    print(f"  compiled loop         {jit_med * 1e3:8.1f} ms   {jit_sps:12,.0f} steps/s")
    print(f"  plain NumPy baseline  {base_med * 1e3:8.1f} ms   {base_sps:12,.0f} steps/s "
          f"({base['steps']} steps, same source, NUMBA_DISABLE_JIT=1)")
    print(f"  speed-up              {jit_sps / base_sps:8.0f} x")
    print(f"quadsto-sitl paper (4 runs, process start included), median of 3: "
          f"{statistics.median(walls):.2f} s  (runs: {', '.join(f'{w:.2f}' for w in walls)})")
    med = lambda key: statistics.median(f[key] for f in firsts)  # noqa: E731
    first = med("first_call_s")
    print(f"start-up of one process (warm cache), median of {len(firsts)}: import "
          f"{med('import_s') * 1e3:.0f} ms (numpy, numba, our modules), first call "
          f"{first * 1e3:.0f} ms = kernel load {(first - jit_med) * 1e3:.0f} ms (numba's target, "
          f"scipy as numba's BLAS check imports it, the cached kernels) + the loop "
          f"{jit_med * 1e3:.0f} ms (warm)")
    for zenoh in (False, True):
        r = [vehicle_ready_s(zenoh) for _ in range(args.repeats)]
        print(f"quadsto-vehicle start -> ready line ({'with' if zenoh else 'without'} Zenoh), "
              f"median of {len(r)}: {statistics.median(r):.2f} s (runs: "
              f"{', '.join(f'{v:.2f}' for v in r)})")
    base = statistics.median(procs[PROCESSES[0][0]])
    print(f"whole processes, median of {args.repeats} (load average {os.getloadavg()[0]:.2f}):")
    for name, w in procs.items():
        print(f"  {name:48s} {statistics.median(w):6.2f} s  ({statistics.median(w) / base:4.1f}x "
              f"the bare interpreter)")


if __name__ == "__main__":
    main()

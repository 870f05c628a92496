"""Offline engine speed: compiled loop vs the same code as plain per-step NumPy.

Prints steps/s of one paper scenario (case 2: 15 s at dt = 1e-4, observer on), the ratio
against the same loop run with NUMBA_DISABLE_JIT=1 (the identical source as plain Python and
NumPy, measured in this run on fewer steps), and the wall time of all of `quadsto-sitl paper`
including process start. Medians over repeats.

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

CHILD = r"""
import json, sys
from quadsto_sitl.scenario import load_scenario, run_scenario
sc = load_scenario("case2", ["sim.duration_s=%s" % sys.argv[1]])
run_scenario(sc)  # warm (compile or cache load)
walls = []
for _ in range(int(sys.argv[2])):
    r = run_scenario(sc)
    walls.append(r.loop_wall_s)
print(json.dumps({"steps": r.steps, "walls": walls}))
"""


def child(duration_s: float, repeats: int, nojit: bool) -> dict:
    env = dict(os.environ)
    if nojit:
        env["NUMBA_DISABLE_JIT"] = "1"
    out = subprocess.run([sys.executable, "-c", CHILD, str(duration_s), str(repeats)], env=env,
                         capture_output=True, text=True, check=True, timeout=1200)
    return json.loads(out.stdout.strip().splitlines()[-1])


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

    walls = []
    for _ in range(3):
        t0 = time.perf_counter()
        subprocess.run([sys.executable, "-m", "quadsto_sitl.cli", "paper", "--json"],
                       capture_output=True, check=True, timeout=600)
        walls.append(time.perf_counter() - t0)

    print(f"paper scenario (case 2, {jit['steps']} steps, observer on), median of {len(jit['walls'])}:")
    print(f"  compiled loop         {jit_med * 1e3:8.1f} ms   {jit_sps:12,.0f} steps/s")
    print(f"  plain NumPy baseline  {base_med * 1e3:8.1f} ms   {base_sps:12,.0f} steps/s "
          f"({base['steps']} steps, same source, NUMBA_DISABLE_JIT=1)")
    print(f"  speed-up              {jit_sps / base_sps:8.0f} x")
    print(f"quadsto-sitl paper (4 runs, process start included), median of 3: "
          f"{statistics.median(walls):.2f} s  (runs: {', '.join(f'{w:.2f}' for w in walls)})")


if __name__ == "__main__":
    main()

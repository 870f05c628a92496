"""Offline engine speed: compiled loop vs the same code as plain per-step NumPy.

Prints steps/s of one paper scenario (case 2: 15 s at dt = 1e-4, observer on), the ratio
against the same loop run with NUMBA_DISABLE_JIT=1 (the identical source as plain Python and
NumPy, measured in this run on fewer steps), and the wall time of all of `quadsto-sitl paper`
including process start. Start-up, split, in fresh processes with a warm numba cache:
importing numpy (as the CLIs do, without OpenBLAS's threads), numba and our modules; numba's
CPU target (quadsto_sitl.jit_target, SciPy deferred: what importing scipy.linalg would have
added is timed after, in the same process); the first call's kernel load (first call minus the
warm loop of the same process); the warm loop. The same for `quadsto-vehicle` up to its ready
line (imports, numba's target, the process object with every kernel loaded, the Zenoh
session). Whole processes (`--help`, `simulate --scenario case2`, `quadsto-vehicle` start ->
ready line) run interleaved with a bare `python -c pass`, and with --compare DIR (repeatable)
also with the tree in DIR (e.g. an export of main before a change). Medians.

    python benchmarks/bench_engine.py [--repeats 5] [--start-up-only] [--compare DIR ...]
"""

from __future__ import annotations

import argparse
import json
import os
import resource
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
from quadsto_sitl import jit_target
jit_target.import_numpy()  # as the CLIs do: without OpenBLAS's threads
t1 = time.perf_counter()
import numba
t2 = time.perf_counter()
from quadsto_sitl.scenario import load_scenario, run_scenario
t3 = time.perf_counter()
jit_target.init()
t4 = time.perf_counter()
sc = load_scenario("case2", ["sim.duration_s=%s" % sys.argv[1]])
first = run_scenario(sc)  # the kernel's cache load + the loop
t5 = time.perf_counter()
walls = []
for _ in range(int(sys.argv[2])):
    r = run_scenario(sc)
    walls.append(r.loop_wall_s)
deferred = "scipy.linalg" not in sys.modules
t6 = time.perf_counter()
import scipy.linalg  # what numba's BLAS check imports when the target is not set up by init()
t7 = time.perf_counter()
print(json.dumps({"steps": r.steps, "walls": walls, "numpy_s": t1 - t0, "numba_s": t2 - t1,
                  "ours_s": t3 - t2, "target_s": t4 - t3, "first_call_s": t5 - t4,
                  "first_loop_s": first.loop_wall_s, "scipy_linalg_s": t7 - t6,
                  "deferred": deferred}))
"""

VEHICLE_CHILD = r"""
import time
t0 = time.perf_counter()
import io, json, sys
from quadsto_sitl import jit_target
jit_target.import_numpy()
import numba
ta = time.perf_counter()
from pymavlink.dialects.v20 import common
tb = time.perf_counter()
from vehicle.cli import build_parser, config_from_args
from quadsto_sitl.params import load_airframe
from vehicle.runner import VehicleProcess
t1 = time.perf_counter()
jit_target.init()
t2 = time.perf_counter()
cfg = config_from_args(build_parser().parse_args(sys.argv[1:]))
proc = VehicleProcess(cfg, load_airframe(cfg.airframe_path), out=io.StringIO())
t3 = time.perf_counter()
proc.start_channel()
t4 = time.perf_counter()
proc.close()
print(json.dumps({"import_s": t1 - t0, "numerics_s": ta - t0, "pymavlink_s": tb - ta,
                  "ours_s": t1 - tb, "target_s": t2 - t1, "process_s": t3 - t2,
                  "zenoh_s": t4 - t3}))
"""

VEHICLE_ARGS = ["--gcs-bind", "127.0.0.1:0", "--offboard-bind", "127.0.0.1:0", "--gcs-target",
                "127.0.0.1:9", "--offboard-target", "127.0.0.1:9"]


def _env(tree: str | None, **extra: str) -> dict:
    env = dict(os.environ, **extra)
    if tree is not None:  # that tree's packages, not the installed (editable) ones
        env["PYTHONPATH"] = os.path.abspath(tree)
    return env


def child(duration_s: float, repeats: int, nojit: bool) -> dict:
    env = _env(None, **({"NUMBA_DISABLE_JIT": "1"} if nojit else {}))
    out = subprocess.run([sys.executable, "-c", CHILD, str(duration_s), str(repeats)], env=env,
                         capture_output=True, text=True, check=True, timeout=1200)
    return json.loads(out.stdout.strip().splitlines()[-1])


def vehicle_split(zenoh: bool) -> dict:
    argv = VEHICLE_ARGS + (["--zenoh-endpoint", "tcp/127.0.0.1:0"] if zenoh else ["--no-zenoh"])
    out = subprocess.run([sys.executable, "-c", VEHICLE_CHILD, *argv], env=_env(None),
                         capture_output=True, text=True, check=True, timeout=300)
    return json.loads(out.stdout.strip().splitlines()[-1])


PROCESSES = (("python -c pass (baseline)", ["-c", "pass"]),
             ("quadsto-sitl --help", ["-m", "quadsto_sitl.cli", "--help"]),
             ("quadsto-vehicle --help", ["-m", "vehicle.cli", "--help"]),
             ("quadsto-gcs --help", ["-m", "gcs_tools.cli", "--help"]),
             ("quadsto-sitl simulate --scenario case2",
              ["-m", "quadsto_sitl.cli", "simulate", "--scenario", "case2"]),
             ("quadsto-sitl simulate --scenario case2 --json",
              ["-m", "quadsto_sitl.cli", "simulate", "--scenario", "case2", "--json"]))


def _wall(argv: list[str], tree: str | None) -> tuple[float, float]:
    """(wall s, CPU s) of one whole process; CPU (user + system) is what other jobs on the
    machine disturb least."""
    r0 = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    subprocess.run([sys.executable, *argv], capture_output=True, check=True, timeout=600,
                   env=_env(tree), cwd=tree)  # cwd too: -m puts it first on sys.path
    wall = time.perf_counter() - t0
    r1 = resource.getrusage(resource.RUSAGE_CHILDREN)
    return wall, (r1.ru_utime - r0.ru_utime) + (r1.ru_stime - r0.ru_stime)


def _cpu_s(pid: int) -> float:
    """User + system CPU seconds of a running process so far (Linux /proc; NaN elsewhere)."""
    try:
        with open(f"/proc/{pid}/stat") as fh:
            fields = fh.read().rsplit(")", 1)[1].split()
        return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")
    except (OSError, ValueError, IndexError):
        return float("nan")


def vehicle_ready_s(zenoh: bool, tree: str | None = None) -> tuple[float, float]:
    """(wall s, CPU s) from starting `quadsto-vehicle` (free ports) to its JSON ready line."""
    cmd = [sys.executable, "-m", "vehicle.cli", *VEHICLE_ARGS]
    cmd += ["--zenoh-endpoint", "tcp/127.0.0.1:0"] if zenoh else ["--no-zenoh"]
    t0 = time.perf_counter()
    p = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True,
                         env=_env(tree), cwd=tree)
    try:
        line = p.stdout.readline()
        dt = time.perf_counter() - t0
        cpu = _cpu_s(p.pid)
        if '"ready"' not in line:
            raise RuntimeError(f"no ready line: {line!r}")
        return dt, cpu
    finally:
        stop_process(p, 10.0)


def whole_processes(repeats: int, trees: dict[str, str | None]) -> dict:
    """{(tree label, process name): [(wall s, CPU s)]}: every process of every tree once per
    round."""
    for label, tree in trees.items():  # each tree's processes import that tree's packages
        where = subprocess.run([sys.executable, "-c", "import quadsto_sitl; print(quadsto_sitl.__file__)"],
                               capture_output=True, text=True, check=True, env=_env(tree),
                               cwd=tree).stdout.strip()
        if tree is not None and not where.startswith(os.path.abspath(tree)):
            raise RuntimeError(f"{label}: imports {where}, not that tree")
    walls: dict = {}
    for _ in range(repeats):
        for label, tree in trees.items():
            for name, argv in PROCESSES:
                walls.setdefault((label, name), []).append(_wall(argv, tree))
            for zenoh in (False, True):
                name = f"quadsto-vehicle start -> ready line ({'with' if zenoh else 'no'} Zenoh)"
                walls.setdefault((label, name), []).append(vehicle_ready_s(zenoh, tree))
    return walls


def _ms(v: float) -> str:
    return f"{v * 1e3:.0f} ms"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--compare", metavar="DIR", action="append", default=[],
                    help="also time the whole processes with this tree's packages, interleaved "
                         "(repeatable)")
    ap.add_argument("--start-up-only", action="store_true",
                    help="skip the loop speed and the paper wall time")
    args = ap.parse_args()

    if not args.start_up_only:
        jit = child(15.0, args.repeats, nojit=False)
        base = child(0.5, max(1, args.repeats // 2), nojit=True)
        jit_med = statistics.median(jit["walls"])
        base_med = statistics.median(base["walls"])
        jit_sps = jit["steps"] / jit_med
        base_sps = base["steps"] / base_med
        walls = [_wall(["-m", "quadsto_sitl.cli", "paper", "--json"], None)[0] for _ in range(3)]
        print(f"paper scenario (case 2, {jit['steps']} steps, observer on), median of "
              f"{len(jit['walls'])}:")
        print(f"  compiled loop         {jit_med * 1e3:8.1f} ms   {jit_sps:12,.0f} steps/s")
        print(f"  plain NumPy baseline  {base_med * 1e3:8.1f} ms   {base_sps:12,.0f} steps/s "
              f"({base['steps']} steps, same source, NUMBA_DISABLE_JIT=1)")
        print(f"  speed-up              {jit_sps / base_sps:8.0f} x")
        print(f"quadsto-sitl paper (4 runs, process start included), median of 3: "
              f"{statistics.median(walls):.2f} s  (runs: {', '.join(f'{w:.2f}' for w in walls)})")

    firsts = [child(15.0, 3, nojit=False) for _ in range(args.repeats)]
    med = lambda key, rows=firsts: statistics.median(f[key] for f in rows)  # noqa: E731
    warm = statistics.median(statistics.median(f["walls"]) for f in firsts)
    load = statistics.median(f["first_loop_s"] - statistics.median(f["walls"]) for f in firsts)
    print(f"simulate's start-up in-process, fresh process, warm cache, median of {len(firsts)}: "
          f"import numpy {_ms(med('numpy_s'))}, numba {_ms(med('numba_s'))}, our modules "
          f"{_ms(med('ours_s'))}; numba's CPU target {_ms(med('target_s'))} (scipy.linalg "
          f"{'deferred' if all(f['deferred'] for f in firsts) else 'IMPORTED'}: it would add "
          f"{_ms(med('scipy_linalg_s'))}); first call {_ms(med('first_call_s'))} = kernel load "
          f"{_ms(load)} + the loop {_ms(warm)} (warm, same processes)")
    for zenoh in (False, True):
        rows = [vehicle_split(zenoh) for _ in range(args.repeats)]
        print(f"quadsto-vehicle up to ready ({'with' if zenoh else 'no'} Zenoh), in-process, "
              f"median of {len(rows)}: imports {_ms(med('import_s', rows))} (numpy + numba "
              f"{_ms(med('numerics_s', rows))}, pymavlink {_ms(med('pymavlink_s', rows))}, ours "
              f"{_ms(med('ours_s', rows))}), numba's CPU target "
              f"{_ms(med('target_s', rows))}, the process with every kernel loaded "
              f"{_ms(med('process_s', rows))}, Zenoh session {_ms(med('zenoh_s', rows))}")

    trees = {"this tree": None}
    for tree in args.compare:
        trees[f"--compare {tree}"] = tree
    walls = whole_processes(args.repeats, trees)
    print(f"whole processes, interleaved, median of {args.repeats} (load average "
          f"{os.getloadavg()[0]:.2f}):")
    names = [n for n, _ in PROCESSES] + [k[1] for k in walls if "ready" in k[1]][:2]
    for label in trees:
        base, base_cpu = (statistics.median(v) for v in zip(*walls[(label, PROCESSES[0][0])]))
        print(f"  {label}:{'wall, median':>59s}   {'CPU (user + sys), median':>28s}")
        for name in names:
            w, c = zip(*walls[(label, name)])
            wm, cm = statistics.median(w), statistics.median(c)
            print(f"    {name:52s} {wm:6.2f} s ({wm / base:4.1f}x; {min(w):.2f}-{max(w):.2f})  "
                  f"{cm:6.2f} s ({cm / base_cpu:4.1f}x python -c pass)")

if __name__ == "__main__":
    main()

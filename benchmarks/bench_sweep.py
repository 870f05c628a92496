"""Sweep throughput: runs/s and steps/s of `quadsto-sitl sweep` on 1 local worker, all local
cores and a 2-worker Dask cluster on loopback, against the single-run `simulate` loop
(scenario.run_scenario, logs included) in this same process.

    python benchmarks/bench_sweep.py [--runs 1000] [--repeats 3] [--no-dask]

Every run is a full case-3 flight (BSMC + STO, 150,000 steps) with the plant's mass and
inertias drawn +-50 % around the model. Figures are medians over the repeats; `sweep` times
are the whole command (spec validation, pool or cluster start, runs, table, report) and, in
brackets, the executor alone (first task submitted to last chunk written); CPU ms/run counts
every process involved, so it shows the executors' overhead even on a loaded machine.
Nothing is asserted.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

SPEC = """
[sweep]
name = "bench"
base = "case3"
runs = {runs}
seed = 1
[vary."plant.mass_kg"]
dist = "uniform"
low = -0.5
high = 0.5
relative = true
[vary."plant.ixx_kgm2"]
dist = "uniform"
low = -0.5
high = 0.5
relative = true
[vary."plant.iyy_kgm2"]
dist = "uniform"
low = -0.5
high = 0.5
relative = true
"""


def _cpu_children() -> float:
    ru = resource.getrusage(resource.RUSAGE_CHILDREN)
    return ru.ru_utime + ru.ru_stime


def _cpu_of(pids) -> float:
    """User + system CPU seconds of running processes (from /proc), e.g. the Dask workers."""
    tick = os.sysconf("SC_CLK_TCK")
    total = 0.0
    for pid in pids:
        with open(f"/proc/{pid}/stat") as fh:
            f = fh.read().rsplit(")", 1)[1].split()
        total += (int(f[11]) + int(f[12])) / tick
    return total


def _sweep(spec: Path, out: Path, extra: list[str], pids=()) -> tuple[float, float, int, float]:
    """(whole command s, executor s, steps, CPU s of the command, its pool and the cluster)."""
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    c0 = _cpu_children() + _cpu_of(pids)
    t0 = time.perf_counter()
    p = subprocess.run([sys.executable, "-m", "quadsto_sitl.cli", "sweep", str(spec), "--out",
                        str(out), "--json", *extra], capture_output=True, text=True, env=env,
                       timeout=3600)
    total = time.perf_counter() - t0
    if p.returncode != 0:
        raise SystemExit(f"sweep failed: {p.stderr.strip()}")
    s = json.loads(p.stdout)
    return total, s["wall_s"], s["steps"], _cpu_children() + _cpu_of(pids) - c0


def _baseline(n: int) -> tuple[float, int]:
    """Seconds and steps for n single runs through the simulate loop, in this process."""
    from quadsto_sitl.scenario import load_scenario, run_scenario

    run_scenario(load_scenario("case3", ["sim.duration_s=0.01"]))  # load the compiled code
    c0 = time.process_time()
    t0 = time.perf_counter()
    steps = 0
    for i in range(n):
        sc = load_scenario("case3", [f"plant.mass_kg={1.4 * (0.5 + i / max(n - 1, 1))!r}"])
        steps += run_scenario(sc).steps
    return time.perf_counter() - t0, steps, time.process_time() - c0


class Cluster:
    """A Dask scheduler and two single-threaded workers on 127.0.0.1, stopped by PID."""

    def __init__(self, folder: Path) -> None:
        env = dict(os.environ, PYTHONPATH=str(ROOT))
        sf = folder / "scheduler.json"
        quiet = dict(stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=env)
        self.procs = [subprocess.Popen([sys.executable, "-m", "distributed.cli.dask_scheduler",
                                        "--host", "127.0.0.1", "--port", "0", "--no-dashboard",
                                        "--scheduler-file", str(sf)], **quiet)]
        deadline = time.monotonic() + 60
        while not sf.exists() and time.monotonic() < deadline:
            time.sleep(0.1)
        self.address = json.loads(sf.read_text())["address"]
        self.procs += [subprocess.Popen([sys.executable, "-m", "distributed.cli.dask_worker",
                                         self.address, "--nworkers", "1", "--nthreads", "1",
                                         "--no-nanny", "--no-dashboard", "--host", "127.0.0.1"],
                                        **quiet) for _ in range(2)]
        from distributed import Client
        with Client(self.address, timeout="30s") as c:
            c.wait_for_workers(2, timeout=60)

    def close(self) -> None:
        from quadsto_sitl.procs import stop_process
        for p in reversed(self.procs):
            stop_process(p)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--runs", type=int, default=200)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--baseline-runs", type=int, default=20)
    ap.add_argument("--no-dask", action="store_true")
    args = ap.parse_args()
    cores = os.cpu_count() or 1
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        spec = tmp / "bench.toml"
        spec.write_text(SPEC.format(runs=args.runs))
        configs = [("local, 1 worker", ["--workers", "1"]),
                   (f"local, all {cores} cores", ["--workers", str(cores)])]
        cluster = None
        if not args.no_dask:
            cluster = Cluster(tmp)
            configs.append(("Dask, 2 workers (loopback)", ["--dask", cluster.address]))
        pids = {name: ([p.pid for p in cluster.procs] if name.startswith("Dask") else [])
                for name, _ in configs}
        try:
            results = {}
            base = []
            for rep in range(args.repeats):
                s, st, cpu = _baseline(args.baseline_runs)
                base.append((args.baseline_runs / s, st / s, cpu / args.baseline_runs))
                for k, (name, extra) in enumerate(configs):
                    total, execu, steps, cpu = _sweep(spec, tmp / f"out-{rep}-{k}", extra, pids[name])
                    results.setdefault(name, []).append((args.runs / total, args.runs / execu,
                                                         steps / total, total, cpu / args.runs))
        finally:
            if cluster:
                cluster.close()
    b_runs = statistics.median(b[0] for b in base)
    b_steps = statistics.median(b[1] for b in base)
    b_cpu = statistics.median(b[2] for b in base)
    print(f"{args.runs} case-3 runs (150,000 steps each), median of {args.repeats}; machine: "
          f"{cores} cores, load {os.getloadavg()[0]:.1f}")
    print(f"{'executor':30s} {'wall s':>8s} {'runs/s':>16s} {'M steps/s':>10s} {'vs simulate loop':>17s}"
          f" {'CPU ms/run':>11s}")
    print(f"{'simulate loop (1 process)':30s} {args.runs / b_runs:8.1f} {b_runs:16.1f} "
          f"{b_steps / 1e6:10.2f} {1.0:16.2f}x {'':14s} {1e3 * b_cpu:11.1f}")
    one = None
    for name, rs in results.items():
        runs_s = statistics.median(r[0] for r in rs)
        exec_s = statistics.median(r[1] for r in rs)
        steps_s = statistics.median(r[2] for r in rs)
        wall = statistics.median(r[3] for r in rs)
        cpu = statistics.median(r[4] for r in rs)
        one = one or runs_s
        print(f"{name:30s} {wall:8.1f} {runs_s:7.1f} ({exec_s:6.1f}) {steps_s / 1e6:10.2f} "
              f"{runs_s / b_runs:16.2f}x   {runs_s / one:.2f}x one worker {1e3 * cpu:8.1f}")
    print("CPU ms/run: all CPU of the command, its pool or the Dask scheduler and workers, per run "
          "(the executors' overhead whatever the machine's load)")


if __name__ == "__main__":
    main()

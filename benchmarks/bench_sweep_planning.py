"""Sweep planning is O(chunk), whatever `runs` is: the time from `quadsto-sitl sweep` to its
first chunk on disk, and the sweep process's resident memory then, for sweeps of 10^3 to
just under the 10^7 max_runs guard (short 0.2 s flights, chunk_runs = 2, one worker). The
sweep is stopped with SIGINT after its first chunk (the ^C path). Nothing is asserted.

    python benchmarks/bench_sweep_planning.py [--sizes 1000,100000,9999998]
"""

from __future__ import annotations

import argparse
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))

from sweep_support import SMALL_SPEC, env  # noqa: E402


def _rss_mb(pid: int) -> float:
    with open(f"/proc/{pid}/status") as fh:
        for line in fh:
            if line.startswith("VmHWM:"):
                return int(line.split()[1]) / 1024
    return float("nan")


def measure(runs: int, folder: Path) -> tuple[float, float, int]:
    spec = folder / f"s{runs}.toml"
    spec.write_text(SMALL_SPEC.format(runs=runs, chunk=2, duration=0.2))
    out = folder / f"o{runs}"
    t0 = time.perf_counter()
    proc = subprocess.Popen([sys.executable, "-m", "quadsto_sitl.cli", "sweep", str(spec),
                             "--out", str(out), "--workers", "1"], env=env(), cwd=ROOT,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                            start_new_session=True)
    try:
        chunks = out / "chunks"
        while proc.poll() is None and not (chunks.exists() and any(chunks.glob("[0-9]*.parquet"))):
            time.sleep(0.01)
        first = time.perf_counter() - t0
        rss = _rss_mb(proc.pid)
        os.killpg(proc.pid, signal.SIGINT)
        code = proc.wait(60)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
    return first, rss, code


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--sizes", default="1000,100000,9999998")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as d:
        print(f"{'runs':>10}  {'first chunk [s]':>15}  {'sweep peak RSS [MB]':>19}  exit")
        for n in (int(x) for x in args.sizes.split(",")):
            first, rss, code = measure(n, Path(d))
            print(f"{n:>10}  {first:>15.2f}  {rss:>19.0f}  {code}")


if __name__ == "__main__":
    main()

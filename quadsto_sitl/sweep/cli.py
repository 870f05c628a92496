"""`quadsto-sitl sweep SPEC.toml [--out DIR] [--workers N] [--dask tcp://HOST:PORT] [--resume] [--json]`.

Bad input (the spec, the folder, the options) is a ConfigError: one line, exit 2, and nothing
is written. The sweep streams: chunks are planned as the workers free up (a few in flight), so
the first progress comes after O(1) chunks whatever `runs` is, and memory stays O(chunk); more
than max_runs runs (default 10^7) is refused up front. An unreachable or lost Dask scheduler exits 3. Heavy imports stay inside the
command so `quadsto-sitl --help` stays quick.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path


def add_sweep_parser(sub) -> None:
    p = sub.add_parser("sweep", help="Monte-Carlo / grid robustness sweep over scenario keys")
    p.add_argument("spec", metavar="SPEC.toml", help="the sweep specification")
    p.add_argument("--out", metavar="DIR", help="output folder (default: sweeps/<name>)")
    p.add_argument("--workers", type=int, metavar="N", help="local worker processes (default: all cores)")
    p.add_argument("--dask", metavar="tcp://HOST:PORT", help="run the chunks on this Dask scheduler")
    p.add_argument("--dask-timeout-s", type=float, default=10.0, metavar="S",
                   help="how long to try to reach the scheduler (default 10)")
    p.add_argument("--resume", action="store_true", help="continue the same sweep in DIR")
    p.add_argument("--json", action="store_true", help="print summary.json on stdout")
    p.add_argument("--max-runs", type=int, metavar="N",
                   help="refuse a sweep of more runs than this (default: the spec's max_runs, "
                        "else 10000000)")
    p.set_defaults(func=cmd_sweep)


def _progress(total: int, done: int, quiet: bool):
    from rich.console import Console
    from rich.progress import (BarColumn, MofNCompleteColumn, Progress, ProgressColumn,
                               TextColumn, TimeElapsedColumn, TimeRemainingColumn)
    from rich.text import Text

    class RunsPerSecond(ProgressColumn):
        def render(self, task):
            return Text(f"{task.speed:.1f} runs/s" if task.speed else "- runs/s")

    prog = Progress(TextColumn("sweep"), BarColumn(), MofNCompleteColumn(), RunsPerSecond(),
                    TextColumn("ETA"), TimeRemainingColumn(), TimeElapsedColumn(),
                    console=Console(stderr=True), disable=quiet)
    task = prog.add_task("runs", total=total, completed=done)
    return prog, task


def cmd_sweep(args) -> int:
    from ..jsonout import dumps
    from ..params import ConfigError
    from . import batch, executors, report, sampling, store
    from .spec import load_spec

    if args.max_runs is not None and args.max_runs < 1:
        raise ConfigError(f"--max-runs must be >= 1, got {args.max_runs}")
    spec = load_spec(args.spec, max_runs=args.max_runs)
    planner = sampling.validate(spec)  # O(spec size): the first runs, grid values, extremes
    if args.dask and args.workers is not None:
        raise ConfigError("--workers is for the local pool; a Dask cluster has its own workers")
    if args.dask:
        executors.check_address(args.dask)
    workers = executors.local_workers(args.workers)
    out = Path(args.out) if args.out else Path("sweeps") / spec.name
    inputs = [args.spec] + ([spec.base] if spec.base.endswith(".toml") else [])
    spec_hash = spec.spec_hash()
    client = None
    try:
        client = executors.connect(args.dask, args.dask_timeout_s) if args.dask else None
        n_workers = executors.dask_workers(client) if client else workers
        chunk = spec.chunk_runs or batch.auto_chunk(spec.runs, n_workers)
        st = store.open_store(out, spec_hash, spec.to_dict(), chunk, args.resume, inputs)
        n_chunks = batch.n_chunks(spec.runs, st.chunk_runs)
        # Resumed chunks are counted from the listing and checked one by one as the sweep
        # reaches them (a file that is not its chunk's is taken off the count and run again).
        last = batch.chunk_range(spec, st.chunk_runs, n_chunks - 1)
        counted = min(st.n_present(), n_chunks) * st.chunk_runs
        if st.chunk_path(n_chunks - 1).exists():
            counted -= st.chunk_runs - len(last)
        prog, bar = _progress(spec.runs, max(0, min(spec.runs, counted)),
                              quiet=not sys.stderr.isatty())

        def pending():
            for c in range(n_chunks):
                runs = batch.chunk_range(spec, st.chunk_runs, c)
                if st.is_done(c, runs):
                    continue
                if st.chunk_path(c).exists():
                    prog.update(bar, advance=-len(runs))
                yield batch.make_task(spec, planner, st.chunk_runs, c)

        t0 = time.perf_counter()
        ran = ran_steps = 0
        with prog:
            results = (executors.run_dask(pending(), client) if client
                       else executors.run_local(pending(), workers))
            try:
                for res in results:
                    st.write_chunk(res)
                    ran += len(res["columns"]["run"])
                    ran_steps += sum(res["columns"]["steps"])
                    prog.advance(bar, len(res["columns"]["run"]))
            except ConfigError as exc:  # a run no up-front check reached (a worker built it)
                raise ConfigError(f"{exc} (the sweep stopped; its finished chunks are kept in "
                                  f"{out})") from None
            finally:
                results.close()  # ^C or an error here: the workers stop now
        wall = time.perf_counter() - t0
    except executors.ClusterError as exc:
        print(f"quadsto-sitl sweep: error: {exc}", file=sys.stderr)
        return executors.EXIT_CLUSTER
    finally:
        if client is not None:
            client.close(timeout=5)
    runs_path = st.finish(n_chunks)
    table = report.read_table(spec, runs_path)
    executor = f"dask {args.dask} ({n_workers} workers)" if args.dask else f"local pool ({workers} processes)"
    summary = report.summarize(spec, spec_hash, table, planner, wall, executor, ran, ran_steps)
    report.write(out, spec, summary, table)
    summary["out"] = str(out)
    if args.json:
        print(dumps(summary, default=str))
    else:
        _print(summary)
    return 0


def _print(s: dict) -> None:
    from rich.console import Console

    con = Console()
    rate = f"{s['runs_per_s']:.1f} runs/s" if s["runs_per_s"] else "nothing left to run"
    con.print(f"[bold]{s['name']}[/]: {s['successes']}/{s['runs']} runs succeed "
              f"({100 * s['success_rate']:.1f} %), {s['diverged']} diverged; {rate}")
    points = s["by_grid_point"]
    for g in points[:12]:
        con.print(f"  {g['point']}: {100 * g['success_rate']:.1f} % of {g['runs']}")
    if len(points) > 12:
        con.print(f"  ... {len(points) - 12} more grid points in report.md")
    con.print(f"table {s['out']}/runs.parquet, report {s['out']}/report.md")

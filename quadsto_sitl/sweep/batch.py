"""One chunk of runs -> result columns: what a local worker process or a Dask worker executes.

A task is plain data (the base scenario's name or path, the engine, the metric settings, the
criteria and, per run, its index, seed and `--set` overrides), so it pickles small and any
worker that has the package can run it. Each run's scenario is built by `load_scenario`, exactly
as `quadsto-sitl simulate --scenario BASE --set ...` builds it, and run by the engine's compiled
kernel with no per-step logs; its metrics are accumulated inside the kernel.
"""

from __future__ import annotations

import math

import numpy as np

from ..jit_target import init as init_jit_target
from ..errors import ConfigError
from ..scenario import Scenario, load_scenario
from .spec import STATES

def _paper_metrics(sc: Scenario, settle_s: float, diverge: float):
    from . import paper_kernel as pk
    return pk.run_metrics(sc, settle_s, diverge)


def _cascade_metrics(sc: Scenario, settle_s: float, diverge: float):
    from . import cascade_kernel as ck
    return ck.run_metrics(sc, settle_s, diverge)


ENGINE_KERNELS = {"paper": _paper_metrics, "cascade": _cascade_metrics}


def metrics_row(m: np.ndarray) -> dict:
    """The table's metric columns from a kernel's metrics vector (layout loop_metrics.M)."""
    from ..loop_metrics import M
    n = max(m[M.steps], 1.0)
    ns = m[M.settled_steps]
    row = {}
    for i, s in enumerate(STATES):
        row[f"ise_{s}"] = float(m[M.ise + i])
        row[f"iae_{s}"] = float(m[M.iae + i])
        row[f"rms_{s}"] = float(math.sqrt(m[M.sse + i] / n))
        row[f"rms_settled_{s}"] = float(math.sqrt(m[M.sse_settled + i] / ns)) if ns > 0 else math.nan
        row[f"max_abs_err_{s}"] = float(m[M.max_abs + i])
    row["rms_settled_max"] = max(row[f"rms_settled_{s}"] for s in STATES)
    row["position_rms_settled_m"] = float(math.sqrt(m[M.pos_sse_settled] / ns)) if ns > 0 else math.nan
    row["saturation_frac"] = float(m[M.sat_steps] / max(m[M.ctrl_steps], 1.0))
    row["diverged"] = bool(m[M.diverged] > 0.5)
    row["steps"] = int(m[M.steps])
    row["compensation_off_events"] = int(m[M.comp_off])
    return row


def success(row: dict, criteria) -> bool:
    """Not diverged, and every criterion (metric, max, min) holds."""
    if row["diverged"]:
        return False
    for metric, hi, lo in criteria:
        v = float(row[metric])
        if not math.isfinite(v) or (hi is not None and v > hi) or (lo is not None and v < lo):
            return False
    return True


def run_one(base: str, overrides, engine: str, settle_s: float, diverge: float,
            run: int | None = None, values=()) -> tuple[dict, float]:
    """(metric columns, loop wall time) of one run. A scenario that cannot be built (a draw
    that no up-front check reached) is a ConfigError naming the run and its values."""
    try:
        sc = load_scenario(base, list(overrides))
    except ConfigError as exc:
        if run is None:
            raise
        vals = ", ".join(f"{k}={x!r}" for k, x in values)
        raise ConfigError(f"run {run} ({vals}): {exc}") from None
    m, wall = ENGINE_KERNELS[engine](sc, settle_s, diverge)
    return metrics_row(m), wall


_warm: set[str] = set()


def _warm_up(task: dict) -> None:
    """Load the compiled kernel once per process (a few steps), so no run's wall time has it."""
    if task["engine"] in _warm or not task["runs"]:
        return
    init_jit_target()  # a pool or Dask worker: numba's target without SciPy up front
    run_one(task["base"], list(task["runs"][0][4]) + ["sim.duration_s=0.01"], task["engine"],
            task["settle_s"], task["diverge_abs_error"])
    _warm.add(task["engine"])


def run_chunk(task: dict) -> dict:
    """Run every run of the task; return {column: list} with one entry per run, in task order."""
    _warm_up(task)
    cols: dict[str, list] = {"run": [], "sample": [], "seed": []}
    keys = task["vary_keys"]
    for k in keys:
        cols[k] = []
    for run, sample, seed, values, overrides in task["runs"]:
        row, wall = run_one(task["base"], overrides, task["engine"], task["settle_s"],
                            task["diverge_abs_error"], run, list(zip(keys, values)))
        row["success"] = success(row, task["criteria"])
        row["wall_s"] = wall
        cols["run"].append(run)
        cols["sample"].append(sample)
        cols["seed"].append(seed)
        for k, v in zip(keys, values):
            cols[k].append(v)
        for k, v in row.items():
            cols.setdefault(k, []).append(v)
    return {"chunk": task["chunk"], "columns": cols}


def n_chunks(runs: int, chunk_runs: int) -> int:
    return -(-runs // chunk_runs)


def chunk_range(spec, chunk_runs: int, chunk: int) -> range:
    """The run indices of chunk `chunk`: consecutive, chunk_runs of them (the last may be short)."""
    lo = chunk * chunk_runs
    return range(lo, min(lo + chunk_runs, spec.runs))


def make_task(spec, planner, chunk_runs: int, chunk: int) -> dict:
    """The task of one chunk, planned now (O(chunk_runs)): the sweep cuts its tasks lazily, so
    no run list is ever held whole."""
    runs = chunk_range(spec, chunk_runs, chunk)
    return {"chunk": chunk, "base": spec.base, "engine": spec.engine,
            "settle_s": spec.settle_s, "diverge_abs_error": spec.diverge_abs_error,
            "criteria": [(c.metric, c.max, c.min) for c in spec.criteria],
            "vary_keys": [v.key for v in spec.vary],
            "runs": [(p.run, p.sample, p.seed, [v for _, v in p.values], list(p.overrides))
                     for p in planner.runs(runs.start, runs.stop)]}


def auto_chunk(runs: int, workers: int) -> int:
    """About 8 tasks per worker (balance and little resubmission when one dies), 1..50 runs."""
    return max(1, min(50, math.ceil(runs / max(1, 8 * workers))))

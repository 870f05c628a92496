"""summary.json, report.md and the figures of a finished sweep, from its table alone.

Figures: metric distributions per state (settled RMS), success rate against each varied
parameter, a heatmap over the first two grid dimensions, and the worst runs with the exact
`quadsto-sitl simulate` command that replays each.
"""

from __future__ import annotations

import itertools
import math
import shlex
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from ..jsonout import dumps  # noqa: E402
from ..safe_output import atomic_path, write_text  # noqa: E402
from .spec import STATES  # noqa: E402

N_WORST = 10
MAX_TICKS = 60              # beyond this a figure's axis gets no per-value labels
MAX_ANNOTATED_CELLS = 400   # heatmap cells that get their rate written in them
MAX_PANELS = 12             # heatmap panels (values of the other grid dimensions)
SUMMARY_METRICS = ("position_rms_settled_m", "rms_settled_max", "saturation_frac") + tuple(
    f"rms_settled_{s}" for s in STATES)


def replay_command(spec, overrides) -> str:
    """The one command that runs this run alone and prints the same metrics."""
    parts = ["quadsto-sitl", "simulate", "--scenario", spec.base]
    for o in overrides:
        parts += ["--set", o]
    parts += ["--engine", spec.engine, "--settle-s", repr(spec.settle_s),
              "--sweep-metrics", repr(spec.diverge_abs_error), "--json"]
    return shlex.join(parts)


def _col(table, name) -> np.ndarray:
    return table.column(name).to_numpy()


def _grid_index(spec, table) -> np.ndarray:
    """Each row's grid point, 0..G-1, from its run index (run i is grid point i mod G)."""
    return _col(table, "run") % spec.grid_size


def _dim_index(spec, table, v) -> np.ndarray:
    """Each row's value index along grid dimension v (the last dimension varies fastest)."""
    dims = spec.grid_dims
    stride = 1
    for w in dims[dims.index(v) + 1:]:
        stride *= len(w.grid)
    return (_grid_index(spec, table) // stride) % len(v.grid)


def _group_medians(g: np.ndarray, x: np.ndarray, n_groups: int) -> np.ndarray:
    """np.nanmedian of x per group g (NaN where a group has no finite value), in O(N log N)."""
    keep = np.isfinite(x)
    g, x = g[keep], x[keep]
    order = np.lexsort((x, g))
    g, x = g[order], x[order]
    k = np.arange(n_groups)
    lo_, hi_ = np.searchsorted(g, k, "left"), np.searchsorted(g, k, "right")
    n = hi_ - lo_
    out = np.full(n_groups, math.nan)
    has = n > 0
    a = x[np.minimum(lo_ + (n - 1) // 2, len(x) - 1)[has]]
    b = x[np.minimum(lo_ + n // 2, len(x) - 1)[has]]
    out[has] = np.where(n[has] % 2 == 1, a, (a + b) / 2.0)
    return out


def _quantiles(x: np.ndarray) -> dict:
    x = x[np.isfinite(x)]
    if not x.size:
        return {"n": 0}
    p = np.percentile(x, [5, 50, 95])
    return {"n": int(x.size), "p5": float(p[0]), "p50": float(p[1]), "p95": float(p[2]),
            "max": float(x.max())}


def _grid_groups(spec, table) -> list[dict]:
    """Success rate and median settled position RMS per grid point."""
    dims = [v.key for v in spec.grid_dims]
    if not dims:
        return []
    ok = _col(table, "success").astype(bool)
    pos = _col(table, "position_rms_settled_m").astype(float)
    g = _grid_index(spec, table)
    size = spec.grid_size
    counts = np.bincount(g, minlength=size)
    wins = np.bincount(g, weights=ok, minlength=size)
    med = _group_medians(g, pos, size)
    points, first = np.unique(g, return_index=True)
    cols = [table.column(d) for d in dims]
    return [{"point": {d: c[int(i)].as_py() for d, c in zip(dims, cols)}, "runs": int(counts[k]),
             "success_rate": float(wins[k] / counts[k]),
             "position_rms_settled_m_p50": float(med[k])} for k, i in zip(points, first)]


def _worst(spec, table, planner) -> list[dict]:
    ok = _col(table, "success").astype(bool)
    pos = np.nan_to_num(_col(table, "position_rms_settled_m").astype(float), nan=np.inf)
    order = np.lexsort((-pos, ok))[:N_WORST]
    runs = _col(table, "run")
    out = []
    for i in order:
        p = planner.run(int(runs[i]))  # planned again: the sweep keeps no run list
        out.append({"run": p.run, "success": bool(ok[i]), "values": dict(p.values),
                    "position_rms_settled_m": float(pos[i]),
                    "diverged": bool(table.column("diverged")[int(i)].as_py()),
                    "replay": replay_command(spec, p.overrides)})
    return out


def read_table(spec, path: Path):
    """The columns the report uses, from runs.parquet (not the whole table)."""
    import pyarrow.parquet as pq
    cols = ["run", "success", "diverged", "steps", *SUMMARY_METRICS, *(v.key for v in spec.vary)]
    return pq.read_table(path, columns=list(dict.fromkeys(cols)))


def summarize(spec, spec_hash: str, table, planner, wall_s: float, executor: str,
              ran: int, ran_steps: int) -> dict:
    """Everything summary.json holds; speeds count only the runs (and steps) executed this time."""
    ok = _col(table, "success").astype(bool)
    fast = wall_s > 0 and ran > 0
    return {"name": spec.name, "spec_hash": spec_hash, "base": spec.base, "engine": spec.engine,
            "runs": table.num_rows, "successes": int(ok.sum()),
            "success_rate": float(ok.mean()) if ok.size else math.nan,
            "diverged": int(_col(table, "diverged").astype(bool).sum()),
            "criteria": ["not diverged"] + [c.text() for c in spec.criteria],
            "varied": [v.key for v in spec.vary], "executor": executor,
            "wall_s": wall_s, "runs_run_now": ran, "runs_per_s": ran / wall_s if fast else None,
            "steps": int(_col(table, "steps").sum()), "steps_per_s": ran_steps / wall_s if fast else None,
            "metrics": {m: _quantiles(_col(table, m).astype(float)) for m in SUMMARY_METRICS},
            "by_grid_point": _grid_groups(spec, table), "worst": _worst(spec, table, planner)}


def _fig_distributions(path: Path, table) -> Path:
    fig, axes = plt.subplots(2, 3, figsize=(11, 6))
    for ax, s in zip(axes.ravel(), STATES):
        x = _col(table, f"rms_settled_{s}").astype(float)
        x = x[np.isfinite(x) & (x > 0)]
        if x.size:
            ax.hist(x, bins=np.geomspace(x.min(), x.max() * 1.0001, 30) if x.max() > x.min() else 10)
            ax.set_xscale("log")
        ax.set_title(f"settled RMS, {s}")
    fig.suptitle("Distribution of the settled tracking error per state")
    return _save(fig, path)


def _fig_success_vs(path: Path, spec, table) -> Path:
    ok = _col(table, "success").astype(float)
    ncol = min(3, len(spec.vary))
    nrow = math.ceil(len(spec.vary) / ncol)
    fig, axes = plt.subplots(nrow, ncol, figsize=(4.5 * ncol, 3.5 * nrow), squeeze=False)
    for ax in axes.ravel()[len(spec.vary):]:
        ax.axis("off")
    for ax, v in zip(axes.ravel(), spec.vary):
        if v.is_grid:
            j = _dim_index(spec, table, v)
            n = np.bincount(j, minlength=len(v.grid))
            seen = n > 0
            rates = np.bincount(j, weights=ok, minlength=len(v.grid))[seen] / n[seen]
            labels = [str(g) for g, s in zip(v.grid, seen) if s]
            ax.bar(range(len(labels)), rates)
            if len(labels) <= MAX_TICKS:
                ax.set_xticks(range(len(labels)), labels, rotation=30)
        else:
            xa = _col(table, v.key).astype(float)
            edges = np.unique(np.quantile(xa, np.linspace(0, 1, 11)))
            idx = np.clip(np.searchsorted(edges, xa, side="right") - 1, 0, len(edges) - 2)
            mids = [0.5 * (edges[j] + edges[j + 1]) for j in range(len(edges) - 1)]
            rates = [ok[idx == j].mean() if (idx == j).any() else np.nan for j in range(len(mids))]
            ax.plot(mids, rates, "o-")
            if v.dist == "log-uniform":
                ax.set_xscale("log")
        ax.set_ylim(-0.05, 1.05)
        ax.set_title(v.key)
        ax.set_ylabel("success rate")
    fig.suptitle("Success rate against each varied parameter")
    return _save(fig, path)


def _label(g) -> str:
    return f"{g:g}" if isinstance(g, float) else str(g)


def _fig_heatmap(path: Path, spec, table) -> Path | None:
    """Success rate over the two largest grid dimensions, one panel per value of the others."""
    dims = sorted(spec.grid_dims, key=lambda v: -len(v.grid))
    if len(dims) < 2:
        return None
    a, b, rest = dims[0], dims[1], dims[2:]
    ok = _col(table, "success").astype(float)
    ia, ib = _dim_index(spec, table, a), _dim_index(spec, table, b)
    combo_of = np.zeros(table.num_rows, dtype=np.int64)
    for v in rest:  # the panel of each row: its values of the other dimensions, in grid order
        combo_of = combo_of * len(v.grid) + _dim_index(spec, table, v)
    combos = list(itertools.product(*(v.grid for v in rest)))
    if len(combos) > MAX_PANELS:
        return None
    ncol = min(len(combos), 3)
    nrow = math.ceil(len(combos) / ncol)
    fig, axes = plt.subplots(nrow, ncol, figsize=(5 * ncol, 4.4 * nrow), squeeze=False,
                             layout="constrained")
    for ax in axes.ravel()[len(combos):]:
        ax.axis("off")
    cells = len(a.grid) * len(b.grid)
    for k, (ax, combo) in enumerate(zip(axes.ravel(), combos)):
        sel = combo_of == k
        cell = ia[sel] * len(b.grid) + ib[sel]
        n = np.bincount(cell, minlength=cells)
        wins = np.bincount(cell, weights=ok[sel], minlength=cells)
        grid = np.full(cells, np.nan)
        grid[n > 0] = wins[n > 0] / n[n > 0]
        grid = grid.reshape(len(a.grid), len(b.grid))
        im = ax.imshow(grid, origin="lower", vmin=0, vmax=1, cmap="RdYlGn", aspect="auto")
        if len(b.grid) <= MAX_TICKS and len(a.grid) <= MAX_TICKS:
            ax.set_xticks(range(len(b.grid)), [_label(g) for g in b.grid])
            ax.set_yticks(range(len(a.grid)), [_label(g) for g in a.grid])
        ax.set_xlabel(b.key)
        ax.set_ylabel(a.key)
        if cells <= MAX_ANNOTATED_CELLS:
            for i in range(grid.shape[0]):
                for j in range(grid.shape[1]):
                    if np.isfinite(grid[i, j]):
                        ax.text(j, i, f"{grid[i, j]:.2f}", ha="center", va="center", fontsize=7)
        ax.set_title(", ".join(f"{v.key.split('.')[-1]}={_label(c)}" for v, c in zip(rest, combo))
                     or "success rate")
    fig.colorbar(im, ax=axes.ravel().tolist(), label="success rate")
    fig.suptitle("Success rate over the grid")
    return _save(fig, path, tight=False)


def _save(fig, path: Path, tight: bool = True) -> Path:
    if tight:
        fig.tight_layout()
    try:
        with atomic_path(path, force=True) as tmp:  # the sweep's own folder: replaced whole
            fig.savefig(tmp, dpi=100)
    finally:
        plt.close(fig)
    return path


def write(out: Path, spec, summary: dict, table) -> list[Path]:
    """summary.json, report.md and the PNG figures; returns the figure paths."""
    write_text(out / "summary.json", dumps(summary, indent=2, default=str), force=True)
    figs = [_fig_distributions(out / "distributions.png", table)]
    if spec.vary:
        figs.append(_fig_success_vs(out / "success_vs_parameters.png", spec, table))
    hm = _fig_heatmap(out / "heatmap.png", spec, table)
    if hm:
        figs.append(hm)
    write_text(out / "report.md", markdown(spec, summary, figs), force=True)
    return figs


def markdown(spec, s: dict, figs) -> str:
    lines = [f"# Sweep {s['name']}", "", spec.description, "",
             f"Base `{s['base']}`, engine `{s['engine']}`, {s['runs']} runs "
             f"(spec hash `{s['spec_hash'][:12]}`), executor {s['executor']}: "
             + (f"{s['runs_run_now']} run now in {s['wall_s']:.1f} s, {s['runs_per_s']:.1f} runs/s."
                if s.get("runs_per_s") else "nothing left to run (every chunk was done)."), "",
             f"**Success: {s['successes']} of {s['runs']} ({100 * s['success_rate']:.1f} %)**; "
             f"diverged: {s['diverged']}. A run succeeds when: {'; '.join(s['criteria'])}.", "",
             "| metric | p5 | median | p95 | max |", "|---|---|---|---|---|"]
    for m, q in s["metrics"].items():
        if q.get("n"):
            lines.append(f"| {m} | {q['p5']:.4g} | {q['p50']:.4g} | {q['p95']:.4g} | {q['max']:.4g} |")
    if s["by_grid_point"]:
        dims = list(s["by_grid_point"][0]["point"])
        lines += ["", "## Per grid point", "", "| " + " | ".join(dims) + " | runs | success | "
                  "median settled position RMS [m] |", "|" + "---|" * (len(dims) + 3)]
        for g in s["by_grid_point"]:
            lines.append("| " + " | ".join(str(g["point"][d]) for d in dims)
                         + f" | {g['runs']} | {100 * g['success_rate']:.1f} % | "
                           f"{g['position_rms_settled_m_p50']:.4g} |")
    lines += ["", "## Figures", ""] + [f"![{p.stem}]({p.name})" for p in figs]
    lines += ["", "## Worst runs", "", "Each command replays the run alone and prints the same "
              "metrics (`sweep_metrics`).", ""]
    for w in s["worst"]:
        vals = ", ".join(f"{k} = {v:.4g}" if isinstance(v, float) else f"{k} = {v}"
                         for k, v in w["values"].items())
        lines += [f"- run {w['run']} ({'ok' if w['success'] else 'FAIL'}"
                  f"{', diverged' if w['diverged'] else ''}; settled position RMS "
                  f"{w['position_rms_settled_m']:.4g} m): {vals}", "", f"  `{w['replay']}`", ""]
    return "\n".join(lines) + "\n"

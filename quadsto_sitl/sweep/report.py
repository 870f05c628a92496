"""summary.json, report.md and the figures of a finished sweep, from its table alone.

Figures: metric distributions per state (settled RMS), success rate against each varied
parameter, a heatmap over the first two grid dimensions, and the worst runs with the exact
`quadsto-sitl simulate` command that replays each.
"""

from __future__ import annotations

import itertools
import json
import math
import shlex
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from .spec import STATES  # noqa: E402

N_WORST = 10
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
    return np.asarray(table.column(name).to_pylist())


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
    keys = list(zip(*(table.column(d).to_pylist() for d in dims)))
    out = []
    for point in dict.fromkeys(keys):
        sel = np.array([k == point for k in keys])
        out.append({"point": dict(zip(dims, point)), "runs": int(sel.sum()),
                    "success_rate": float(ok[sel].mean()),
                    "position_rms_settled_m_p50": float(np.nanmedian(pos[sel]))
                    if np.isfinite(pos[sel]).any() else math.nan})
    return out


def _worst(spec, table, plans) -> list[dict]:
    ok = _col(table, "success").astype(bool)
    pos = np.nan_to_num(_col(table, "position_rms_settled_m").astype(float), nan=np.inf)
    order = np.lexsort((-pos, ok))[:N_WORST]
    runs = _col(table, "run")
    by_run = {p.run: p for p in plans}
    out = []
    for i in order:
        p = by_run[int(runs[i])]
        out.append({"run": p.run, "success": bool(ok[i]), "values": dict(p.values),
                    "position_rms_settled_m": float(pos[i]),
                    "diverged": bool(table.column("diverged")[int(i)].as_py()),
                    "replay": replay_command(spec, p.overrides)})
    return out


def summarize(spec, spec_hash: str, table, plans, wall_s: float, executor: str,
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
            "by_grid_point": _grid_groups(spec, table), "worst": _worst(spec, table, plans)}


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
        x = table.column(v.key).to_pylist()
        if v.is_grid:
            labels = [str(g) for g in dict.fromkeys(x)]
            rates = [ok[[str(a) == lab for a in x]].mean() for lab in labels]
            ax.bar(range(len(labels)), rates)
            ax.set_xticks(range(len(labels)), labels, rotation=30)
        else:
            xa = np.asarray(x, dtype=float)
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
    xa, xb = table.column(a.key).to_pylist(), table.column(b.key).to_pylist()
    xr = [table.column(v.key).to_pylist() for v in rest]
    combos = list(itertools.product(*(v.grid for v in rest)))
    ncol = min(len(combos), 3)
    nrow = math.ceil(len(combos) / ncol)
    fig, axes = plt.subplots(nrow, ncol, figsize=(5 * ncol, 4.4 * nrow), squeeze=False,
                             layout="constrained")
    for ax in axes.ravel()[len(combos):]:
        ax.axis("off")
    for ax, combo in zip(axes.ravel(), combos):
        grid = np.full((len(a.grid), len(b.grid)), np.nan)
        keep = np.array([all(col[k] == c for col, c in zip(xr, combo)) for k in range(len(xa))])
        for i, va in enumerate(a.grid):
            for j, vb in enumerate(b.grid):
                sel = keep & np.array([p == va and q == vb for p, q in zip(xa, xb)])
                if sel.any():
                    grid[i, j] = ok[sel].mean()
        im = ax.imshow(grid, origin="lower", vmin=0, vmax=1, cmap="RdYlGn", aspect="auto")
        ax.set_xticks(range(len(b.grid)), [_label(g) for g in b.grid])
        ax.set_yticks(range(len(a.grid)), [_label(g) for g in a.grid])
        ax.set_xlabel(b.key)
        ax.set_ylabel(a.key)
        for i in range(grid.shape[0]):
            for j in range(grid.shape[1]):
                if np.isfinite(grid[i, j]):
                    ax.text(j, i, f"{grid[i, j]:.2f}", ha="center", va="center", fontsize=7)
        ax.set_title(", ".join(f"{v.key.split('.')[-1]}={_label(c)}" for v, c in zip(rest, combo))
                     or "success rate")
    fig.colorbar(im, ax=axes.ravel().tolist(), label="success rate")
    fig.suptitle("Success rate over the grid")
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


def _save(fig, path: Path) -> Path:
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


def write(out: Path, spec, summary: dict, table) -> list[Path]:
    """summary.json, report.md and the PNG figures; returns the figure paths."""
    (out / "summary.json").write_text(json.dumps(summary, indent=2, default=str))
    figs = [_fig_distributions(out / "distributions.png", table)]
    if spec.vary:
        figs.append(_fig_success_vs(out / "success_vs_parameters.png", spec, table))
    hm = _fig_heatmap(out / "heatmap.png", spec, table)
    if hm:
        figs.append(hm)
    (out / "report.md").write_text(markdown(spec, summary, figs))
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

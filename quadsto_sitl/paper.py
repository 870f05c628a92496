"""The paper reproduction: its three cases and the STC comparison, tables and report.

Runs the built-in scenarios with the offline engine, sets each ISE/IAE beside the published
value (Tables 2-5, copied below from the seed) and measures the transient the paper argues
about (BSMC-STO vs STC): the time each error needs to enter and stay in a band, and the IAE of
the first seconds against the steady state.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from . import figures
from .disturbance_table import evaluate
from .metrics import metrics_from_sums
from .model import STATE_NAMES
from .scenario import load_scenario, run_scenario

# Tables 2-4 of the seed (Table 5 repeats them): {case: {state: (ISE, IAE)}}.
PUBLISHED = {
    "case1": {"phi": (0.000000, 0.000751), "theta": (0.001311, 0.051253), "psi": (0.000783, 0.041046),
              "x": (0.039718, 0.306902), "y": (0.789762, 1.307062), "z": (0.000011, 0.004650)},
    "case2": {"phi": (0.000008, 0.010108), "theta": (0.001404, 0.057313), "psi": (0.000820, 0.046492),
              "x": (0.040242, 0.310920), "y": (0.791875, 1.309375), "z": (0.000029, 0.013727)},
    "case3": {"phi": (0.000245, 0.054729), "theta": (0.001395, 0.084416), "psi": (0.000785, 0.073105),
              "x": (0.031596, 0.300629), "y": (0.757699, 1.299348), "z": (0.000243, 0.054556)},
}
TABLE_OF = {"case1": 2, "case2": 3, "case3": 4}
CASES = ("case1", "case2", "case3", "stc")
BAND = {"phi": 0.01, "theta": 0.01, "psi": 0.01, "x": 0.02, "y": 0.02, "z": 0.02}


# The compensation table (after Table 4): the strong suite's documents run on case 2's setup.
SUITE_DIR = "data/scenarios/suite"
COMPENSATION_SUITE = ("strong_sinusoid", "step", "gust", "noise", "bias")
COMPENSATORS = ("none", "sto", "eso")


def run_all(cases=CASES, overrides=()) -> dict:
    """{case: (scenario, result)} for each built-in case (`overrides`: --set values)."""
    out = {}
    for name in cases:
        sc = load_scenario(name, list(overrides))
        out[name] = (sc, run_scenario(sc))
    return out


def suite_file(name: str) -> str:
    from importlib import resources
    return str(resources.files("quadsto_sitl").joinpath(f"{SUITE_DIR}/{name}.json"))


def run_compensation(suite=COMPENSATION_SUITE, settle_s: float = 5.0, overrides=()) -> dict:
    """{disturbance: {compensator: result}}: case 3 and each suite document on case 2's setup."""
    out = {}
    for name in ("case3", *suite):
        out[name] = {}
        for comp in COMPENSATORS:
            ov = [*overrides, f"controller.compensation={comp}"]
            sc = (load_scenario("case3", ov) if name == "case3"
                  else load_scenario("case2", ov, suite_file(name)))
            out[name][comp] = run_scenario(sc, settle_s)
    return out


def applied_disturbance(table, t_s) -> np.ndarray:
    """d(t) on the six velocity equations at each logged time (n, 6)."""
    out, d12 = np.zeros((len(t_s), 6)), np.zeros(12)
    for k, t in enumerate(t_s):
        evaluate(table, float(t), d12)
        out[k] = d12[:6]
    return out


def write_compensation_figure(comp_results: dict, out: Path, dist: str = "strong_sinusoid",
                              t_max_s: float = 3.0) -> Path:
    """d and its sto / eso estimates over the first seconds of one suite run (the README's)."""
    sto, eso = comp_results[dist]["sto"], comp_results[dist]["eso"]
    sel = sto.t <= t_max_s
    d = applied_disturbance(load_scenario("case2", [], suite_file(dist)).disturbance.table,
                            sto.t[sel])
    return figures.disturbance_estimates(
        Path(out) / f"compensation_{dist}.png", sto.t[sel], d, sto.dhat[sel],
        f"{dist}: d and its estimates (sto: filtered injection, eso: extended STO)",
        {"eso estimate": (eso.t[sel], eso.dhat[sel])}, label="sto estimate")


def compensation_rows(comp_results: dict) -> list[dict]:
    """One row per (disturbance, compensator): IAE and settled RMS per state, ratios to passive."""
    rows = []
    for dist, by_comp in comp_results.items():
        base = by_comp["none"]
        for comp, r in by_comp.items():
            rs, rs0 = r.rms_settled(), base.rms_settled()
            rows.append({"disturbance": dist, "compensation": comp,
                         "iae": dict(zip(STATE_NAMES, map(float, r.iae))),
                         "rms_settled": dict(zip(STATE_NAMES, map(float, rs))),
                         "rms_settled_gain": dict(zip(STATE_NAMES, map(float, rs0 / rs))),
                         "iae_ratio": dict(zip(STATE_NAMES, map(float, r.iae / base.iae))),
                         "compensation_off_events": r.compensation_off_events})
    return rows


def compensation_markdown(rows: list[dict]) -> list[str]:
    lines = ["## Table 4b: active disturbance compensation (passive BSMC-STO vs sto / eso)", "",
             "Settled RMS (t >= 5 s) per state, and in brackets its reduction against passive "
             "(x); IAE ratio to passive below. Case 3 as in Table 4; the others on case 2's setup "
             "with the suite's documents (quadsto_sitl/data/scenarios/suite).", "",
             "| disturbance | comp. | " + " | ".join(STATE_NAMES) + " | IAE / passive (min-max) |",
             "|---|---|" + "---|" * len(STATE_NAMES) + "---|"]
    for r in rows:
        cells = [f"{r['rms_settled'][s]:.2e} ({r['rms_settled_gain'][s]:.1f}x)" for s in STATE_NAMES]
        ia = list(r["iae_ratio"].values())
        lines.append(f"| {r['disturbance']} | {r['compensation']} | " + " | ".join(cells)
                     + f" | {min(ia):.2f}-{max(ia):.2f} |")
    lines += ["", "IAE per state:", "",
              "| disturbance | comp. | " + " | ".join(STATE_NAMES) + " |",
              "|---|---|" + "---|" * len(STATE_NAMES)]
    for r in rows:
        lines.append(f"| {r['disturbance']} | {r['compensation']} | "
                     + " | ".join(f"{r['iae'][s]:.6f}" for s in STATE_NAMES) + " |")
    return lines + [""]


def comparison_rows(case: str, result) -> list[dict]:
    """Rows state, ours vs published ISE/IAE and the relative difference."""
    m = metrics_from_sums(result.ise, result.iae, result.rms)
    rows = []
    for s in STATE_NAMES:
        p_ise, p_iae = PUBLISHED[case][s]
        rows.append({"state": s, "ise": m[s]["ise"], "ise_paper": p_ise,
                     "ise_rel": _rel(m[s]["ise"], p_ise), "iae": m[s]["iae"], "iae_paper": p_iae,
                     "iae_rel": _rel(m[s]["iae"], p_iae)})
    return rows


def _rel(ours: float, paper: float) -> float | None:
    return None if paper == 0.0 else (ours - paper) / paper


def settling_times(result, band=BAND) -> dict:
    """Per state: the time after which |e| stays within its band (NaN if it never does)."""
    q, _ = figures.split_state(result.x)
    err = np.abs(result.r - q)
    out = {}
    for j, s in enumerate(STATE_NAMES):
        outside = np.nonzero(err[:, j] > band[s])[0]
        if outside.size == 0:
            out[s] = 0.0
        elif outside[-1] == err.shape[0] - 1:
            out[s] = float("nan")
        else:
            out[s] = float(result.t[outside[-1] + 1])
    return out


def window_iae(result, t0: float, t1: float) -> dict:
    q, _ = figures.split_state(result.x)
    err = np.abs(result.r - q)
    sel = (result.t >= t0) & (result.t < t1)
    dt = result.t[1] - result.t[0]
    return {s: float(np.sum(err[sel, j]) * dt) for j, s in enumerate(STATE_NAMES)}


def stc_comparison(results: dict) -> dict:
    """BSMC-STO (case 3) against STC + STO under the same disturbances."""
    b, s = results["case3"][1], results["stc"][1]
    out = {"settling_s": {"bsmc_sto": settling_times(b), "stc": settling_times(s)},
           "iae_0_3s": {"bsmc_sto": window_iae(b, 0.0, 3.0), "stc": window_iae(s, 0.0, 3.0)},
           "iae_5_15s": {"bsmc_sto": window_iae(b, 5.0, 15.0), "stc": window_iae(s, 5.0, 15.0)},
           "iae_total": {"bsmc_sto": dict(zip(STATE_NAMES, map(float, b.iae))),
                         "stc": dict(zip(STATE_NAMES, map(float, s.iae)))}}
    faster = [st for st in STATE_NAMES
              if _lt(out["settling_s"]["bsmc_sto"][st], out["settling_s"]["stc"][st])]
    out["bsmc_settles_faster_in"] = faster
    return out


def _lt(a: float, b: float) -> bool:
    if np.isnan(a):
        return False
    return bool(np.isnan(b) or a < b)


def _fmt_rel(v):
    return "n/a" if v is None else f"{100 * v:+.2f} %"


def markdown_report(results: dict, comp_rows: list[dict] | None = None) -> str:
    """The full report: the tables with the paper beside ours, the compensation table (after
    Table 4, when given), the STC comparison, the setup."""
    lines = ["# Paper reproduction (Borja-Jaimes et al., Appl. Sci. 2025, 15, 10120)", ""]
    for case in ("case1", "case2", "case3"):
        sc, res = results[case]
        lines += [f"## Table {TABLE_OF[case]}: {sc.description}", "",
                  "| state | ISE | paper | diff | IAE | paper | diff |",
                  "|---|---|---|---|---|---|---|"]
        for r in comparison_rows(case, res):
            lines.append(f"| {r['state']} | {r['ise']:.6f} | {r['ise_paper']:.6f} | {_fmt_rel(r['ise_rel'])} "
                         f"| {r['iae']:.6f} | {r['iae_paper']:.6f} | {_fmt_rel(r['iae_rel'])} |")
        lines.append("")
    if comp_rows:
        lines += compensation_markdown(comp_rows)
    lines += ["## Table 5: all cases (IAE, ours / paper)", "",
              "| state | case 1 | case 2 | case 3 |", "|---|---|---|---|"]
    for j, s in enumerate(STATE_NAMES):
        cells = [f"{results[c][1].iae[j]:.6f} / {PUBLISHED[c][s][1]:.6f}" for c in ("case1", "case2", "case3")]
        lines.append(f"| {s} | " + " | ".join(cells) + " |")
    cmp_ = stc_comparison(results)
    lines += ["", "## BSMC-STO vs STC + STO under the case-3 disturbances", "",
              "Settling time: when |e| enters and stays within 0.01 rad (angles) or 0.02 m (positions).", "",
              "| state | settle BSMC-STO [s] | settle STC [s] | IAE 0-3 s BSMC / STC | IAE 5-15 s BSMC / STC | IAE total BSMC / STC |",
              "|---|---|---|---|---|---|"]
    for s in STATE_NAMES:
        lines.append(f"| {s} | {cmp_['settling_s']['bsmc_sto'][s]:.2f} | {cmp_['settling_s']['stc'][s]:.2f} "
                     f"| {cmp_['iae_0_3s']['bsmc_sto'][s]:.4f} / {cmp_['iae_0_3s']['stc'][s]:.4f} "
                     f"| {cmp_['iae_5_15s']['bsmc_sto'][s]:.4f} / {cmp_['iae_5_15s']['stc'][s]:.4f} "
                     f"| {cmp_['iae_total']['bsmc_sto'][s]:.4f} / {cmp_['iae_total']['stc'][s]:.4f} |")
    faster = cmp_["bsmc_settles_faster_in"]
    lines += ["", f"BSMC-STO settles first in {len(faster)} of 6 states"
              + (f" ({', '.join(faster)})." if faster else "."), "",
              "## Setup", "",
              "Explicit Euler, dt = 1e-4 s, T = 15 s, from rest at the origin; kappa1 = rho1 = gamma1 = 1;",
              "STO lam = 16, alpha = 8. Choices the paper leaves open: the STO's position estimates start",
              "0.1 (rad or m) off and its velocity estimates at the truth; case 3 adds 0.5 sin(t) to all six",
              "velocity equations; the STC uses c = 1, k1 = 1.5, k2 = 1.1.", ""]
    return "\n".join(lines)


def write_figures(results: dict, out: Path) -> list[Path]:
    """Figures 2-16 of the paper, from our runs."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    made = []
    num = {"case1": (2, 3, 4, None), "case2": (6, 7, 8, 5), "case3": (10, 11, 12, 9)}
    for case, (ft, f3, fe, fo) in num.items():
        sc, r = results[case]
        q, v = figures.split_state(r.x)
        made.append(figures.tracking(out / f"fig{ft:02d}_{case}_tracking.png", r.t, q, r.r,
                                     f"Fig. {ft}: {sc.description}"))
        made.append(figures.path3d(out / f"fig{f3:02d}_{case}_path3d.png", q[:, 3:], r.r[:, 3:],
                                   f"Fig. {f3}: 3-D path, {case}"))
        made.append(figures.errors(out / f"fig{fe:02d}_{case}_errors.png", r.t, r.r - q,
                                   f"Fig. {fe}: tracking errors, {case}"))
        if fo:
            made.append(figures.estimates(out / f"fig{fo:02d}_{case}_sto.png", r.t, v, r.vhat,
                                          f"Fig. {fo}: STO estimates vs truth, {case}"))
    errs = {}
    for case in ("case1", "case2", "case3"):
        r = results[case][1]
        q, _ = figures.split_state(r.x)
        errs[case] = (r.t, r.r - q)
    made.append(figures.compare_errors(out / "fig13_compare_cases.png", errs, "Fig. 13: errors, cases 1-3"))
    b, s = results["case3"][1], results["stc"][1]
    qb, _ = figures.split_state(b.x)
    qs, _ = figures.split_state(s.x)
    made.append(figures.tracking(out / "fig14_bsmc_vs_stc_tracking.png", b.t, qb, b.r,
                                 "Fig. 14: BSMC-STO vs STC (case-3 disturbances)", {"STC": (s.t, qs)}))
    made.append(figures.path3d(out / "fig15_bsmc_vs_stc_path3d.png", qb[:, 3:], b.r[:, 3:],
                               "Fig. 15: 3-D path, BSMC-STO vs STC", {"STC": qs[:, 3:]}))
    made.append(figures.errors(out / "fig16_bsmc_vs_stc_errors.png", b.t, b.r - qb,
                               "Fig. 16: errors, BSMC-STO vs STC", {"STC": (s.t, s.r - qs)}))
    return made

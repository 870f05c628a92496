"""The `quadsto-sitl` command: offline simulation, the paper reproduction, the offboard
daemon, the demo, robustness sweeps and fleets.

Errors in what the user gave print one line and exit 2, no traceback.

Only the chosen sub-command's module is imported (``--help`` loads no numerics)."""

from __future__ import annotations

import argparse
import gc
import importlib
import sys
from pathlib import Path

from .cli_vocab import NoAbbrevParser
from .errors import ConfigError, DisturbanceError, OutputError
from .jsonout import dumps
from .safe_output import atomic_dir, check_target, write_text

EXIT_USAGE = 2


def _add_simulate(sub) -> None:
    p = sub.add_parser("simulate", help="run one offline scenario (paper cases or a TOML file)")
    p.add_argument("--scenario", default="case1", help="case1|case2|case3|stc or FILE.toml")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="SECTION.KEY=VALUE",
                   help="override a scenario value, e.g. --set sim.dt=5e-4 (repeatable)")
    p.add_argument("--disturbance", metavar="FILE.json", help="disturbance document (replaces the scenario's)")
    p.add_argument("--settle-s", type=float, default=5.0,
                   help="rms_settled covers t >= this (default 5 s)")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--out", metavar="DIR", help="write run.json, the logged trajectories and figures")
    p.add_argument("--force", action="store_true", help="write into an existing --out")
    p.add_argument("--engine", choices=("paper", "cascade"), default="paper",
                   help="with --sweep-metrics: the sweep engine to run (default paper)")
    p.add_argument("--sweep-metrics", metavar="DIVERGE_ABS_ERROR", type=float,
                   help="also run the sweep kernel and print its metric row (what `sweep` "
                        "records; a run stops as diverged when an |error| exceeds this)")
    p.set_defaults(func=cmd_simulate)


def _add_paper(sub) -> None:
    p = sub.add_parser("paper", help="reproduce the paper's Tables 2-5 and the STC comparison")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="SECTION.KEY=VALUE",
                   help="override every case, e.g. --set controller.compensation=eso (repeatable)")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--out", metavar="DIR", help="write report.md and the PNG figures 2-16")
    p.add_argument("--force", action="store_true", help="write into an existing --out")
    p.set_defaults(func=cmd_paper)


def cmd_simulate(args) -> int:
    from .jit_target import init as init_jit_target
    from .jit_target import release_gc
    init_jit_target()  # before the first kernel: numba's target without SciPy up front

    from .metrics import metrics_from_sums
    from .scenario import load_scenario, run_scenario

    sc = load_scenario(args.scenario, args.overrides, args.disturbance)
    inputs = [p for p in (args.scenario, args.disturbance) if p and Path(p).exists()]
    if args.out:  # before the run: a refused --out costs nothing
        check_target(args.out, kind="dir", inputs=inputs, force=args.force)
    release_gc()  # the start-up's imports are done (main held the collector)
    if args.sweep_metrics is not None and args.disturbance:
        raise ConfigError("--sweep-metrics takes the disturbance from the scenario, not --disturbance")
    if args.engine != "paper" and args.sweep_metrics is None:
        raise ConfigError(f"--engine {args.engine} needs --sweep-metrics (it runs without logs)")
    sweep_row = None
    if args.sweep_metrics is not None:
        from .sweep.batch import run_one
        sweep_row, _ = run_one(args.scenario, args.overrides, args.engine, args.settle_s,
                               args.sweep_metrics)
    if args.engine != "paper":
        doc = {"scenario": sc.resolved(), "engine": args.engine, "settle_s": args.settle_s,
               "sweep_metrics": sweep_row}
        print(dumps(doc) if args.json else dumps(sweep_row, indent=2))
        return 0
    res = run_scenario(sc, args.settle_s)
    metrics = metrics_from_sums(res.ise, res.iae, res.rms)
    for name, v in zip(metrics, res.rms_settled()):
        metrics[name]["rms_settled"] = float(v)
    doc = {"scenario": sc.resolved(), "metrics": metrics, "settle_s": args.settle_s,
           "compensation_off_events": res.compensation_off_events,
           "steps": res.steps, "loop_wall_s": res.loop_wall_s,
           "steps_per_s": res.steps / res.loop_wall_s if res.loop_wall_s > 0 else None}
    if sweep_row is not None:
        doc["sweep_metrics"] = sweep_row
    if args.out:
        doc["out"] = str(_write_run(Path(args.out), sc, res, doc, inputs, args.force))
    if args.json:
        print(dumps(doc))
    else:
        _print_metrics(sc.name, doc)
    return 0


def _write_run(final: Path, sc, res, doc, inputs, force: bool) -> Path:
    with atomic_dir(final, inputs=inputs, force=force) as out:  # whole, or not at all
        _write_run_files(out, sc, res, doc)
    return final


def _write_run_files(out: Path, sc, res, doc) -> None:
    import numpy as np

    from . import figures

    write_text(out / "run.json", dumps(doc, indent=2))
    np.savez_compressed(out / "trajectories.npz", t=res.t, x=res.x, r=res.r, vhat=res.vhat, u=res.u)
    q, v = figures.split_state(res.x)
    figures.tracking(out / "tracking.png", res.t, q, res.r, f"Tracking: {sc.description or sc.name}")
    figures.path3d(out / "path3d.png", q[:, 3:], res.r[:, 3:], f"3-D path: {sc.name}")
    figures.errors(out / "errors.png", res.t, res.r - q, f"Tracking errors: {sc.name}")
    if sc.observer.enabled:
        figures.estimates(out / "sto.png", res.t, v, res.vhat, f"STO estimates: {sc.name}")
    if sc.controller.compensation != "none":
        from .paper import applied_disturbance
        figures.disturbance_estimates(out / "disturbance.png", res.t,
                                      applied_disturbance(sc.disturbance.table, res.t), res.dhat,
                                      f"Disturbance and its {sc.controller.compensation} estimate: "
                                      f"{sc.name}")



def _print_metrics(name: str, doc: dict) -> None:
    from rich.console import Console
    from rich.table import Table

    t = Table(title=f"{name}: {doc['steps']} steps in {doc['loop_wall_s']:.3f} s of loop time")
    for col in ("state", "ISE", "IAE", "RMS", f"RMS t>={doc['settle_s']:g} s"):
        t.add_column(col, justify="right")
    for s, m in doc["metrics"].items():
        t.add_row(s, f"{m['ise']:.6f}", f"{m['iae']:.6f}", f"{m['rms']:.6f}", f"{m['rms_settled']:.6f}")
    Console().print(t)
    if "out" in doc:
        print(f"results in {doc['out']}")


def cmd_paper(args) -> int:
    from .jit_target import init as init_jit_target
    from .jit_target import release_gc
    init_jit_target()

    from . import paper
    release_gc()
    if args.out:  # before the runs: a refused --out costs nothing
        check_target(args.out, kind="dir", force=args.force)

    results = paper.run_all(overrides=args.overrides)
    tables = {c: paper.comparison_rows(c, results[c][1]) for c in ("case1", "case2", "case3")}
    cmp_ = paper.stc_comparison(results)
    base_ov = [o for o in args.overrides if not o.strip().startswith("controller.compensation=")]
    comp_results = paper.run_compensation(overrides=base_ov)
    comp_rows = paper.compensation_rows(comp_results)
    doc = {"tables": tables, "compensation": comp_rows, "stc_comparison": cmp_,
           "loop_wall_s": {c: r.loop_wall_s for c, (_, r) in results.items()}}
    if args.out:
        out = Path(args.out)
        with atomic_dir(out, force=args.force) as tmp:  # whole, or not at all
            write_text(tmp / "report.md", paper.markdown_report(results, comp_rows))
            write_text(tmp / "paper.json", dumps(doc, indent=2))
            made = [*paper.write_figures(results, tmp),
                    paper.write_compensation_figure(comp_results, tmp)]
        doc["figures"] = [str(out / p.name) for p in made]
        doc["out"] = str(out)
    if args.json:
        print(dumps(doc))
        return 0
    from rich.console import Console
    from rich.table import Table

    con = Console()
    for case, rows in tables.items():
        t = Table(title=f"Table {paper.TABLE_OF[case]} ({case}): ours vs paper")
        for col in ("state", "ISE", "paper", "diff", "IAE", "paper", "diff"):
            t.add_column(col, justify="right")
        for r in rows:
            t.add_row(r["state"], f"{r['ise']:.6f}", f"{r['ise_paper']:.6f}", paper._fmt_rel(r["ise_rel"]),
                      f"{r['iae']:.6f}", f"{r['iae_paper']:.6f}", paper._fmt_rel(r["iae_rel"]))
        con.print(t)
        if case == "case3":
            _print_compensation(con, comp_rows)
    t = Table(title="Table 5: IAE, ours / paper")
    for col in ("state", "case 1", "case 2", "case 3"):
        t.add_column(col, justify="right")
    for r1, r2, r3 in zip(*tables.values()):
        t.add_row(r1["state"], *(f"{r['iae']:.6f} / {r['iae_paper']:.6f}" for r in (r1, r2, r3)))
    con.print(t)
    t = Table(title="BSMC-STO vs STC+STO, case-3 disturbances (settling into 0.01 rad / 0.02 m)")
    for col in ("state", "settle BSMC [s]", "settle STC [s]", "IAE 0-3 s BSMC", "IAE 0-3 s STC",
                "IAE total BSMC", "IAE total STC"):
        t.add_column(col, justify="right")
    for s in cmp_["settling_s"]["stc"]:
        t.add_row(s, f"{cmp_['settling_s']['bsmc_sto'][s]:.2f}", f"{cmp_['settling_s']['stc'][s]:.2f}",
                  f"{cmp_['iae_0_3s']['bsmc_sto'][s]:.4f}", f"{cmp_['iae_0_3s']['stc'][s]:.4f}",
                  f"{cmp_['iae_total']['bsmc_sto'][s]:.4f}", f"{cmp_['iae_total']['stc'][s]:.4f}")
    con.print(t)
    n = len(cmp_["bsmc_settles_faster_in"])
    con.print(f"BSMC-STO settles first in {n} of 6 states: {', '.join(cmp_['bsmc_settles_faster_in']) or 'none'}")
    if args.out:
        con.print(f"report and figures in {args.out}")
    return 0


def _print_compensation(con, rows) -> None:
    from rich.table import Table

    from .model import STATE_NAMES

    t = Table(title="Table 4b: active compensation: settled RMS (t >= 5 s) reduction vs passive "
                    "per state, the largest settled RMS, IAE / passive")
    for col in ("disturbance", "comp.", *STATE_NAMES, "RMS max", "IAE / passive"):
        t.add_column(col, justify="right")
    for r in rows:
        ia = list(r["iae_ratio"].values())
        t.add_row(r["disturbance"], r["compensation"],
                  *(f"{r['rms_settled_gain'][s]:.1f}x" for s in STATE_NAMES),
                  f"{max(r['rms_settled'].values()):.1e}", f"{min(ia):.2f}-{max(ia):.2f}")
    con.print(t)
    t = Table(title="Table 4b (cont.): IAE per state")
    for col in ("disturbance", "comp.", *STATE_NAMES):
        t.add_column(col, justify="right")
    for r in rows:
        t.add_row(r["disturbance"], r["compensation"], *(f"{r['iae'][s]:.5f}" for s in STATE_NAMES))
    con.print(t)


# Sub-commands defined in other modules: name -> (module, function adding its parser, help).
# The module is imported only when its sub-command is the one given.
EXTERNAL: dict[str, tuple[str, str, str]] = {
    "offboard": ("quadsto_sitl.offboard.shell", "add_offboard_parser",
                 "fly a vehicle over MAVLink with the STO + BSMC cascade"),
    "demo": ("quadsto_sitl.demo", "add_demo_parser",
             "fly the helix with vehicle, daemon and Zenoh disturbances as real processes; "
             "write a run folder"),
    "sweep": ("quadsto_sitl.sweep.cli", "add_sweep_parser",
              "Monte-Carlo / grid robustness sweep on all local cores or a Dask cluster"),
    "fleet": ("quadsto_sitl.fleet", "add_fleet_parser",
              "fly N vehicles + N offboard daemons (PX4 multi-instance ports), one GCS sees "
              "them all"),
}


# Sub-commands that call jit_target.release_gc themselves, once their kernels are loaded.
OWN_START_UP = ("simulate", "paper", "offboard")


def build_parser(selected: str | None = None) -> argparse.ArgumentParser:
    """The parser; of EXTERNAL, only `selected`'s module is imported (all of them when None)."""
    parser = NoAbbrevParser(prog="quadsto-sitl",
                            description=" ".join(__doc__.split("\n\n")[0].split()))
    sub = parser.add_subparsers(dest="command", required=True, parser_class=NoAbbrevParser)
    _add_simulate(sub)
    _add_paper(sub)
    for name, (module, fn, help_text) in EXTERNAL.items():
        if selected is not None and name != selected:
            sub.add_parser(name, help=help_text)
            continue
        getattr(importlib.import_module(module), fn)(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    as_program = argv is None
    argv = sys.argv[1:] if argv is None else list(argv)
    first = next((a for a in argv if not a.startswith("-")), None)
    start_up = first is not None and not {"-h", "--help"} & set(argv)
    if start_up:  # every sub-command imports numpy
        from . import jit_target
        if as_program:
            jit_target.hold_gc()  # until the start-up ends (OWN_START_UP: where they say)
        jit_target.import_numpy()  # before any module imports it: without BLAS threads
    args = build_parser(first if first in EXTERNAL else "").parse_args(argv)
    if start_up and args.command not in OWN_START_UP:
        jit_target.release_gc()
    try:
        code = int(args.func(args) or 0)
        if as_program:
            # The process ends next: without this the interpreter's last collections walk
            # numba's and numpy's ~10^6 objects (0.1-0.3 s of `simulate`). Not done when
            # called as a function, where later collections must still see those objects.
            gc.freeze()
        return code
    except (ConfigError, DisturbanceError, OutputError) as exc:
        print(f"quadsto-sitl {args.command}: error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    except KeyboardInterrupt:
        print(f"quadsto-sitl {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())

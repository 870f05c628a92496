"""Active disturbance compensation over SITL: passive vs --compensation sto / eso.

Real processes on loopback: the lockstep vehicle (1 ms control, 4 kHz physics, --sensors
partial: the STO estimates every rate) and the offboard daemon flying the 15 s helix. Before the
daemon starts, `quadsto_sitl/data/scenarios/suite/force_gust.json` is pushed over Zenoh: world
force gusts of 30 % of the weight (1-cos, 2 s; +x at t = 6 s, -y at t = 9 s). For each
compensator it prints the daemon's position RMS over [5, 15] s, its ratio against the passive
flight of the same run, the settled RMS (from the daemon's --log) and IAE per state, the calm passive flight as a reference, and whether the flight equals
its offline mirror (quadsto_sitl.sitl_mirror) bit for bit. Then the same offline, on the
mirror, for the body-torque steps of the suite.

    python benchmarks/bench_compensation.py [--duration-s 15] [--json]
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))

import numpy as np  # noqa: E402

from gcs_tools.sitl import fly  # noqa: E402
from quadsto_sitl import disturbances  # noqa: E402
from quadsto_sitl.cascade import CascadeConfig  # noqa: E402
from quadsto_sitl.model import STATE_NAMES  # noqa: E402
from quadsto_sitl.paper import suite_file  # noqa: E402
from quadsto_sitl.params import load_airframe  # noqa: E402
from quadsto_sitl.sitl_mirror import MirrorSetup, run_mirror  # noqa: E402
from quadsto_sitl.trajectories import helix  # noqa: E402

COMPENSATORS = ("none", "sto", "eso")
VEHICLE = ("--control-ms", "1", "--physics-hz", "4000", "--sensors", "partial")


def sitl_rows(duration_s: float) -> list[dict]:
    doc = json.loads(Path(suite_file("force_gust")).read_text())
    table = disturbances.parse_mapping(doc).table
    af = load_airframe()
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for comp in (None, *COMPENSATORS):  # None: the calm passive flight
            log_csv = Path(tmp) / f"{comp}.csv"
            f = fly(Path(tmp) / str(comp), duration_s=duration_s, vehicle_args=VEHICLE,
                    daemon_args=("--compensation", comp or "none", "--log", str(log_csv)),
                    disturbance=doc if comp else None)
            s = f.summary
            m = run_mirror(af, helix(), CascadeConfig(compensation=comp or "none"), duration_s,
                           MirrorSetup(start_ms=s["start_ms"]), table if comp else None)
            rows.append({"compensation": comp or "none (calm)", "gust": comp is not None,
                         "position_rms_m": s["position_rms_m"], "rms": s["rms"],
                         "off_events": s["compensation_off_events"], "exit": f.daemon_exit,
                         "mirror_equal": (s["ise"] == m["ise"] and s["iae"] == m["iae"]
                                          and s["position_rms_m"] == m["position_rms_m"]),
                         "iae": s["iae"], "rms_settled": settled_rms(log_csv, 5.0, duration_s),
                         "wall_s": f.wall_s})
    base = next(r for r in rows if r["compensation"] == "none")["position_rms_m"]
    for r in rows:
        r["reduction_vs_passive"] = base / r["position_rms_m"]
    return rows


def settled_rms(log_csv: Path, t0_s: float, t1_s: float) -> dict:
    """Per-state RMS of reference - measurement over t in [t0, t1), from the daemon's --log."""
    data = np.genfromtxt(log_csv, delimiter=",", names=True)
    sel = (data["t_s"] >= t0_s) & (data["t_s"] < t1_s)
    return {n: float(np.sqrt(np.mean((data[f"ref_{n}"][sel] - data[f"y_{n}"][sel]) ** 2)))
            for n in STATE_NAMES}


def torque_rows(duration_s: float) -> list[dict]:
    table = disturbances.load_document_file(suite_file("body_torque")).resolved(0.0).table
    af = load_airframe()
    out = []
    for comp in COMPENSATORS:
        m = run_mirror(af, helix(), CascadeConfig(compensation=comp), duration_s, MirrorSetup(),
                       table)
        out.append({"compensation": comp, "position_rms_m": m["position_rms_m"], "rms": m["rms"]})
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--duration-s", type=float, default=15.0)
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args()
    rows, trq = sitl_rows(a.duration_s), torque_rows(a.duration_s)
    if a.json:
        print(json.dumps({"sitl_force_gust": rows, "mirror_body_torque": trq}))
        return 0
    print("SITL lockstep, 1 ms control, STO, partial sensors, helix "
          f"{a.duration_s:g} s, 30 %-of-weight force gusts over Zenoh")
    print(f"{'compensation':>14} {'pos RMS [5,end] s':>18} {'vs passive':>11} {'off events':>11}"
          f" {'= mirror':>9} {'wall s':>7}")
    for r in rows:
        print(f"{r['compensation']:>14} {r['position_rms_m'] * 100:15.3f} cm "
              f"{r['reduction_vs_passive']:10.1f}x {r['off_events']:>11} "
              f"{'bit-equal' if r['mirror_equal'] else 'DIFFERS':>9} {r['wall_s']:7.1f}")
    print(f"\nPer state: settled RMS over [5, {a.duration_s:g}) s (from the daemon's --log) "
          "and IAE over the flight (its summary)")
    print(f"{'compensation':>14} " + " ".join(f"{'RMS ' + n:>11}" for n in STATE_NAMES)
          + " " + " ".join(f"{'IAE ' + n:>10}" for n in STATE_NAMES))
    for r in rows:
        print(f"{r['compensation']:>14} " + " ".join(f"{r['rms_settled'][n]:11.2e}" for n in STATE_NAMES)
              + " " + " ".join(f"{r['iae'][n]:10.4f}" for n in STATE_NAMES))
    print("\nOffline mirror, body-torque steps (0.05, -0.05, 0.02 N m, t in [6, 9) s)")
    base = trq[0]
    print(f"{'compensation':>14} {'pos RMS':>10} {'phi RMS':>10} {'theta RMS':>10} {'psi RMS':>10}")
    for r in trq:
        print(f"{r['compensation']:>14} {r['position_rms_m'] * 100:7.3f} cm "
              + " ".join(f"{r['rms'][k]:10.5f}" for k in ("phi", "theta", "psi"))
              + f"   ({base['position_rms_m'] / r['position_rms_m']:.1f}x)")
    return 0 if all(r["mirror_equal"] and r["exit"] == 0 for r in rows) else 1


if __name__ == "__main__":
    sys.exit(main())

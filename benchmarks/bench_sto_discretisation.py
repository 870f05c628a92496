"""Explicit (paper) vs implicit STO discretisation at the control rates of a real link.

The flight is the SITL one, offline: quadsto_sitl.sitl_mirror drives the vehicle's own
VehicleCore with the daemon's OffboardCore (tests/sitl/test_equivalence.py shows it gives the
lockstep SITL's metrics bit for bit). Helix, 15 s, --sensors partial, the cascade with the
paper's STO gains (lam = 16, alpha = 8), 4 kHz physics. For each control rate and
discretisation it prints the RMS error of the six velocity estimates against the plant's true
rates (Euler rates rad/s, velocities m/s; over t >= 5 s, after the take-off transient), the
tracking IAE per state and the 3-D position RMS over [5, 15] s.

    python benchmarks/bench_sto_discretisation.py [--json]
"""

from __future__ import annotations

import argparse
import json
import os
import sys

sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))

from quadsto_sitl.cascade import CascadeConfig  # noqa: E402
from quadsto_sitl.model import STATE_NAMES  # noqa: E402
from quadsto_sitl.params import load_airframe  # noqa: E402
from quadsto_sitl.sitl_mirror import MirrorSetup, run_mirror  # noqa: E402
from quadsto_sitl.trajectories import helix  # noqa: E402

RATES_MS = (4, 1)  # 250 Hz and 1 kHz


def run_all(duration_s: float = 15.0) -> list[dict]:
    af = load_airframe()
    rows = []
    for ms in RATES_MS:
        for obs in ("explicit", "implicit"):
            m = run_mirror(af, helix(), CascadeConfig(observer=obs), duration_s,
                           MirrorSetup(control_ms=ms, physics_hz=4000, sensors="partial"))
            rows.append({"rate_hz": 1000 // ms, "observer": obs,
                         "vel_rms": m["velocity_estimate_rms_late"],
                         "vel_rms_all": m["velocity_estimate_rms"], "iae": m["iae"],
                         "iae_sum": sum(m["iae"].values()), "position_rms_m": m["position_rms_m"]})
    return rows


def print_table(rows: list[dict]) -> None:
    names = STATE_NAMES
    print("Velocity-estimate RMS error over t >= 5 s (rad/s for phi theta psi, m/s for x y z)")
    print(f"{'rate':>6} {'STO':>9} " + " ".join(f"{n:>9}" for n in names))
    for r in rows:
        print(f"{r['rate_hz']:>4}Hz {r['observer']:>9} "
              + " ".join(f"{r['vel_rms'][n]:9.5f}" for n in names))
    print("\nTracking IAE over [0, 15] s, sum, and position RMS over [5, 15] s")
    print(f"{'rate':>6} {'STO':>9} " + " ".join(f"{n:>9}" for n in names)
          + f" {'IAE sum':>9} {'pos RMS':>9}")
    for r in rows:
        print(f"{r['rate_hz']:>4}Hz {r['observer']:>9} "
              + " ".join(f"{r['iae'][n]:9.5f}" for n in names)
              + f" {r['iae_sum']:9.4f} {r['position_rms_m'] * 100:7.3f}cm")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--duration-s", type=float, default=15.0)
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args()
    rows = run_all(a.duration_s)
    print_table(rows)
    if a.json:
        print(json.dumps(rows))
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""Cost of the vehicle's onboard autopilot per control step (printed, never asserted).

In one process, no sockets, 4 ms control steps at 1 kHz physics, a vehicle hovering at 3 m:

1. baseline: VehicleCore.step with a held actuator setpoint (the offboard daemon's path);
2. onboard: Onboard.before_step (the cascade + STO on the step's telemetry, OffboardCore) +
   VehicleCore.step + Onboard.after_step (the flight-mode machine), the autopilot holding;
3. the daemon's per-sample OffboardCore.process alone, for comparison.

Medians over repeats of N steps; each figure also as a ratio to the baseline measured in the
same run. Usage: python benchmarks/bench_autopilot.py [--steps N] [--repeats R]
"""

from __future__ import annotations

import argparse
import math
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from quadsto_sitl.params import Airframe  # noqa: E402
from vehicle.autopilot import Onboard  # noqa: E402
from vehicle.core import CoreConfig, VehicleCore  # noqa: E402
from vehicle.modes import Mode  # noqa: E402
from vehicle.params_table import ParamTable, default_specs  # noqa: E402


def airborne() -> tuple[VehicleCore, Onboard]:
    af = Airframe()
    core = VehicleCore(af, CoreConfig(), ParamTable(default_specs(af, 1, 4, 1000)))
    assert core.params.set("MIS_TAKEOFF_ALT", 3.0) is None
    ob = Onboard(af, core)
    ob.apply(ob.modes.arm(ob.sample()))
    ob.apply(ob.modes.takeoff(ob.sample(), math.nan))
    for _ in range(5000):
        ob.before_step()
        core.step(None)
        ob.after_step()
        if ob.modes.mode is Mode.HOLD:
            break
    return core, ob


def per_step_us(fn, steps: int, repeats: int) -> float:
    runs = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        for _ in range(steps):
            fn()
        runs.append((time.perf_counter() - t0) / steps * 1e6)
    return statistics.median(runs)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--steps", type=int, default=2000)
    ap.add_argument("--repeats", type=int, default=5)
    a = ap.parse_args()
    core, ob = airborne()
    hover = core.airframe.hover_thrust_n / core.scales().max_thrust_n

    def baseline():
        core.submit_setpoint((0.0, 0.0, 0.0, hover))
        core.step(None)

    def onboard():
        ob.before_step()
        core.step(None)
        ob.after_step()

    oc = ob.autopilot.oc

    def daemon_core():
        t = core.telemetry()
        oc.process(t.time_boot_ms + daemon_core.k * 4, t.attitude, t.local_ned)
        daemon_core.k += 1
    daemon_core.k = 1_000_000

    onboard_us = per_step_us(onboard, a.steps, a.repeats)
    base_us = per_step_us(baseline, a.steps, a.repeats)
    core_us = per_step_us(daemon_core, a.steps, a.repeats)
    print(f"per 4 ms control step (1 kHz physics), median of {a.repeats} x {a.steps} steps:")
    print(f"  baseline  VehicleCore.step, held setpoint     {base_us:8.1f} us   1.00x")
    print(f"  onboard   autopilot + modes + step            {onboard_us:8.1f} us "
          f"{onboard_us / base_us:6.2f}x")
    print(f"  daemon    OffboardCore.process alone          {core_us:8.1f} us "
          f"{core_us / base_us:6.2f}x")
    print(f"  onboard at 1 ms steps would use {onboard_us / 10:.0f} % of one core")


if __name__ == "__main__":
    main()

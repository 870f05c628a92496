"""Compile the numba kernels the suite uses, once, before pytest-xdist starts its workers.

On a fresh clone numba's cache is empty and each of the four workers would compile the same
kernels at the same moment (about 25 s of CPU each). `conftest.py` runs the two parts below in
parallel in the controlling process only; the workers then load the cache. A failure here is
only reported: the tests that use the kernel show the real error.

    python tests/warm_kernels.py engine|vehicle
"""

from __future__ import annotations

import math
import sys


def engine() -> None:
    """The paper loop (simulate, paper, the sweep's paper engine) and the cascade sweep kernel."""
    from quadsto_sitl.scenario import load_scenario, run_scenario
    from quadsto_sitl.sweep import cascade_kernel, paper_kernel
    sc = load_scenario("case3", ["sim.duration_s=0.01", "controller.compensation='eso'"])
    run_scenario(sc)
    paper_kernel.run_metrics(sc, 5.0, math.inf)
    cascade_kernel.run_metrics(sc, 5.0, math.inf)


def vehicle() -> None:
    """The vehicle's plant, telemetry and onboard autopilot, and the daemon's kernels
    (OffboardCore's and its lockstep lane's, as the daemon loads them at start)."""
    from quadsto_sitl.offboard.config import DaemonConfig
    from quadsto_sitl.offboard.shell import warm_up
    from quadsto_sitl.params import Airframe
    from vehicle.config import VehicleConfig
    from vehicle.runner import VehicleProcess
    VehicleProcess._warm_up(Airframe(), VehicleConfig(clock="lockstep"))
    warm_up(DaemonConfig())


PARTS = {"engine": engine, "vehicle": vehicle}

if __name__ == "__main__":
    PARTS[sys.argv[1]]()

"""Equivalence: the lockstep SITL flight and the offline mirror configured alike agree exactly.

Same plant and physics sub-steps (the vehicle's own VehicleCore), same control period and hold,
float32 telemetry, float32 controls, float32 scales, same OffboardCore. If the bridge (sockets,
MAVLink packing, the daemon's phases, the vehicle's loop) added any error of its own, the
metrics would differ. We ask for bit-identical ISE and IAE, far beyond the required rtol 1e-6.
"""

import pytest

from quadsto_sitl.cascade import CascadeConfig
from quadsto_sitl.params import load_airframe
from quadsto_sitl.sitl_mirror import MirrorSetup, run_mirror
from quadsto_sitl.trajectories import helix

from gcs_tools.sitl import fly_daemon

pytestmark = [pytest.mark.sitl, pytest.mark.slow]

AF = load_airframe()


def _digits(a: float, b: float) -> str:
    if a == b:
        return "identical"
    return f"rel diff {abs(a - b) / max(abs(a), abs(b)):.1e}"


# host: the vehicle as one of a multi-vehicle process's (quadsto-vehicle --instances, its loop)
@pytest.mark.parametrize("control_ms, physics_hz, sensors, extra, host", [
    (1, 4000, "partial", (), ()),
    (4, 1000, "full", ("--estimator", "measured", "--controller", "stc"), ()),
    (4, 4000, "partial", ("--observer", "explicit"), ()),
    (1, 4000, "partial", (), ("--instances", "1")),
])
def test_sitl_flight_equals_offline_mirror(control_ms, physics_hz, sensors, extra, host):
    duration = 15.0 if control_ms == 1 else 10.0
    doc, _, _, code = fly_daemon(("--control-ms", str(control_ms), "--physics-hz", str(physics_hz),
                                  "--sensors", sensors, *host),
                                 ("--duration-s", str(duration), *extra))
    assert code == 0 and doc["start_ms"] is not None
    # the daemon's lockstep lane flew (nearly) every step: the bits compared below are its own
    assert doc["lane_steps"] >= 0.95 * doc["steps"]
    cfg = CascadeConfig(estimator="measured" if "measured" in extra else "sto",
                        controller="stc" if "stc" in extra else "bsmc",
                        observer="explicit" if "explicit" in extra else "implicit")
    assert (doc["estimator"], doc["controller"], doc["observer"]) == \
        (cfg.estimator, cfg.controller, cfg.observer)
    mirror = run_mirror(AF, helix(), cfg, duration,
                        MirrorSetup(control_ms=control_ms, physics_hz=physics_hz, sensors=sensors,
                                    start_ms=doc["start_ms"]))
    assert mirror["steps"] == doc["steps"]
    print()
    for k in ("ise", "iae"):
        for s in doc[k]:
            print(f"{k} {s:5s} SITL {doc[k][s]:.15g} mirror {mirror[k][s]:.15g} "
                  f"({_digits(doc[k][s], mirror[k][s])})")
            assert doc[k][s] == pytest.approx(mirror[k][s], rel=1e-9, abs=0)
    assert doc["ise"] == mirror["ise"] and doc["iae"] == mirror["iae"]  # bit for bit
    assert doc["position_rms_m"] == mirror["position_rms_m"]

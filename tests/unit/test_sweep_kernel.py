"""The sweep's paper engine (the engine's loop without logs): simulate's numbers when plant == model, model error when not."""

import math

import numpy as np
import pytest

from quadsto_sitl.scenario import load_scenario, run_scenario
from quadsto_sitl.sweep import paper_kernel as pk
from quadsto_sitl.sweep.batch import metrics_row, run_one

SHORT = ["sim.duration_s=3.0"]


def _metrics(name, overrides, settle=1.0, diverge=math.inf):
    m, _ = pk.run_metrics(load_scenario(name, SHORT + overrides), settle, diverge)
    return m


@pytest.mark.parametrize("name, overrides", [
    ("case1", []), ("case2", []), ("case3", []), ("stc", []),
    ("case3", ["observer.kind='implicit'", "sim.control_every=10", "sim.float32_measurements=true"]),
    ("stc", ["sim.integrator='rk4'", "observer.kind='implicit'"]),
    ("case3", ["controller.compensation='sto'"]),
    ("case3", ["controller.compensation='eso'", "observer.kind='implicit'"]),
    ("case1", ["controller.compensation='eso'", "sim.control_every=4"]),
])
def test_plant_equal_to_model_gives_the_engine_bit_for_bit(name, overrides):
    sc = load_scenario(name, SHORT + overrides)
    ref = run_scenario(sc, settle_s=1.0)  # the same loop with logs, as simulate runs it
    m = _metrics(name, overrides, settle=1.0)
    assert np.array_equal(ref.sse_settled, m[pk.M.sse_settled:pk.M.sse_settled + 6])
    assert ref.n_settled == m[pk.M.settled_steps]
    assert ref.compensation_off_events == m[pk.M.comp_off]
    assert np.array_equal(ref.ise, m[pk.M.ise:pk.M.ise + 6])
    assert np.array_equal(ref.iae, m[pk.M.iae:pk.M.iae + 6])
    assert np.array_equal(ref.rms, np.sqrt(m[pk.M.sse:pk.M.sse + 6] / m[pk.M.steps]))
    # naming the model's own values as the plant's changes nothing either
    same = _metrics(name, overrides + ["plant.mass_kg=1.4", "plant.ixx_kgm2=0.0116"])
    assert np.array_equal(same, m)


def test_model_error_delay_lag_and_noise_each_change_the_run():
    nominal = _metrics("case3", [])
    variants = {k: _metrics("case3", [k]) for k in (
        "plant.mass_kg=1.6", "plant.izz_kgm2=0.03", "plant.delay_s=0.002",
        "plant.motor_time_constant_s=0.02", "sensor.noise_angle_rad=1e-4")}
    for k, m in variants.items():
        assert not np.array_equal(m[:pk.M.steps], nominal[:pk.M.steps]), k
    # 14 % heavier than modelled: the thrust is short by about 0.2 g, beyond kappa1 = 1
    heavy = variants["plant.mass_kg=1.6"]
    assert heavy[pk.M.iae + 5] > 5 * nominal[pk.M.iae + 5]
    # a yaw-inertia error acts only through the attitude channels
    assert abs(variants["plant.izz_kgm2=0.03"][pk.M.iae + 5] - nominal[pk.M.iae + 5]) < 1e-3


def test_sensor_noise_is_repeatable_per_seed():
    a = _metrics("case3", ["sensor.noise_position_m=0.001", "sensor.seed=5"])
    b = _metrics("case3", ["sensor.noise_position_m=0.001", "sensor.seed=5"])
    c = _metrics("case3", ["sensor.noise_position_m=0.001", "sensor.seed=6"])
    assert np.array_equal(a, b) and not np.array_equal(a, c)


def test_settled_metrics_saturation_and_divergence():
    row, _ = run_one("case3", SHORT, "paper", 1.0, 10.0)
    m = _metrics("case3", [], settle=1.0)
    n_settled = m[pk.M.settled_steps]
    assert n_settled == 20000  # t in [1, 3) at dt = 1e-4
    assert row["rms_settled_z"] == pytest.approx(math.sqrt(m[pk.M.sse_settled + 5] / n_settled), rel=0)
    assert row["rms_settled_max"] == max(row[f"rms_settled_{s}"] for s in ("phi", "theta", "psi", "x", "y", "z"))
    assert row["max_abs_err_y"] == pytest.approx(1.0, abs=1e-9)  # the helix starts 1 m away in y
    assert row["saturation_frac"] == 0.0 and not row["diverged"] and row["steps"] == 30000
    # an airframe whose rotors cannot give the paper's commands saturates
    sat, _ = run_one("case3", SHORT + ["airframe.max_rotor_thrust_n=3.6"], "paper", 1.0, 10.0)
    assert 0.0 < sat["saturation_frac"] < 1.0
    # half the modelled mass: the vehicle climbs away; the run stops at |error| > 2 m
    div, _ = run_one("case3", SHORT + ["plant.mass_kg=0.7"], "paper", 1.0, 2.0)
    assert div["diverged"] and div["steps"] < 30000
    assert div["max_abs_err_z"] <= 2.0


def test_metrics_row_has_every_named_metric():
    from quadsto_sitl.sweep.spec import METRICS
    row = metrics_row(np.zeros(pk.M.size))
    assert set(METRICS) <= set(row)
    assert math.isnan(row["rms_settled_x"])  # no settled sample: NaN, never a fake 0


def test_simulate_runs_a_plant_apart_from_its_model_with_logs():
    sc = load_scenario("case3", SHORT + ["plant.mass_kg=1.5", "plant.delay_s=0.001"])
    res = run_scenario(sc, settle_s=1.0)
    m = _metrics("case3", ["plant.mass_kg=1.5", "plant.delay_s=0.001"], settle=1.0)
    assert np.array_equal(res.iae, m[pk.M.iae:pk.M.iae + 6])
    assert np.array_equal(res.rms_settled(), np.sqrt(m[pk.M.sse_settled:pk.M.sse_settled + 6]
                                                     / m[pk.M.settled_steps]))
    assert res.x.shape == (3000, 12) and res.t[-1] == pytest.approx(2.999)


CASCADE = ["observer.kind='implicit'", "sim.dt=0.00025", "sim.control_every=4",
           "sim.float32_measurements=true", "sim.duration_s=8.0"]


def test_cascade_engine_flies_as_the_sitl_mirror():
    """The compiled cascade loop against the lockstep SITL's offline twin (vehicle and daemon
    per-step classes): same plant, same controller, metrics within 0.1 %."""
    from quadsto_sitl.sitl_mirror import MirrorSetup, run_mirror
    from quadsto_sitl.sweep.cascade_kernel import cascade_config

    row, _ = run_one("case2", CASCADE, "cascade", 5.0, 10.0)
    sc = load_scenario("case2", CASCADE)
    mir = run_mirror(sc.airframe, sc.trajectory, cascade_config(sc, 5.0), 8.0,
                     MirrorSetup(control_ms=1, physics_hz=4000, sensors="partial"))
    assert row["position_rms_settled_m"] == pytest.approx(mir["position_rms_m"], rel=1e-3)
    for s in ("phi", "theta", "psi", "x", "y", "z"):
        assert row[f"iae_{s}"] == pytest.approx(mir["iae"][s], rel=2e-3), s


def test_cascade_model_error_and_rotor_limits():
    nominal, _ = run_one("case3", CASCADE, "cascade", 5.0, 10.0)
    heavy, _ = run_one("case3", CASCADE + ["plant.mass_kg=1.8"], "cascade", 5.0, 10.0)
    weak, _ = run_one("case3", CASCADE + ["airframe.max_rotor_thrust_n=4.0"], "cascade", 5.0, 10.0)
    again, _ = run_one("case3", CASCADE, "cascade", 5.0, 10.0)
    assert again == nominal  # deterministic
    assert nominal["position_rms_settled_m"] < 0.05 and nominal["saturation_frac"] == 0.0
    assert heavy["rms_settled_z"] > 10 * nominal["rms_settled_z"]
    assert weak["saturation_frac"] > 0.0

"""The sweep's paper kernel: the engine's numbers when plant == model, and model error when not."""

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
    ref = run_scenario(sc, settle_s=1.0)  # the paper engine (engine.run_loop)
    m = _metrics(name, overrides, settle=1.0)
    assert np.array_equal(ref.sse_settled, m[pk.M_SSE_SETTLED:pk.M_SSE_SETTLED + 6])
    assert ref.n_settled == m[pk.M_SETTLED_STEPS]
    assert ref.compensation_off_events == m[pk.M_COMP_OFF]
    assert np.array_equal(ref.ise, m[pk.M_ISE:pk.M_ISE + 6])
    assert np.array_equal(ref.iae, m[pk.M_IAE:pk.M_IAE + 6])
    assert np.array_equal(ref.rms, np.sqrt(m[pk.M_SSE:pk.M_SSE + 6] / m[pk.M_STEPS]))
    # naming the model's own values as the plant's changes nothing either
    same = _metrics(name, overrides + ["plant.mass_kg=1.4", "plant.ixx_kgm2=0.0116"])
    assert np.array_equal(same, m)


def test_model_error_delay_lag_and_noise_each_change_the_run():
    nominal = _metrics("case3", [])
    variants = {k: _metrics("case3", [k]) for k in (
        "plant.mass_kg=1.6", "plant.izz_kgm2=0.03", "plant.delay_s=0.002",
        "plant.motor_time_constant_s=0.02", "sensor.noise_angle_rad=1e-4")}
    for k, m in variants.items():
        assert not np.array_equal(m[:pk.M_STEPS], nominal[:pk.M_STEPS]), k
    # 14 % heavier than modelled: the thrust is short by about 0.2 g, beyond kappa1 = 1
    heavy = variants["plant.mass_kg=1.6"]
    assert heavy[pk.M_IAE + 5] > 5 * nominal[pk.M_IAE + 5]
    # a yaw-inertia error acts only through the attitude channels
    assert abs(variants["plant.izz_kgm2=0.03"][pk.M_IAE + 5] - nominal[pk.M_IAE + 5]) < 1e-3


def test_sensor_noise_is_repeatable_per_seed():
    a = _metrics("case3", ["sensor.noise_position_m=0.001", "sensor.seed=5"])
    b = _metrics("case3", ["sensor.noise_position_m=0.001", "sensor.seed=5"])
    c = _metrics("case3", ["sensor.noise_position_m=0.001", "sensor.seed=6"])
    assert np.array_equal(a, b) and not np.array_equal(a, c)


def test_settled_metrics_saturation_and_divergence():
    row, _ = run_one("case3", SHORT, "paper", 1.0, 10.0)
    m = _metrics("case3", [], settle=1.0)
    n_settled = m[pk.M_SETTLED_STEPS]
    assert n_settled == 20000  # t in [1, 3) at dt = 1e-4
    assert row["rms_settled_z"] == pytest.approx(math.sqrt(m[pk.M_SSE_SETTLED + 5] / n_settled), rel=0)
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
    row = metrics_row(np.zeros(pk.N_METRICS))
    assert set(METRICS) <= set(row)
    assert math.isnan(row["rms_settled_x"])  # no settled sample: NaN, never a fake 0


def test_simulate_runs_a_plant_apart_from_its_model_with_logs():
    sc = load_scenario("case3", SHORT + ["plant.mass_kg=1.5", "plant.delay_s=0.001"])
    res = run_scenario(sc, settle_s=1.0)
    m = _metrics("case3", ["plant.mass_kg=1.5", "plant.delay_s=0.001"], settle=1.0)
    assert np.array_equal(res.iae, m[pk.M_IAE:pk.M_IAE + 6])
    assert np.array_equal(res.rms_settled(), np.sqrt(m[pk.M_SSE_SETTLED:pk.M_SSE_SETTLED + 6]
                                                     / m[pk.M_SETTLED_STEPS]))
    assert res.x.shape == (3000, 12) and res.t[-1] == pytest.approx(2.999)

"""Offline engine: integrators, zero-order hold, float32 measurements, disturbances."""

import numpy as np
import pytest

from quadsto_sitl.disturbances import case3_set
from quadsto_sitl.scenario import load_scenario, run_scenario


def _run(name="case2", *overrides):
    return run_scenario(load_scenario(name, list(overrides)))


def test_rk4_and_euler_agree_at_the_papers_step():
    e = _run("case1", "sim.duration_s=5.0")
    r = _run("case1", "sim.duration_s=5.0", "sim.integrator='rk4'")
    np.testing.assert_allclose(r.iae, e.iae, rtol=2e-3)


def test_zero_order_hold_changes_the_result_but_stays_close():
    a = _run("case1", "sim.duration_s=5.0")
    b = _run("case1", "sim.duration_s=5.0", "sim.control_every=10")
    assert not np.array_equal(a.iae, b.iae)
    np.testing.assert_allclose(b.iae[3:], a.iae[3:], rtol=0.05)


def test_float32_measurements_perturb_only_slightly():
    a = _run("case1", "sim.duration_s=3.0")
    b = _run("case1", "sim.duration_s=3.0", "sim.float32_measurements=true")
    assert not np.array_equal(a.iae, b.iae)
    np.testing.assert_allclose(b.iae, a.iae, rtol=1e-3, atol=1e-7)


def test_disturbance_increases_error_and_implicit_observer_runs():
    quiet = _run("case2", "sim.duration_s=5.0")
    noisy = _run("case3", "sim.duration_s=5.0")
    assert noisy.iae[5] > quiet.iae[5]
    imp = _run("case2", "sim.duration_s=5.0", "observer.kind='implicit'", "sim.dt=1e-3")
    assert np.all(np.isfinite(imp.iae)) and imp.iae[3] < 0.5


def test_logs_are_decimated_and_consistent():
    r = _run("case1", "sim.duration_s=1.0", "sim.log_every=100")
    assert r.t.shape == (100,) and r.x.shape == (100, 12) and r.r.shape == (100, 6)
    assert r.t[1] - r.t[0] == pytest.approx(0.01)
    assert r.steps == 10000


def test_same_run_twice_is_bit_identical():
    a, b = _run("case3", "sim.duration_s=2.0"), _run("case3", "sim.duration_s=2.0")
    assert np.array_equal(a.iae, b.iae) and np.array_equal(a.x, b.x)

"""The per-step scalar paths of quadsto_sitl.actuation give NumPy's bits (Hypothesis)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from quadsto_sitl.actuation import (ActuationScales, NonFiniteSetpoint, controls_from_wrench,
                                    wrench_from_controls)
from quadsto_sitl.frames import body_flu_from_frd, body_frd_from_flu

SCALES = ActuationScales(32.0, (2.5, 2.5, 0.4))
anyf = st.floats(allow_nan=False, allow_infinity=False, width=64)
near = st.floats(-3.0, 3.0)


def _reference_controls(thrust_n, torque_flu_nm, scales):
    """The NumPy formulation these functions had."""
    with np.errstate(over="ignore"):
        return _reference_controls_np(thrust_n, torque_flu_nm, scales)


def _reference_controls_np(thrust_n, torque_flu_nm, scales):
    t = np.asarray(torque_flu_nm, dtype=np.float64)
    frd = body_frd_from_flu(t)
    out = np.zeros(8)
    n = 0
    for i in range(3):
        v = frd[i] / scales.max_torque_nm[i]
        out[i] = min(max(v, -1.0), 1.0)
        n += v != out[i]
    v = thrust_n / scales.max_thrust_n
    out[3] = min(max(v, 0.0), 1.0)
    return out, n + (v != out[3])


def _reference_wrench(controls, scales):
    c = np.asarray(controls, dtype=np.float64)
    frd = np.zeros(3)
    n = 0
    for i in range(3):
        v = min(max(float(c[i]), -1.0), 1.0)
        n += v != c[i]
        frd[i] = v * scales.max_torque_nm[i]
    u = min(max(float(c[3]), 0.0), 1.0)
    return u * scales.max_thrust_n, body_flu_from_frd(frd), n + (u != c[3])


@settings(max_examples=400, deadline=None)
@given(st.one_of(anyf, near), st.lists(st.one_of(anyf, near, st.just(0.0), st.just(-0.0)),
                                        min_size=3, max_size=3))
def test_controls_from_wrench_bits(thrust, torque):
    got, n = controls_from_wrench(thrust, torque, SCALES)
    ref, rn = _reference_controls(thrust, torque, SCALES)
    assert got.tobytes() == ref.tobytes() and n == rn
    got2, _ = controls_from_wrench(thrust, np.array(torque), SCALES)  # ndarray slices too
    assert got2.tobytes() == ref.tobytes()


@settings(max_examples=400, deadline=None)
@given(st.lists(st.one_of(anyf, near, st.just(0.0), st.just(-0.0)), min_size=4, max_size=8))
def test_wrench_from_controls_bits(controls):
    w = wrench_from_controls(controls, SCALES)
    thrust, torque, n = _reference_wrench(controls, SCALES)
    assert np.float64(w.thrust_n).tobytes() == np.float64(thrust).tobytes()
    assert np.asarray(w.torque_flu_nm).tobytes() == torque.tobytes() and w.n_clamped == n
    v = wrench_from_controls(np.array(controls), SCALES)        # the NumPy path agrees
    assert v.thrust_n == w.thrust_n and v.torque_flu_nm.tobytes() == torque.tobytes()


@pytest.mark.parametrize("bad", [[0.0, float("nan"), 0.0, 0.5], (0.0, 0.0, 0.0, float("inf"))])
def test_non_finite_rejected_whole_with_the_index(bad):
    with pytest.raises(NonFiniteSetpoint, match="index"):
        wrench_from_controls(bad, SCALES)
    with pytest.raises(NonFiniteSetpoint):
        controls_from_wrench(float("nan"), [0.0, 0.0, 0.0], SCALES)
    with pytest.raises(NonFiniteSetpoint):
        controls_from_wrench(1.0, [0.0, float("inf"), 0.0], SCALES)


@pytest.mark.parametrize("bad", [[0.1, 0.2, 0.3], [[0.1, 0.2], [0.3, 0.4]]])
def test_wrong_shapes_are_value_errors(bad):
    with pytest.raises(ValueError, match="at least 4 controls"):
        wrench_from_controls(bad, SCALES)


def _reference_telemetry(core):
    """VehicleCore's measurement as it was computed element by element."""
    from quadsto_sitl import frames

    m = core.plant.measurement_array()
    roll, pitch, yaw = frames.euler_ned_from_paper(m[0], m[1], m[2])
    rates = frames.body_frd_from_flu(m[6:9])
    pos = frames.vec_ned_from_paper(m[9:12])
    vel = frames.vec_ned_from_paper(m[12:15])
    v = np.array([roll, pitch, yaw, *rates, *pos, *vel]) + 0.0
    if core._noisy:
        v = v + core._noise
        v[2] = frames.wrap_pi(v[2])
    if core.cfg.sensors == "partial":
        v[3:6] = np.nan
        v[9:12] = np.nan
    q = frames.quaternion_from_euler(v[0], v[1], v[2])
    f32 = [float(x) for x in v.astype(np.float32)]
    return tuple(f32[0:6]), tuple(f32[6:12]), tuple(float(x) for x in np.asarray(q, np.float32))


@pytest.mark.parametrize("sensors, noise", [("full", 0.0), ("partial", 0.0), ("full", 0.01)])
def test_vehicle_telemetry_bits_equal_the_elementwise_formula(sensors, noise):
    from quadsto_sitl.params import load_airframe
    from vehicle.core import CoreConfig, VehicleCore
    from vehicle.params_table import ParamTable, default_specs

    af = load_airframe(None)
    cfg = CoreConfig(control_ms=4, physics_hz=1000, sensors=sensors, noise_attitude_rad=noise,
                     noise_position_m=noise, initial_yaw_rad=3.1)
    core = VehicleCore(af, cfg, ParamTable(default_specs(af, 1, 4, 1000)))
    core.arm()
    rng = np.random.default_rng(1)
    for _ in range(300):  # climbing, rolling, yawing through +-pi: every sign and the wrap
        core.submit_setpoint([*rng.uniform(-0.3, 0.3, 3), rng.uniform(0.3, 0.7)])
        t = core.telemetry()
        att, ned, q = _reference_telemetry(core)
        assert np.array(t.attitude).tobytes() == np.array(att).tobytes()
        assert np.array(t.local_ned).tobytes() == np.array(ned).tobytes()
        assert np.array(t.quaternion).tobytes() == np.array(q).tobytes()
        core.step(None)


def _reference_rotor_power_w(thrusts, p):
    import math as m
    f = np.clip(np.nan_to_num(np.asarray(thrusts, dtype=float), nan=0.0), 0.0, None)
    area = m.pi * p.rotor_radius_m ** 2
    ideal = float(np.sum(f ** 1.5)) / m.sqrt(2.0 * p.air_density_kgpm3 * area)
    return ideal / (p.figure_of_merit * p.drive_efficiency) + p.avionics_w


@settings(max_examples=500, deadline=None)
@given(st.lists(st.floats(allow_nan=True, allow_infinity=True), min_size=4, max_size=4))
def test_rotor_power_matches_the_numpy_formulation(thrusts):
    import math as m

    from quadsto_sitl.battery import BatteryParams, rotor_power_w

    p = BatteryParams()
    with np.errstate(all="ignore"):
        got, ref = rotor_power_w(thrusts, p), _reference_rotor_power_w(thrusts, p)
    if m.isinf(ref) or m.isnan(ref):
        assert got == ref or (m.isnan(got) and m.isnan(ref))
    else:
        assert got == pytest.approx(ref, rel=1e-14, abs=0.0)

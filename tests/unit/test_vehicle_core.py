"""VehicleCore without sockets: the per-step contract the offline engine mirrors."""

from __future__ import annotations

import math

import numpy as np
import pytest

from quadsto_sitl.params import Airframe, ConfigError
from vehicle.core import (LANDED_IN_AIR, LANDED_ON_GROUND, MAV_STATE_ACTIVE, MAV_STATE_CRITICAL,
                          MAV_STATE_STANDBY, CoreConfig, SetpointStatus, VehicleCore)
from vehicle.params_table import FS_DISARM, ParamTable, default_specs

AF = Airframe()
HOVER = AF.hover_thrust_n / AF.max_thrust_n


def make(**kw) -> VehicleCore:
    cfg = CoreConfig(**kw)
    params = ParamTable(default_specs(AF, 1, cfg.control_ms, cfg.physics_hz))
    return VehicleCore(AF, cfg, params)


def test_config_validation():
    with pytest.raises(ConfigError):
        CoreConfig(control_ms=4, physics_hz=1100)  # 4.4 sub-steps
    with pytest.raises(ConfigError):
        CoreConfig(control_ms=4, physics_hz=100)  # slower than control
    with pytest.raises(ConfigError):
        CoreConfig(sensors="some")
    with pytest.raises(ConfigError):
        CoreConfig(noise_position_m=-1.0)
    assert CoreConfig(control_ms=4, physics_hz=1000).n_substeps == 4


def test_time_and_float32_telemetry():
    c = make(initial_altitude_m=3.0)
    t = c.telemetry()
    assert (t.time_boot_ms, t.time_usec) == (0, 0)
    assert t.local_ned[2] == -3.0
    c.arm()
    c.submit_setpoint([0.0, 0.0, 0.0, HOVER * 1.1])
    for _ in range(10):
        c.step()
    t = c.telemetry()
    assert t.time_boot_ms == 40 and t.time_usec == 40_000
    for v in t.attitude + t.local_ned + t.quaternion:
        assert float(np.float32(v)) == v  # exactly representable: what MAVLink carries
    assert t.local_ned[2] < -3.0  # climbing: NED z more negative


def test_setpoint_rules():
    c = make()
    assert c.submit_setpoint([0, 0, 0, 0.5])[0] is SetpointStatus.IGNORED_DISARMED
    c.arm()
    assert c.submit_setpoint([0, 0, 0, math.nan])[0] is SetpointStatus.NONFINITE
    assert c.command_thrust_n == 0.0  # rejected whole
    st, n = c.submit_setpoint([2.0, 0, 0, 0.5])
    assert st is SetpointStatus.CLAMPED and n == 1
    assert c.command_torque_nm[0] == pytest.approx(AF.max_torque_nm[0])
    assert c.command_thrust_n == pytest.approx(0.5 * AF.max_thrust_n)


def test_applied_controls_report_rotor_limits():
    c = make(initial_altitude_m=10.0)
    c.arm()
    c.submit_setpoint([1.0, 0.0, 0.0, HOVER])  # full roll torque at hover thrust: saturates
    c.step()
    applied = c.applied_controls
    f = c.plant.rotor_thrusts_n
    assert f[3] == 0.0  # rotor 4 floored at 0 N
    # What was really applied: the wrench of the clamped rotors, normalised like a setpoint.
    assert applied[3] == pytest.approx(f.sum() / AF.max_thrust_n) and applied[3] != HOVER
    assert applied[0] == pytest.approx(AF.arm_length_m * (f[1] - f[3]) / AF.max_torque_nm[0])
    assert 0.0 < applied[0] < 1.0


def test_failsafe_land_then_disarm_and_rearm():
    c = make(initial_altitude_m=2.0)
    c.arm()
    c.submit_setpoint([0, 0, 0, HOVER])
    events = []
    for _ in range(250):  # 1 s of held setpoint: exactly the timeout, no failsafe yet
        events += c.step()
    assert c.failsafe is None and c.system_status == MAV_STATE_ACTIVE
    events += c.step()
    assert c.failsafe == "land" and c.system_status == MAV_STATE_CRITICAL
    assert any("Failsafe" in t for _, t in events)
    assert c.submit_setpoint([0, 0, 0, 1.0])[0] is SetpointStatus.IGNORED_FAILSAFE
    for _ in range(2500):  # up to 10 s: descends at ~0.7 m/s, lands, disarms
        c.step()
        if not c.armed:
            break
    assert not c.armed and c.plant.on_ground and c.landed_state == LANDED_ON_GROUND
    assert c.system_status == MAV_STATE_CRITICAL  # until explicitly re-armed
    c.arm()
    assert c.failsafe is None and c.armed
    assert c.submit_setpoint([0, 0, 0, 0.0])[0] is SetpointStatus.ACCEPTED


def test_failsafe_disarm_action():
    c = make(initial_altitude_m=5.0)
    c.params.set("COM_OBL_RC_ACT", FS_DISARM)
    c.params.set("COM_OF_LOSS_T", 0.1)
    c.arm()
    c.submit_setpoint([0, 0, 0, HOVER])
    for _ in range(26):
        c.step()
    assert c.failsafe == "disarm" and not c.armed
    assert c.landed_state == LANDED_IN_AIR  # falls from there


def test_partial_sensors_nan_rates_and_velocity():
    c = make(sensors="partial")
    t = c.telemetry()
    assert all(math.isnan(v) for v in t.attitude[3:6] + t.local_ned[3:6])
    assert all(math.isfinite(v) for v in t.attitude[0:3] + t.local_ned[0:3])


def test_noise_is_seeded_and_deterministic():
    def run(seed):
        c = make(noise_seed=seed, noise_attitude_rad=0.01, noise_position_m=0.05)
        out = []
        for _ in range(20):
            out.append(c.telemetry())
            c.step()
        return out
    a, b, d = run(1), run(1), run(2)
    assert a == b and a != d
    assert any(t.local_ned[0] != 0.0 for t in a)


def test_disarmed_on_ground_stays_put_and_standby():
    c = make()
    for _ in range(100):
        c.step()
    assert c.telemetry().local_ned[2] == 0.0 and c.system_status == MAV_STATE_STANDBY


def _bits(t) -> tuple:
    """A Telemetry as the bytes of its doubles (NaN signs and -0.0 included)."""
    import struct
    vals = (*t.attitude, *t.local_ned, *t.quaternion)
    return (t.time_boot_ms, t.time_usec, len(t.attitude), len(t.local_ned), len(t.quaternion),
            struct.pack(f"<{len(vals)}d", *vals))


def _outcome(fn):
    try:
        return _bits(fn())
    except ValueError as exc:  # an infinite angle: math.cos refuses it either way
        return repr(exc)


def test_the_per_step_measurement_is_numpys_to_the_bit():
    """_measure (Python floats, every step) == _measure_numpy (the gathered-array form) on any
    state, with and without noise and velocities, including NaN, -0.0, huge values and yaw at
    the wrap."""
    from hypothesis import example, given, settings, strategies as st

    special = st.sampled_from([0.0, -0.0, math.pi, -math.pi, 3 * math.pi, 1e39, -1e39, 1e300,
                               math.inf, -math.inf, math.nan, -math.nan, 5e-324])
    x = st.one_of(st.floats(-10.0, 10.0), st.floats(allow_nan=True, allow_infinity=True), special)
    cores = [make(sensors=s, noise_attitude_rad=n, noise_rate_radps=n, noise_position_m=n,
                  noise_velocity_mps=n, noise_seed=3) for s in ("full", "partial") for n in (0.0, 0.1)]

    @settings(max_examples=500, deadline=None)
    @given(st.lists(x, min_size=15, max_size=15), st.integers(0, 3), st.booleans())
    @example([-0.0] * 15, 0, False)
    @example([-0.0] * 15, 2, False)
    @example([math.nan] * 15, 0, False)
    @example([-math.nan] * 15, 1, False)
    @example([0.1, -0.2, 3.0 * math.pi, 1e39, -1e39] * 3, 0, False)
    def check(meas, which, from_state):
        c = cores[which]
        if from_state:  # a plant state (the measurement computed from it)
            c.plant.x[0:13] = meas[0:13]
            c.plant.measurement_array = type(c.plant).measurement_array.__get__(c.plant)
        else:  # any measurement at all
            arr = np.array(meas)
            c.plant.measurement_array = lambda: arr
        c._begin_step()
        assert _outcome(c._measure) == _outcome(c._measure_numpy)
    with np.errstate(all="ignore"):
        check()

"""The battery discharge model (quadsto_sitl/battery.py)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from quadsto_sitl.battery import (Battery, BatteryParams, open_circuit_voltage_v, pack_current_a,
                                  rotor_power_w)
from quadsto_sitl.params import Airframe

HOVER_ROTOR_N = Airframe().mass_kg * Airframe().gravity_mps2 / 4


def test_hover_power_from_momentum_theory():
    p = BatteryParams()
    area = math.pi * p.rotor_radius_m ** 2
    ideal = 4 * HOVER_ROTOR_N ** 1.5 / math.sqrt(2 * p.air_density_kgpm3 * area)
    got = rotor_power_w([HOVER_ROTOR_N] * 4, p)
    assert got == pytest.approx(ideal / (0.6 * 0.8) + 5.0)
    assert 120 < got < 180  # ~150 W for the paper's 1.4 kg airframe
    assert rotor_power_w([0, 0, 0, 0], p) == 5.0
    assert rotor_power_w([math.nan, -3, 0, 0], p) == 5.0  # no thrust, no negative power
    # power grows as thrust^1.5: doubling all thrusts costs 2^1.5 times the rotor part
    assert rotor_power_w([2 * HOVER_ROTOR_N] * 4, p) - 5 == pytest.approx(2 ** 1.5 * (got - 5))


def test_current_solves_the_pack_equation():
    for power in (0.0, 10.0, 150.0, 1000.0):
        i = pack_current_a(power, 16.8, 0.02)
        assert (16.8 - 0.02 * i) * i == pytest.approx(power, abs=1e-9)
    assert pack_current_a(1e6, 16.8, 0.02) == pytest.approx(16.8 / 0.04)  # max-power point


def test_ocv_curve_bounds_and_monotone():
    p = BatteryParams()
    socs = np.linspace(-0.5, 1.5, 41)
    v = [open_circuit_voltage_v(s, p) for s in socs]
    assert v[0] == pytest.approx(p.empty_voltage_v) and v[-1] == pytest.approx(p.full_voltage_v)
    assert all(b >= a for a, b in zip(v, v[1:]))


def test_discharge_integrates_charge_and_energy():
    b = Battery()
    assert b.remaining_pct == 100 and b.voltage_v == pytest.approx(16.8)
    assert b.time_remaining_s == math.inf
    dt = 0.004
    for _ in range(2500):  # 10 s of hover
        b.step([HOVER_ROTOR_N] * 4, dt)
    assert b.current_a == pytest.approx(b.power_w / b.voltage_v)
    assert b.consumed_mah == pytest.approx(b.current_a * 10 / 3.6, rel=1e-3)
    assert b.energy_j == pytest.approx(b.power_w * 10, rel=1e-3)
    assert b.voltage_v < 16.8 - 0.02 * b.current_a + 1e-9  # sag under load
    # hover endurance at this current: 20-40 min for the default pack
    assert 20 * 60 < b.time_remaining_s < 40 * 60


def test_empty_pack_stays_at_zero():
    b = Battery(BatteryParams(capacity_mah=1.0))
    for _ in range(100):
        b.step([HOVER_ROTOR_N] * 4, 0.1)
    assert b.soc == 0.0 and b.remaining_pct == 0
    assert b.voltage_v == pytest.approx(BatteryParams().empty_voltage_v - 0.02 * b.current_a)


@pytest.mark.parametrize("kw", [{"cells": 0}, {"cells": 2.5}, {"capacity_mah": 0},
                                {"figure_of_merit": 1.5}, {"rotor_radius_m": math.nan},
                                {"avionics_w": -1}])
def test_bad_params_rejected(kw):
    with pytest.raises(ValueError):
        BatteryParams(**kw)


def test_the_per_step_interpolation_is_numpys_to_the_bit():
    from hypothesis import given, settings, strategies as st

    from quadsto_sitl.battery import CELL_OCV_V, SOC_POINTS, _interp

    edges = [float(p) for p in SOC_POINTS] + [float(np.nextafter(p, 2.0)) for p in SOC_POINTS[:-1]] \
        + [float(np.nextafter(p, -1.0)) for p in SOC_POINTS[1:]] + [5e-324]

    @settings(max_examples=2000, deadline=None)
    @given(st.one_of(st.floats(0.0, 1.0), st.sampled_from(edges)))
    def check(x):
        ref = np.interp(x, SOC_POINTS, CELL_OCV_V)
        assert np.float64(_interp(x)).tobytes() == np.float64(ref).tobytes()
    check()


def _rotor_power_as_written(thrusts, p):
    """rotor_power_w as it was written before its constants were computed once."""
    total = 0.0
    for v in thrusts.tolist():
        v = 0.0 if v != v else v
        total += max(v, 0.0) ** 1.5
    area = math.pi * p.rotor_radius_m ** 2
    ideal = total / math.sqrt(2.0 * p.air_density_kgpm3 * area)
    return ideal / (p.figure_of_merit * p.drive_efficiency) + p.avionics_w


def test_step_equals_the_public_functions_to_the_bit():
    """Battery.step (its constants computed once, the calls inlined) gives the bits of the
    formula as written with the module's functions, also after its params change."""
    rng = np.random.default_rng(3)
    b = Battery()
    ref = dict(consumed_mah=0.0, energy_j=0.0)
    for k in range(3000):
        if k == 1500:
            b.params = BatteryParams(cells=6, rotor_radius_m=0.1, avionics_w=2.0)
        p = b.params
        f = rng.uniform(0.0, 9.0, 4)
        if k % 97 == 0:
            f[k % 4] = np.nan
        b.step(f, 0.001)
        soc = max(0.0, 1.0 - ref["consumed_mah"] / p.capacity_mah)
        ocv = open_circuit_voltage_v(soc, p)
        power = _rotor_power_as_written(f, p)
        assert rotor_power_w(f, p) == power
        current = pack_current_a(power, ocv, p.internal_resistance_ohm)
        voltage = ocv - current * p.internal_resistance_ohm
        ref["consumed_mah"] += current * 0.001 / 3.6
        ref["energy_j"] += voltage * current * 0.001
        assert (b.power_w, b.current_a, b.voltage_v) == (power, current, voltage)
        assert (b.consumed_mah, b.energy_j) == (ref["consumed_mah"], ref["energy_j"])

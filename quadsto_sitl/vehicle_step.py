"""The vehicle's control step for a held wrench, compiled as one call (the lockstep hot path).

``held_step`` is what ``vehicle.core.VehicleCore`` does in Python with a setpoint it holds:
``RigidBodyPlant.set_command`` (the '+' mixer, rotors clamped), ``RigidBodyPlant.advance``
(n RK4 sub-steps, the zero disturbance rows or the rows of a disturbance table added to them)
and ``VehicleCore._measure`` without noise (paper -> NED/FRD, yaw wrapped, ``+ 0.0``, the
partial sensors' NaN, the quaternion of the Euler angles, float32). Every operation is the
Python code's, in its order, so the bits are the same (tests/unit/test_lockstep_fast.py
compares both on random states, NaN signs and -0.0 included). One detail: CPython computes
``a * -1.0`` with a multiply, which keeps a NaN's sign; compiled code may turn it into a
negation, which flips it, so `_times_minus_one` spells out what the multiply gives.
"""

from __future__ import annotations

import math

import numpy as np

from .kernel_cache import njit
from .kernel_util import quaternion_from_euler, wrap_pi  # frames', compiled
from .rigidbody import advance_rows, measure, mix, table_rows

N_MEASURED = 16  # roll pitch yaw p q r (FRD), x y z vx vy vz (NED), quaternion w x y z


@njit(cache=True)
def _times_minus_one(a):
    """``a * -1.0`` as CPython's float multiply gives it (a NaN comes back unchanged)."""
    if a != a:
        return a
    return -a


@njit(cache=True)
def measure_f32(x, meas, partial, out):
    """VehicleCore._measure of state x without noise, into out[0:16] (a float32 array: the
    values rounded as struct's 'f' rounds them): attitude (6), local NED (6), quaternion (4). ``meas`` is the plant's measurement scratch
    (RigidBodyPlant.measurement_array writes the same values there)."""
    measure(x, meas)
    m = meas
    v0 = m[0] + 0.0
    v1 = _times_minus_one(m[1]) + 0.0
    v2 = wrap_pi(_times_minus_one(m[2])) + 0.0
    if partial:
        v3 = v4 = v5 = v9 = v10 = v11 = np.nan
    else:
        v3 = m[6] + 0.0
        v4 = _times_minus_one(m[7]) + 0.0
        v5 = _times_minus_one(m[8]) + 0.0
        v9 = m[12] + 0.0
        v10 = _times_minus_one(m[13]) + 0.0
        v11 = _times_minus_one(m[14]) + 0.0
    v6 = m[9] + 0.0
    v7 = _times_minus_one(m[10]) + 0.0
    v8 = _times_minus_one(m[11]) + 0.0
    qw, qx, qy, qz = quaternion_from_euler(v0, v1, v2)
    out[0] = v0
    out[1] = v1
    out[2] = v2
    out[3] = v3
    out[4] = v4
    out[5] = v5
    out[6] = v6
    out[7] = v7
    out[8] = v8
    out[9] = v9
    out[10] = v10
    out[11] = v11
    out[12] = qw
    out[13] = qx
    out[14] = qy
    out[15] = qz


@njit(cache=True)
def held_step(thrust_n, tau_x, tau_y, tau_z, x, rotor_cmd, applied, prm, h, t0_s, rows, extra,
              table, work, meas, partial, out):
    """One control step of a held wrench, then the next step's measurement into ``out``.

    ``rows``: the plant's zero disturbance rows (n_substeps, 12); ``table``: a disturbance
    table (0 rows: none), evaluated into ``extra`` (same shape) at t0 + i h and added to the
    zero rows as RigidBodyPlant.advance does. Returns (rotors clamped, on the ground).
    """
    n_clamped = mix(thrust_n, tau_x, tau_y, tau_z, prm, rotor_cmd, applied)
    if table.shape[0] > 0:
        table_rows(table, t0_s, h, extra)
        for i in range(rows.shape[0]):
            for j in range(rows.shape[1]):
                extra[i, j] = rows[i, j] + extra[i, j]
        on_ground = advance_rows(x, rotor_cmd, prm, h, extra, work)
    else:
        on_ground = advance_rows(x, rotor_cmd, prm, h, rows, work)
    measure_f32(x, meas, partial, out)
    return n_clamped, on_ground


# Battery (quadsto_sitl.battery.Battery.step), compiled: B_* slots of the state/constants
# array. Python's max(a, b) / min(a, b) keep the first argument unless the second is larger /
# smaller, and bisect_right is spelled out, so NaN and -0.0 take the same branches.
B_CONSUMED_MAH, B_ENERGY_J, B_CURRENT_A, B_POWER_W, B_VOLTAGE_V = range(5)
B_CAPACITY_MAH, B_CELLS, B_RESISTANCE_OHM, B_ROOT_W, B_EFFICIENCY, B_AVIONICS_W, B_DT_S = \
    range(5, 12)
B_N_POINTS = 12  # then the n state-of-charge points and the n cell voltages (the OCV curve)
B_CURVE = 13
_FLOAT_MAX = float(np.finfo(np.float64).max)


@njit(cache=True)
def _py_max(a, b):
    return b if b > a else a


@njit(cache=True)
def _py_min(a, b):
    return b if b < a else a


@njit(cache=True)
def _ocv_interp(x, xp, fp):
    """battery._interp: np.interp's operations for one x."""
    lo, hi = 0, xp.shape[0]
    while lo < hi:  # bisect.bisect_right
        mid = (lo + hi) // 2
        if x < xp[mid]:
            hi = mid
        else:
            lo = mid + 1
    j = lo - 1
    if j >= xp.shape[0] - 1:
        return fp[fp.shape[0] - 1]
    if xp[j] == x:
        return fp[j]
    slope = (fp[j + 1] - fp[j]) / (xp[j + 1] - xp[j])
    return slope * (x - xp[j]) + fp[j]


@njit(cache=True)
def battery_step(b, rotor_thrust_n):
    """Battery.step(rotor_thrust_n, dt_s) on the state and constants in b (B_* slots)."""
    n = int(b[B_N_POINTS])
    xp, fp = b[B_CURVE:B_CURVE + n], b[B_CURVE + n:B_CURVE + 2 * n]
    soc = _py_max(0.0, 1.0 - b[B_CONSUMED_MAH] / b[B_CAPACITY_MAH])
    ocv = _ocv_interp(_py_min(_py_max(soc, 0.0), 1.0), xp, fp) * b[B_CELLS]
    total = 0.0
    for i in range(rotor_thrust_n.shape[0]):  # battery._power_w
        v = rotor_thrust_n[i]
        if v != v:
            v = 0.0
        elif v == np.inf:
            v = _FLOAT_MAX
        total += _py_max(v, 0.0) ** 1.5  # (an overflow gives inf, as Python's OverflowError)
    power = total / b[B_ROOT_W] / b[B_EFFICIENCY] + b[B_AVIONICS_W]
    r = b[B_RESISTANCE_OHM]
    disc = ocv * ocv - 4.0 * r * power  # battery.pack_current_a
    if disc <= 0.0:
        current = ocv / (2.0 * r)
    else:
        current = 2.0 * power / (ocv + math.sqrt(disc))
    voltage = ocv - current * r
    dt = b[B_DT_S]
    b[B_POWER_W] = power
    b[B_CURRENT_A] = current
    b[B_VOLTAGE_V] = voltage
    b[B_CONSUMED_MAH] += current * dt / 3.6
    b[B_ENERGY_J] += voltage * current * dt

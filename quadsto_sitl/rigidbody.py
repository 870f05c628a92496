"""Full nonlinear rigid-body quadrotor plant (paper frame: world NWU z-up, body FLU).

Used by the vehicle process and by the offline engine's SITL-alike mode, so both integrate the
same equations. State vector (``N_STATE`` = 17, float64)::

    [0:3]   position p (m, world)          [3:6]   velocity v (m/s, world)
    [6:10]  unit quaternion q body->world (w, x, y, z)
    [10:13] body rates w = (p, q, r) (rad/s, FLU)
    [13:17] rotor thrusts f1..f4 (N) -- a state only when the motor lag is on

Dynamics (thrust T = sum f along body +z, torques from the '+' mixer)::

    p' = v
    v' = R(q) e3 T/m - g e3 + d[3:6] + d[6:9]/m
    q' = 1/2 q (x) (0, w)
    w' = J^-1 (tau + d[9:12] - w x (J w + h_rotor)) + d[0:3]
    f' = (f_cmd - f)/tau_motor                    (tau_motor > 0; else f = f_cmd)

``d`` is the 12-vector of disturbances (INTERFACES.md / quadsto_sitl.disturbances): 0:3 angular
accelerations on roll, pitch, yaw (added to the body angular acceleration), 3:6 linear world
accelerations, 6:9 world force (N), 9:12 body torque (N m). The rotor gyroscopic momentum
h_rotor = J_r (-W1 + W2 - W3 + W4) e3 uses rotor speeds W_i = sqrt(f_i / k_thrust) (rotors 1, 3
spin clockwise seen from above, i.e. about -z).

Integration: classic RK4 per physics sub-step with the rotor command and the disturbance held
over the sub-step; the quaternion is renormalised after every sub-step. Ground contact (ground
plane z = 0, z up): after a sub-step that ends at z <= 0 moving down, the vehicle rests on the
ground: z = 0, velocity and body rates zero (friction: no sliding), roll and pitch levelled, yaw
kept. It lifts off as soon as the thrust exceeds its weight.
"""

from __future__ import annotations

import math
from typing import Callable, NamedTuple

import numpy as np
from .kernel_cache import njit

from .disturbance_table import evaluate as evaluate_disturbance
from .params import (Airframe, P_G, P_IXX, P_IYY, P_IZZ, P_L, P_M)

N_STATE = 17
I_POS, I_VEL, I_QUAT, I_RATE, I_ROTOR = 0, 3, 6, 10, 13

# Extra packed parameters appended after Airframe.as_array() (indices 0..11).
P_C, P_FMAX, P_TAU_M, P_JR, P_KT = 12, 13, 14, 15, 16
N_PARAM = 17

# Rotor thrust coefficient used only by the rotor gyroscopic term (N per (rad/s)^2):
# 3.4 N hover thrust per rotor -> ~580 rad/s. Not an Airframe field: the paper's
# Table 1 has no rotor data, and only this term needs it.
DEFAULT_THRUST_COEFF = 1.0e-5


def pack_params(airframe: Airframe, thrust_coeff: float = DEFAULT_THRUST_COEFF) -> np.ndarray:
    """Airframe.as_array() plus [c, f_max, tau_motor, J_rotor, k_thrust] for the kernels."""
    extra = np.array([airframe.yaw_moment_per_thrust_m, airframe.max_rotor_thrust_n,
                      airframe.motor_time_constant_s, airframe.rotor_inertia_kgm2,
                      thrust_coeff])
    return np.concatenate([airframe.as_array(), extra])


@njit(cache=True)
def mix(thrust_n, tau_x, tau_y, tau_z, prm, f_out, applied_out):
    """Rotor forces for a wrench ('+' layout), each clamped to [0, f_max].

    Writes f1..f4 to ``f_out`` and the wrench they really give (thrust, tau_x, tau_y, tau_z)
    to ``applied_out``. Returns the number of rotors that were clamped.
    """
    el = prm[P_L]
    c = prm[P_C]
    fmax = prm[P_FMAX]
    a = 0.25 * (thrust_n + tau_z / c)
    b = 0.25 * (thrust_n - tau_z / c)
    f_out[0] = a - 0.5 * tau_y / el
    f_out[2] = a + 0.5 * tau_y / el
    f_out[1] = b + 0.5 * tau_x / el
    f_out[3] = b - 0.5 * tau_x / el
    n_clamped = 0
    for i in range(4):
        fi = f_out[i]
        if not (fi >= 0.0):  # also catches NaN
            f_out[i] = 0.0
            n_clamped += 1
        elif fi > fmax:
            f_out[i] = fmax
            n_clamped += 1
    wrench_from_rotors(f_out, prm, applied_out)
    return n_clamped


@njit(cache=True)
def wrench_from_rotors(f, prm, out):
    """(thrust, tau_x, tau_y, tau_z) from four rotor forces, '+' layout, FLU."""
    el = prm[P_L]
    c = prm[P_C]
    out[0] = f[0] + f[1] + f[2] + f[3]
    out[1] = el * (f[1] - f[3])
    out[2] = el * (f[2] - f[0])
    out[3] = c * (f[0] + f[2] - f[1] - f[3])


@njit(cache=True)
def _deriv(x, fcmd, prm, d, dx):
    m = prm[P_M]
    g = prm[P_G]
    ixx = prm[P_IXX]
    iyy = prm[P_IYY]
    izz = prm[P_IZZ]
    el = prm[P_L]
    c = prm[P_C]
    tau_m = prm[P_TAU_M]
    jr = prm[P_JR]
    kt = prm[P_KT]
    if tau_m > 0.0:
        f0, f1, f2, f3 = x[13], x[14], x[15], x[16]
        dx[13] = (fcmd[0] - f0) / tau_m
        dx[14] = (fcmd[1] - f1) / tau_m
        dx[15] = (fcmd[2] - f2) / tau_m
        dx[16] = (fcmd[3] - f3) / tau_m
    else:
        f0, f1, f2, f3 = fcmd[0], fcmd[1], fcmd[2], fcmd[3]
        dx[13] = 0.0
        dx[14] = 0.0
        dx[15] = 0.0
        dx[16] = 0.0
    thrust = f0 + f1 + f2 + f3
    tx = el * (f1 - f3) + d[9]
    ty = el * (f2 - f0) + d[10]
    tz = c * (f0 + f2 - f1 - f3) + d[11]
    qw, qx, qy, qz = x[6], x[7], x[8], x[9]
    # Third column of R(q): body z axis in the world.
    r13 = 2.0 * (qx * qz + qw * qy)
    r23 = 2.0 * (qy * qz - qw * qx)
    r33 = 1.0 - 2.0 * (qx * qx + qy * qy)
    a = thrust / m
    dx[0] = x[3]
    dx[1] = x[4]
    dx[2] = x[5]
    dx[3] = r13 * a + d[3] + d[6] / m
    dx[4] = r23 * a + d[4] + d[7] / m
    dx[5] = r33 * a - g + d[5] + d[8] / m
    p, q, r = x[10], x[11], x[12]
    dx[6] = 0.5 * (-qx * p - qy * q - qz * r)
    dx[7] = 0.5 * (qw * p + qy * r - qz * q)
    dx[8] = 0.5 * (qw * q + qz * p - qx * r)
    dx[9] = 0.5 * (qw * r + qx * q - qy * p)
    hr = 0.0
    if jr > 0.0:
        hr = jr * (-math.sqrt(max(f0, 0.0) / kt) + math.sqrt(max(f1, 0.0) / kt)
                   - math.sqrt(max(f2, 0.0) / kt) + math.sqrt(max(f3, 0.0) / kt))
    hx = ixx * p
    hy = iyy * q
    hz = izz * r + hr
    # w x h
    cx = q * hz - r * hy
    cy = r * hx - p * hz
    cz = p * hy - q * hx
    dx[10] = (tx - cx) / ixx + d[0]
    dx[11] = (ty - cy) / iyy + d[1]
    dx[12] = (tz - cz) / izz + d[2]


@njit(cache=True)
def _ground(x):
    """Ground contact projection after a sub-step; returns True when resting on the ground."""
    if x[2] > 0.0 or (x[2] == 0.0 and x[5] > 0.0):
        return False
    if x[5] > 0.0:  # below ground but already moving up: put it on the ground, keep going
        x[2] = 0.0
        return False
    x[2] = 0.0
    x[3] = 0.0
    x[4] = 0.0
    x[5] = 0.0
    x[10] = 0.0
    x[11] = 0.0
    x[12] = 0.0
    # Level roll and pitch, keep yaw.
    qw, qx, qy, qz = x[6], x[7], x[8], x[9]
    psi = math.atan2(2.0 * (qw * qz + qx * qy), 1.0 - 2.0 * (qy * qy + qz * qz))
    x[6] = math.cos(0.5 * psi)
    x[7] = 0.0
    x[8] = 0.0
    x[9] = math.sin(0.5 * psi)
    return True


@njit(cache=True)
def rk4_step(x, fcmd, prm, d, h, work):
    """One RK4 step of length h with the rotor command and disturbance held; in place.

    ``work`` is a (5, N_STATE) scratch array. Returns True when on the ground afterwards.
    """
    k1 = work[0]
    k2 = work[1]
    k3 = work[2]
    k4 = work[3]
    xt = work[4]
    n = x.shape[0]
    resting = x[2] == 0.0 and x[3] == 0.0 and x[4] == 0.0 and x[5] == 0.0
    px, py = x[0], x[1]
    _deriv(x, fcmd, prm, d, k1)
    for i in range(n):
        xt[i] = x[i] + 0.5 * h * k1[i]
    _deriv(xt, fcmd, prm, d, k2)
    for i in range(n):
        xt[i] = x[i] + 0.5 * h * k2[i]
    _deriv(xt, fcmd, prm, d, k3)
    for i in range(n):
        xt[i] = x[i] + h * k3[i]
    _deriv(xt, fcmd, prm, d, k4)
    for i in range(n):
        x[i] += h / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i])
    nq = math.sqrt(x[6] * x[6] + x[7] * x[7] + x[8] * x[8] + x[9] * x[9])
    for i in range(6, 10):
        x[i] /= nq
    if prm[P_TAU_M] <= 0.0:
        for i in range(4):
            x[13 + i] = fcmd[i]
    on_ground = _ground(x)
    if on_ground and resting:  # static friction: a resting vehicle does not creep
        x[0] = px
        x[1] = py
    return on_ground


@njit(cache=True)
def advance_rows(x, fcmd, prm, h, dist_rows, work):
    """``dist_rows.shape[0]`` RK4 sub-steps of length h, row i = disturbance of sub-step i.

    Returns True when the vehicle rests on the ground at the end.
    """
    on_ground = False
    for i in range(dist_rows.shape[0]):
        on_ground = rk4_step(x, fcmd, prm, dist_rows[i], h, work)
    return on_ground


@njit(cache=True, error_model="numpy")  # gimbal lock gives inf rates, not an exception
def measure(x, out):
    """Paper-frame measurement of state x into out[0:15]:

    euler (phi, theta, psi), euler rates, body rates (p, q, r), position, velocity.
    """
    qw, qx, qy, qz = x[6], x[7], x[8], x[9]
    r31 = 2.0 * (qx * qz - qw * qy)
    r32 = 2.0 * (qy * qz + qw * qx)
    r33 = 1.0 - 2.0 * (qx * qx + qy * qy)
    r21 = 2.0 * (qx * qy + qw * qz)
    r11 = 1.0 - 2.0 * (qy * qy + qz * qz)
    s = -r31
    if s > 1.0:
        s = 1.0
    elif s < -1.0:
        s = -1.0
    theta = math.asin(s)
    phi = math.atan2(r32, r33)
    psi = math.atan2(r21, r11)
    p, q, r = x[10], x[11], x[12]
    sf, cf = math.sin(phi), math.cos(phi)
    ct, tt = math.cos(theta), math.tan(theta)
    out[0] = phi
    out[1] = theta
    out[2] = psi
    out[3] = p + sf * tt * q + cf * tt * r
    out[4] = cf * q - sf * r
    out[5] = (sf * q + cf * r) / ct
    out[6] = p
    out[7] = q
    out[8] = r
    for i in range(6):
        out[9 + i] = x[i]


@njit(cache=True)
def table_rows(table, t0_s, h_s, rows):
    """rows[i] = disturbance_table.evaluate(table, t0 + i h): the per-sub-step disturbance."""
    for i in range(rows.shape[0]):
        evaluate_disturbance(table, t0_s + i * h_s, rows[i])


class Measurement(NamedTuple):
    """Paper-frame measurement (float64 arrays of 3)."""

    euler_rad: np.ndarray
    euler_rates_radps: np.ndarray
    body_rates_radps: np.ndarray
    position_m: np.ndarray
    velocity_mps: np.ndarray
    quaternion: np.ndarray  # (w, x, y, z) body -> world


# A disturbance source: None, a 12-vector (constant), an (n_substeps, 12) array (one row per
# sub-step), or a callable f(t_s, out12) -> None. A DisturbanceSet.table goes in `table=`.
DisturbanceSource = None | np.ndarray | Callable[[float, np.ndarray], None]


class RigidBodyPlant:
    """The quadrotor plant: rotor mixing with limits, optional motor lag, ground, RK4.

    Parameters
    ----------
    airframe : Airframe
        Physical parameters.
    thrust_coeff : float
        Rotor thrust coefficient (N/(rad/s)^2), used only for the rotor gyroscopic term.
    """

    def __init__(self, airframe: Airframe, thrust_coeff: float = DEFAULT_THRUST_COEFF) -> None:
        self.airframe = airframe
        self.prm = pack_params(airframe, thrust_coeff)
        self.x = np.zeros(N_STATE)
        self.rotor_cmd_n = np.zeros(4)
        self.applied = np.zeros(4)  # thrust_n, tau_x, tau_y, tau_z (FLU) of the rotor command
        self.clamped_rotors = 0
        self.time_s = 0.0
        self.on_ground = False
        self._work = np.zeros((5, N_STATE))
        self._meas = np.zeros(15)
        self._zero_rows: dict[int, np.ndarray] = {}
        self.reset()

    def reset(self, position_m=(0.0, 0.0, 0.0), yaw_rad: float = 0.0,
              velocity_mps=(0.0, 0.0, 0.0), time_s: float = 0.0) -> None:
        """Put the vehicle at rest (level, given yaw) at a position; rotors off."""
        self.x[:] = 0.0
        self.x[0:3] = position_m
        self.x[3:6] = velocity_mps
        self.x[6] = math.cos(0.5 * yaw_rad)
        self.x[9] = math.sin(0.5 * yaw_rad)
        self.rotor_cmd_n[:] = 0.0
        self.applied[:] = 0.0
        self.clamped_rotors = 0
        self.time_s = float(time_s)
        self.on_ground = self.x[2] <= 0.0
        if self.x[2] < 0.0:
            self.x[2] = 0.0

    def set_command(self, thrust_n: float, torque_nm3) -> np.ndarray:
        """Mix (thrust, torque FLU) into clamped rotor forces; returns the applied wrench.

        The returned array is (thrust_n, tau_x, tau_y, tau_z) that the clamped rotor command
        really gives (with a motor lag the rotors reach it with the lag).
        """
        self.clamped_rotors = mix(float(thrust_n), float(torque_nm3[0]), float(torque_nm3[1]),
                                  float(torque_nm3[2]), self.prm, self.rotor_cmd_n, self.applied)
        return self.applied.copy()

    def set_rotors(self, rotor_n) -> np.ndarray:
        """Command the four rotor forces directly (clamped); returns the applied wrench."""
        f = np.clip(np.asarray(rotor_n, dtype=np.float64), 0.0, self.prm[P_FMAX])
        self.rotor_cmd_n[:] = np.nan_to_num(f, nan=0.0)
        wrench_from_rotors(self.rotor_cmd_n, self.prm, self.applied)
        return self.applied.copy()

    def disturbance_rows(self, n_substeps: int, h_s: float, t0_s: float,
                         disturbance: DisturbanceSource) -> np.ndarray:
        """The (n_substeps, 12) disturbance table, row i evaluated at t0 + i h."""
        if disturbance is None:
            rows = self._zero_rows.get(n_substeps)
            if rows is None:
                rows = self._zero_rows[n_substeps] = np.zeros((n_substeps, 12))
            return rows
        if callable(disturbance):
            rows = np.zeros((n_substeps, 12))
            for i in range(n_substeps):
                disturbance(t0_s + i * h_s, rows[i])
            return rows
        arr = np.asarray(disturbance, dtype=np.float64)
        if arr.shape == (12,):
            return np.broadcast_to(arr, (n_substeps, 12)).copy()
        if arr.shape == (n_substeps, 12):
            return arr
        raise ValueError(f"disturbance must be None, 12 values, ({n_substeps}, 12) rows, "
                         f"a disturbance table or a callable; got shape {arr.shape}")

    def advance(self, duration_s: float, n_substeps: int = 1,
                disturbance: DisturbanceSource = None, t0_s: float | None = None,
                table: np.ndarray | None = None) -> None:
        """Integrate ``duration_s`` in ``n_substeps`` RK4 steps with the command held.

        Sub-step i covers [t0 + i h, t0 + (i+1) h), h = duration_s / n_substeps, with the
        disturbance evaluated at its start. ``t0_s`` defaults to the plant's clock. ``table``
        (a DisturbanceSet.table) is evaluated with quadsto_sitl.disturbance_table.evaluate and
        added to ``disturbance``.
        """
        if n_substeps < 1 or not duration_s > 0.0:
            raise ValueError("advance needs duration_s > 0 and n_substeps >= 1")
        t0 = self.time_s if t0_s is None else float(t0_s)
        h = duration_s / n_substeps
        rows = self.disturbance_rows(n_substeps, h, t0, disturbance)
        if table is not None and table.shape[0] > 0:
            extra = np.zeros((n_substeps, 12))
            table_rows(table, t0, h, extra)
            rows = rows + extra
        self.on_ground = advance_rows(self.x, self.rotor_cmd_n, self.prm, h, rows, self._work)
        self.time_s = t0 + duration_s

    def measurement(self) -> Measurement:
        """Paper-frame measurement of the current state."""
        m = self._meas
        measure(self.x, m)
        return Measurement(m[0:3].copy(), m[3:6].copy(), m[6:9].copy(), m[9:12].copy(),
                           m[12:15].copy(), self.x[6:10].copy())

    def measurement_array(self) -> np.ndarray:
        """Same as measurement() packed as 15 floats (no copies of the sub-arrays)."""
        measure(self.x, self._meas)
        return self._meas

    @property
    def rotor_thrusts_n(self) -> np.ndarray:
        """Rotor forces acting now (the lagged state, or the command without lag)."""
        return self.x[13:17].copy() if self.prm[P_TAU_M] > 0.0 else self.rotor_cmd_n.copy()

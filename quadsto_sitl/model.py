"""The paper's reduced quadrotor model (eq. 19), signs restored as in shared/MODEL.md.

State X = [phi, dphi, theta, dtheta, psi, dpsi, x, dx, y, dy, z, dz] (the paper's x1..x12),
paper frame (z up). Input U = [u1, u2, u3, u4, ux, uy]: total thrust (N), roll, pitch, yaw
torque (N m) and the two virtual controls. In the paper's fully actuated reading (how its tables
were produced) ux, uy are applied directly; the physical thrust direction is used when
`ux`, `uy` are computed from the attitude instead (see `thrust_direction`).

d = [d_phi, d_theta, d_psi, d_x, d_y, d_z] are additive accelerations on the velocity states.
"""

from __future__ import annotations

import math

import numpy as np
from .kernel_cache import njit

from .params import P_A1, P_A2, P_A3, P_B1, P_B2, P_B3, P_G, P_M

N_STATE = 12
STATE_NAMES = ("phi", "theta", "psi", "x", "y", "z")


@njit(cache=True)
def thrust_direction(phi: float, theta: float, psi: float) -> tuple:
    """Physical (ux, uy) of eq. 19: the world-frame x, y components of the body z axis."""
    ux = math.sin(psi) * math.sin(phi) + math.cos(psi) * math.sin(theta) * math.cos(phi)
    uy = -math.cos(psi) * math.sin(phi) + math.sin(psi) * math.sin(theta) * math.cos(phi)
    return ux, uy


@njit(cache=True)
def known_accel(q, v, u, ap, out) -> None:
    """The modelled accelerations f(q, v, u) of the six channels (no disturbance).

    q: [phi, theta, psi, x, y, z], v: their rates, u: [u1, u2, u3, u4, ux, uy].
    Shared by the plant (true rates) and the observer (estimated rates).
    """
    dph, dth, dps = v[0], v[1], v[2]
    m = ap[P_M]
    out[0] = ap[P_A1] * dth * dps + dth * dps + ap[P_B1] * u[1]
    out[1] = ap[P_A2] * dph * dps - dph * dps + ap[P_B2] * u[2]
    out[2] = ap[P_A3] * dph * dth + dph * dth + ap[P_B3] * u[3]
    out[3] = u[4] * u[0] / m
    out[4] = u[5] * u[0] / m
    out[5] = math.cos(q[1]) * math.cos(q[0]) * u[0] / m - ap[P_G]


@njit(cache=True)
def reduced_rhs(x, u, d, ap, out) -> None:
    """dX/dt of eq. 19 for state X (paper order), input u and disturbance accelerations d."""
    q = np.empty(6)
    v = np.empty(6)
    for i in range(6):
        q[i] = x[2 * i]
        v[i] = x[2 * i + 1]
    acc = np.empty(6)
    known_accel(q, v, u, ap, acc)
    for i in range(6):
        out[2 * i] = v[i]
        out[2 * i + 1] = acc[i] + d[i]

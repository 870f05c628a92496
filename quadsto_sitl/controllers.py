"""Tracking laws: the paper's backstepping sliding-mode control (BSMC) and a conventional
super-twisting controller (STC, the paper's ref. [17]) for comparison.

Both are written per channel as a desired acceleration `acc` of the channel's double
integrator; `paper_inputs` turns the six accelerations into the paper's six inputs
[u1, u2, u3, u4, ux, uy] (sec. 4, signs restored in shared/MODEL.md). The cascade for a real,
underactuated vehicle (position -> attitude) reuses `bsmc_accel` (see cascade.py).

BSMC, per channel with e = r - q, de = dr - v_hat:
    s = de + gamma e,   acc = ddr + gamma de + kappa sign(s) + rho s
so that ds/dt = -kappa sign(s) - rho s on the nominal model.

STC, per channel with the same sliding variable s = de + c e:
    acc = ddr + c de + k1 sqrt|s| sign(s) + w,   dw/dt = k2 sign(s)
(the super-twisting algorithm as reaching law; continuous, no chattering of the input itself).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from .kernel_cache import njit

from .kernel_util import sign
from .params import P_A1, P_A2, P_A3, P_B1, P_B2, P_B3, P_G, P_M, ConfigError

BSMC, STC = 0, 1
CONTROLLERS = {"bsmc": BSMC, "stc": STC}


@dataclass(frozen=True)
class BsmcGains:
    """Section 5.1 uses kappa1 = rho1 = gamma1 = 1 on every channel."""

    kappa1: float = 1.0
    rho1: float = 1.0
    gamma1: float = 1.0

    def __post_init__(self) -> None:
        for k in ("kappa1", "rho1", "gamma1"):
            v = getattr(self, k)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0):
                raise ConfigError(f"controller.{k} must be a finite number >= 0, got {v!r}")


@dataclass(frozen=True)
class StcGains:
    """Super-twisting gains; k1 = 1.5 sqrt(L), k2 = 1.1 L is the usual rule for a bound L."""

    c: float = 1.0
    k1: float = 1.5
    k2: float = 1.1

    def __post_init__(self) -> None:
        for k in ("c", "k1", "k2"):
            v = getattr(self, k)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0):
                raise ConfigError(f"controller.stc_{k} must be a finite number >= 0, got {v!r}")


def gains_table(rows) -> np.ndarray:
    """(6, 3) per-channel gains in the order the compiled laws take them.

    rows: six BsmcGains (-> gamma1, kappa1, rho1) or six StcGains (-> c, k1, k2), channels
    [phi theta psi x y z]. The one place that order is written.
    """
    g = np.empty((6, 3))
    for i, b in enumerate(rows):
        g[i] = (b.gamma1, b.kappa1, b.rho1) if isinstance(b, BsmcGains) else (b.c, b.k1, b.k2)
    return g


@njit(cache=True)
def bsmc_accel(e: float, de: float, ddr: float, gamma: float, kappa: float, rho: float) -> float:
    """BSMC desired acceleration of one channel."""
    s = de + gamma * e
    return ddr + gamma * de + kappa * sign(s) + rho * s


@njit(cache=True)
def stc_accel(e: float, de: float, ddr: float, c: float, k1: float, k2: float,
              w: np.ndarray, i: int, h: float) -> float:
    """STC desired acceleration of channel i; advances its integral state w[i] by step h."""
    s = de + c * e
    sg = sign(s)
    acc = ddr + c * de + k1 * math.sqrt(abs(s)) * sg + w[i]
    w[i] += h * k2 * sg
    return acc


@njit(cache=True)
def paper_inputs(q, v, acc, ap, u) -> None:
    """Inputs [u1, u2, u3, u4, ux, uy] that give the six desired accelerations on eq. 19.

    q: measured [phi theta psi x y z]; v: the rates used for the Coriolis terms (measured or
    STO estimates); acc: desired accelerations. u1 divides by cos(theta)cos(phi).
    """
    dph, dth, dps = v[0], v[1], v[2]
    u[1] = (acc[0] - ap[P_A1] * dth * dps - dth * dps) / ap[P_B1]
    u[2] = (acc[1] - ap[P_A2] * dph * dps + dph * dps) / ap[P_B2]
    u[3] = (acc[2] - ap[P_A3] * dph * dth - dph * dth) / ap[P_B3]
    u[0] = ap[P_M] * (acc[5] + ap[P_G]) / (math.cos(q[1]) * math.cos(q[0]))
    u[4] = ap[P_M] * acc[3] / u[0]
    u[5] = ap[P_M] * acc[4] / u[0]

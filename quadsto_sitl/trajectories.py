"""Reference trajectories: r(t), dr/dt, d2r/dt2 for the six channels [phi theta psi x y z].

Each trajectory is a kind code and a parameter vector evaluated by one compiled function, so
the offline engine's compiled loop, the offboard daemon and the plots share one definition.
The paper's scenario (sec. 5.1) is `helix()`: attitude sinusoids plus x = sin t, y = cos t,
z = 0.1 t. In cascade mode only the yaw and position references are used (roll and pitch
references come from the position loop).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from .kernel_cache import njit

HELIX, HOVER, FIGURE8 = 0, 1, 2
KINDS = {"helix": HELIX, "hover": HOVER, "figure8": FIGURE8}
SEGMENT = 3  # quadsto_sitl.reference.Segment: [t0, T, 4 x 6 quintic coefficients, 4 rates]
N_SEGMENT_P = 30

# Parameter vector layout.
(T_AMP_PHI, T_W_PHI, T_AMP_THETA, T_W_THETA, T_AMP_PSI, T_W_PSI,
 T_RADIUS, T_W_XY, T_CLIMB, T_X0, T_Y0, T_Z0) = range(12)


@dataclass(frozen=True)
class Trajectory:
    """A reference: `kind` in helix|hover|figure8 and its parameters (SI units, rad)."""

    kind: str = "helix"
    roll_amplitude_rad: float = 0.1
    roll_omega_rad_s: float = 0.4
    pitch_amplitude_rad: float = 0.05
    pitch_omega_rad_s: float = 0.4
    yaw_amplitude_rad: float = math.pi / 6
    yaw_omega_rad_s: float = 0.6
    radius_m: float = 1.0
    omega_rad_s: float = 1.0
    climb_rate_mps: float = 0.1
    center_m: tuple = field(default=(0.0, 0.0, 0.0))

    def __post_init__(self) -> None:
        if self.kind not in KINDS:
            raise ValueError(f"unknown trajectory kind {self.kind!r}; known: {', '.join(KINDS)}")

    @property
    def code(self) -> int:
        return KINDS[self.kind]

    def as_array(self) -> np.ndarray:
        c = tuple(float(v) for v in self.center_m)
        return np.array([self.roll_amplitude_rad, self.roll_omega_rad_s, self.pitch_amplitude_rad,
                         self.pitch_omega_rad_s, self.yaw_amplitude_rad, self.yaw_omega_rad_s,
                         self.radius_m, self.omega_rad_s, self.climb_rate_mps, c[0], c[1], c[2]])

    @classmethod
    def hold(cls, position_m, climb_rate_mps: float = 0.0) -> "Trajectory":
        """Hold `position_m` (x, y, z, paper frame), level, yaw 0, climbing at `climb_rate_mps`.

        A helix of zero radius and zero attitude amplitudes: the vertical line z0 + climb t.
        """
        return cls("helix", **_LEVEL, radius_m=0.0, omega_rad_s=0.0,
                   climb_rate_mps=float(climb_rate_mps), center_m=tuple(float(v) for v in position_m))

    def evaluate(self, t_s: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        r, dr, ddr = np.empty(6), np.empty(6), np.empty(6)
        reference(self.code, self.as_array(), float(t_s), r, dr, ddr)
        return r, dr, ddr


def helix() -> Trajectory:
    """The paper's scenario (sec. 5.1)."""
    return Trajectory("helix")


_LEVEL = dict(roll_amplitude_rad=0.0, roll_omega_rad_s=0.0, pitch_amplitude_rad=0.0,
              pitch_omega_rad_s=0.0, yaw_amplitude_rad=0.0, yaw_omega_rad_s=0.0)


def hover(position_m=(0.0, 0.0, 1.0)) -> Trajectory:
    """Hold `position_m` level with yaw 0."""
    return Trajectory("hover", **_LEVEL, radius_m=0.0, omega_rad_s=0.0, climb_rate_mps=0.0,
                      center_m=tuple(position_m))


def figure8(radius_m: float = 1.0, omega_rad_s: float = 0.5, altitude_m: float = 1.0) -> Trajectory:
    return Trajectory("figure8", **_LEVEL, radius_m=radius_m, omega_rad_s=omega_rad_s,
                      climb_rate_mps=0.0, center_m=(0.0, 0.0, altitude_m))


def by_name(kind: str) -> Trajectory:
    """The default trajectory of a kind in KINDS (what the daemon and the report fly)."""
    return {"helix": helix, "hover": hover, "figure8": figure8}[kind]()


@njit(cache=True)
def _sin3(a, w, t):
    s, c = math.sin(w * t), math.cos(w * t)
    return a * s, a * w * c, -a * w * w * s


@njit(cache=True)
def _segment(p, t, r, dr, ddr) -> None:
    """A reference.Segment: quintics in tau = t - t0 for [psi x y z], then constant rates."""
    tau = t - p[0]
    if tau < 0.0:
        tau = 0.0
    big_t = p[1]
    extra = 0.0
    if tau > big_t:
        extra = tau - big_t
        tau = big_t
    for j in range(2):
        r[j], dr[j], ddr[j] = 0.0, 0.0, 0.0
    for ch in range(4):
        b = 2 + 6 * ch
        c0, c1, c2, c3, c4, c5 = p[b], p[b + 1], p[b + 2], p[b + 3], p[b + 4], p[b + 5]
        pos = c0 + tau * (c1 + tau * (c2 + tau * (c3 + tau * (c4 + tau * c5))))
        vel = c1 + tau * (2.0 * c2 + tau * (3.0 * c3 + tau * (4.0 * c4 + tau * 5.0 * c5)))
        acc = 2.0 * c2 + tau * (6.0 * c3 + tau * (12.0 * c4 + tau * 20.0 * c5))
        if extra > 0.0:
            vf = p[26 + ch]
            pos += vf * extra
            vel = vf
            acc = 0.0
        r[2 + ch], dr[2 + ch], ddr[2 + ch] = pos, vel, acc


@njit(cache=True)
def reference(kind, p, t, r, dr, ddr) -> None:
    """Fill r, dr, ddr (length 6, channels phi theta psi x y z) at time t."""
    if kind == SEGMENT:
        _segment(p, t, r, dr, ddr)
        return
    r[0], dr[0], ddr[0] = _sin3(p[T_AMP_PHI], p[T_W_PHI], t)
    # theta_d = A cos(w t)
    w = p[T_W_THETA]
    a = p[T_AMP_THETA]
    r[1], dr[1], ddr[1] = a * math.cos(w * t), -a * w * math.sin(w * t), -a * w * w * math.cos(w * t)
    r[2], dr[2], ddr[2] = _sin3(p[T_AMP_PSI], p[T_W_PSI], t)
    rad, w = p[T_RADIUS], p[T_W_XY]
    if kind == HELIX:
        r[3], dr[3], ddr[3] = _sin3(rad, w, t)
        r[4], dr[4], ddr[4] = rad * math.cos(w * t), -rad * w * math.sin(w * t), -rad * w * w * math.cos(w * t)
        r[5], dr[5], ddr[5] = p[T_CLIMB] * t, p[T_CLIMB], 0.0
    elif kind == FIGURE8:
        r[3], dr[3], ddr[3] = _sin3(rad, w, t)
        r[4], dr[4], ddr[4] = _sin3(0.5 * rad, 2.0 * w, t)
        r[5], dr[5], ddr[5] = p[T_CLIMB] * t, p[T_CLIMB], 0.0
    else:  # HOVER
        for i in range(3, 6):
            r[i], dr[i], ddr[i] = 0.0, 0.0, 0.0
    r[3] += p[T_X0]
    r[4] += p[T_Y0]
    r[5] += p[T_Z0]

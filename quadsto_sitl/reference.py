"""Smooth references to a target: speed- and acceleration-limited quintic segments.

A `Segment` moves the four flat outputs [psi x y z] (paper frame, rad and m) from a start state
(value, rate, acceleration per channel, at trajectory time t0) to a goal in `duration_s`, each
channel a quintic in tau = t - t0, and then continues at a constant final rate (zero for a
position goal, the commanded velocity for a velocity goal). Position, velocity and acceleration
are continuous across re-planning as long as each segment starts from the previous segment's
state at the switch time (`plan` does that when given `previous`). Roll and pitch references
are zero: in cascade mode they come from the position loop.

`plan` picks the shortest duration (in steps of 10 %) for which the whole segment respects the
`Limits` (horizontal speed and acceleration as vector norms, climb and descent speeds, vertical
acceleration, yaw rate), checked on 64 samples. The compiled evaluation is
trajectories.reference (kind SEGMENT), so the offboard daemon, the vehicle's onboard autopilot
and the offline engine evaluate one definition.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .params import ConfigError
from .trajectories import N_SEGMENT_P, SEGMENT, reference

N_SAMPLES = 64
MIN_DURATION_S = 0.2
MAX_TRIES = 90  # 1.1 ** 90 ~ 5000: any start state within reason fits


@dataclass(frozen=True)
class Limits:
    """Speed and acceleration limits of the references (PX4's MPC_* meaning)."""

    horizontal_mps: float = 5.0
    up_mps: float = 3.0
    down_mps: float = 1.5
    horizontal_mps2: float = 3.0
    vertical_mps2: float = 4.0
    yaw_rate_radps: float = math.radians(45.0)

    def __post_init__(self) -> None:
        for name, v in vars(self).items():
            if not (math.isfinite(v) and v > 0):
                raise ConfigError(f"reference limit {name} must be finite and > 0, got {v!r}")

    def with_horizontal_speed(self, speed_mps: float) -> Limits:
        """The same limits with another horizontal speed (ignored unless finite and > 0)."""
        if not (math.isfinite(speed_mps) and speed_mps > 0):
            return self
        return Limits(speed_mps, self.up_mps, self.down_mps, self.horizontal_mps2,
                      self.vertical_mps2, self.yaw_rate_radps)


@dataclass(frozen=True)
class Segment:
    """One planned reference segment (see the module docstring). Duck-types Trajectory."""

    t0_s: float
    duration_s: float
    coeffs: tuple           # 4 channels (psi x y z) x 6 quintic coefficients, in tau
    final_rate: tuple       # 4 rates after the segment

    kind = "segment"
    code = SEGMENT

    def as_array(self) -> np.ndarray:
        p = np.zeros(N_SEGMENT_P)
        p[0], p[1] = self.t0_s, self.duration_s
        p[2:26] = np.asarray(self.coeffs, dtype=np.float64).reshape(24)
        p[26:30] = self.final_rate
        return p

    def evaluate(self, t_s: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        r, dr, ddr = np.empty(6), np.empty(6), np.empty(6)
        reference(SEGMENT, self.as_array(), float(t_s), r, dr, ddr)
        return r, dr, ddr

    @property
    def end_s(self) -> float:
        return self.t0_s + self.duration_s

    def goal(self) -> np.ndarray:
        """[psi x y z] at the end of the segment."""
        r, _, _ = self.evaluate(self.end_s)
        return r[2:6].copy()


def hold(t0_s: float, psi_xyz) -> Segment:
    """Stay at [psi x y z] from t0 on."""
    c = np.zeros((4, 6))
    c[:, 0] = np.asarray(psi_xyz, dtype=np.float64)
    return Segment(float(t0_s), 0.0, tuple(map(tuple, c)), (0.0, 0.0, 0.0, 0.0))


def _quintic(p0, v0, a0, p1, v1, T):
    """Coefficients (n, 6) of the quintic from (p0, v0, a0) at 0 to (p1, v1, 0) at T."""
    h = p1 - (p0 + v0 * T + 0.5 * a0 * T * T)
    dv = v1 - (v0 + a0 * T)
    da = -a0
    c = np.zeros((len(p0), 6))
    c[:, 0], c[:, 1], c[:, 2] = p0, v0, 0.5 * a0
    c[:, 3] = (10 * h - 4 * dv * T + 0.5 * da * T * T) / T ** 3
    c[:, 4] = (-15 * h + 7 * dv * T - da * T * T) / T ** 4
    c[:, 5] = (6 * h - 3 * dv * T + 0.5 * da * T * T) / T ** 5
    return c


def _within(c: np.ndarray, T: float, lim: Limits) -> bool:
    tau = np.linspace(0.0, T, N_SAMPLES)
    powers = np.vstack([tau ** k for k in range(6)])            # (6, N)
    d1 = np.array([0, 1, 2, 3, 4, 5])[:, None] * np.vstack([np.zeros_like(tau), powers[:5]])
    d2 = np.array([0, 0, 2, 6, 12, 20])[:, None] * np.vstack([np.zeros((2, N_SAMPLES)),
                                                               powers[:4]])
    vel = c @ d1                                                 # (4, N)
    acc = c @ d2
    tol = 1.0 + 1e-6
    return bool(np.all(np.hypot(vel[1], vel[2]) <= lim.horizontal_mps * tol)
                and np.all(vel[3] <= lim.up_mps * tol) and np.all(-vel[3] <= lim.down_mps * tol)
                and np.all(np.hypot(acc[1], acc[2]) <= lim.horizontal_mps2 * tol)
                and np.all(np.abs(acc[3]) <= lim.vertical_mps2 * tol)
                and np.all(np.abs(vel[0]) <= lim.yaw_rate_radps * tol))


def _start_state(previous, t0_s: float, start) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    if previous is not None:
        r, dr, ddr = previous.evaluate(t0_s)
        return r[2:6].copy(), dr[2:6].copy(), ddr[2:6].copy()
    p, v = (np.asarray(x, dtype=np.float64) for x in start)
    return p.copy(), np.nan_to_num(v), np.zeros(4)


def plan(t0_s: float, limits: Limits, *, previous=None, start=None, position=None,
         velocity=None) -> Segment:
    """A segment from the state at t0 to a position goal or to a constant velocity.

    Parameters
    ----------
    t0_s : trajectory time the segment starts at.
    limits : Limits.
    previous : the segment flown until now (start state = its state at t0), or
    start : ([psi x y z], [rates]) measured, when there is no previous segment.
    position : goal [psi x y z]; a NaN channel keeps its start value (psi unwrapped near it).
    velocity : goal rates [psi x y z] (clamped to the limits); exactly one of the two goals.
    """
    if (position is None) == (velocity is None):
        raise ValueError("plan needs exactly one of position and velocity")
    p0, v0, a0 = _start_state(previous, t0_s, start)
    if position is not None:
        goal = np.where(np.isnan(np.asarray(position, dtype=np.float64)), p0, position)
        goal[0] = p0[0] + math.remainder(goal[0] - p0[0], 2 * math.pi)
        v1 = np.zeros(4)
        dist = np.abs(goal - p0)
        hd = math.hypot(dist[1], dist[2])
        T = max(1.875 * hd / limits.horizontal_mps, math.sqrt(5.8 * hd / limits.horizontal_mps2),
                1.875 * dist[3] / limits.up_mps, math.sqrt(5.8 * dist[3] / limits.vertical_mps2),
                1.875 * dist[0] / limits.yaw_rate_radps, MIN_DURATION_S)
    else:
        v1 = np.nan_to_num(np.asarray(velocity, dtype=np.float64))
        hn = math.hypot(v1[1], v1[2])
        if hn > limits.horizontal_mps:
            v1[1:3] *= limits.horizontal_mps / hn
        v1[3] = min(max(v1[3], -limits.down_mps), limits.up_mps)
        v1[0] = min(max(v1[0], -limits.yaw_rate_radps), limits.yaw_rate_radps)
        dv = np.abs(v1 - v0)
        T = max(1.875 * math.hypot(dv[1], dv[2]) / limits.horizontal_mps2,
                1.875 * dv[3] / limits.vertical_mps2, MIN_DURATION_S)
        goal = None
    for _ in range(MAX_TRIES):
        p1 = goal if goal is not None else p0 + 0.5 * (v0 + v1) * T + a0 * T * T / 12.0
        c = _quintic(p0, v0, a0, p1, v1, T)
        if _within(c, T, limits):
            break
        T *= 1.1
    return Segment(float(t0_s), float(T), tuple(map(tuple, c)), tuple(float(x) for x in v1))

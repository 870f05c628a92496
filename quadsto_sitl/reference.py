"""Smooth references to a target: speed- and acceleration-limited quintic segments.

A `Segment` moves the four flat outputs [psi x y z] (paper frame, rad and m) from a start state
(value, rate, acceleration per channel, at trajectory time t0) to a goal in `duration_s`, each
channel a quintic in tau = t - t0, and then continues at a constant final rate (zero for a
position goal, the commanded velocity for a velocity goal). Position, velocity and acceleration
are continuous across re-planning as long as each segment starts from the previous segment's
state at the switch time (`plan` does that when given `previous`). Roll and pitch references
are zero: in cascade mode they come from the position loop.

`plan` returns a `Path`: one segment, or a few flown one after the other, each starting in
the state the previous one ends in. Each picks the shortest duration (in steps of 10 %) for
which it respects the `Limits` (horizontal speed and acceleration as vector norms, climb and
descent speeds, vertical acceleration, yaw rate), checked on 64 samples; a start beyond the
limits (a measured state after attitude or actuator setpoints) is held to its own speeds and
accelerations and brought back within. When one quintic cannot do it (moving away from a
position goal; still accelerating at the switch) the path brakes first (to rest, or to zero
acceleration), then goes; a duration is never taken that breaks the limits (it used to be, after
the tries ran out: the issue 20 flyaway). The compiled evaluation is trajectories.reference
(kind SEGMENT), so the offboard daemon, the vehicle's onboard autopilot and the offline engine
evaluate one definition; the vehicle's autopilot is the only user of `plan`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .params import ConfigError
from .trajectories import N_SEGMENT_P, SEGMENT, reference

N_SAMPLES = 64
MIN_DURATION_S = 0.2
MAX_TRIES = 90  # 1.1 ** 90 ~ 5000: from rest or a settled start, any goal fits
SETTLE_TRIES = 10  # 0.2 s / 2^9: the start acceleration's overshoot then is ~0
TOL = 1e-6      # relative excess _violation lets through (float rounding at a bound)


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


@dataclass(frozen=True)
class Path:
    """Segments flown one after the other, each starting at the previous one's end in its
    state (so position, velocity and acceleration are continuous): what `plan` returns.
    Duck-types a Segment for evaluation; a controller flies `at(t)`, switching at each end."""

    segments: tuple

    @property
    def t0_s(self) -> float:
        return self.segments[0].t0_s

    @property
    def end_s(self) -> float:
        return self.segments[-1].end_s

    @property
    def final_rate(self) -> tuple:
        return self.segments[-1].final_rate

    def at(self, t_s: float) -> Segment:
        """The segment in force at t_s (the first one before it starts)."""
        for seg in reversed(self.segments):
            if t_s >= seg.t0_s:
                return seg
        return self.segments[0]

    def evaluate(self, t_s: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        return self.at(t_s).evaluate(t_s)

    def goal(self) -> np.ndarray:
        return self.segments[-1].goal()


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


def _violation(c: np.ndarray, T: float, b: tuple) -> float:
    """How far the segment (n=4 channels, duration T) exceeds the bounds b = (horizontal
    speed, climb, descent, horizontal acceleration, vertical acceleration, yaw rate), as the
    largest ratio - 1 over N_SAMPLES samples (<= 0: within)."""
    tau = np.linspace(0.0, T, N_SAMPLES)
    powers = np.vstack([tau ** k for k in range(6)])            # (6, N)
    d1 = np.array([0, 1, 2, 3, 4, 5])[:, None] * np.vstack([np.zeros_like(tau), powers[:5]])
    d2 = np.array([0, 0, 2, 6, 12, 20])[:, None] * np.vstack([np.zeros((2, N_SAMPLES)),
                                                               powers[:4]])
    vel = c @ d1                                                 # (4, N)
    acc = c @ d2
    return float(max(np.max(np.hypot(vel[1], vel[2])) / b[0], np.max(vel[3]) / b[1],
                     np.max(-vel[3]) / b[2], np.max(np.hypot(acc[1], acc[2])) / b[3],
                     np.max(np.abs(acc[3])) / b[4], np.max(np.abs(vel[0])) / b[5])) - 1.0


def _bounds(lim: Limits, v0=None, a0=None) -> tuple:
    """The limits as a bounds tuple; with a start state (v0, a0), each raised to what the
    start already has (a measured start beyond the limits is brought back within, not
    refused)."""
    b = (lim.horizontal_mps, lim.up_mps, lim.down_mps, lim.horizontal_mps2, lim.vertical_mps2,
         lim.yaw_rate_radps)
    if v0 is None:
        return b
    return (max(b[0], math.hypot(v0[1], v0[2])), max(b[1], v0[3]), max(b[2], -v0[3]),
            max(b[3], math.hypot(a0[1], a0[2])), max(b[4], abs(a0[3])), max(b[5], abs(v0[0])))


def _fit(p0, v0, a0, goal, v1, T: float, b: tuple, t_max: float = math.inf):
    """The first duration T * 1.1^k (k < MAX_TRIES, T <= t_max) whose quintic keeps within
    b: (coefficients, T), or None. goal None: a change of rates to v1 (the end position then
    is the one that makes the velocity a smooth step, monotone when a0 = 0)."""
    for _ in range(MAX_TRIES):
        if T > t_max:
            return None
        p1 = goal if goal is not None else p0 + 0.5 * (v0 + v1) * T + a0 * T * T / 12.0
        c = _quintic(p0, v0, a0, p1, v1, T)
        if _violation(c, T, b) <= TOL:
            return c, T
        T *= 1.1
    return None


def _rates_segment(t0_s: float, p0, v0, a0, v1, T: float) -> Segment:
    c = _quintic(p0, v0, a0, p0 + 0.5 * (v0 + v1) * T + a0 * T * T / 12.0, v1, T)
    return Segment(float(t0_s), float(T), tuple(map(tuple, c)), tuple(float(x) for x in v1))


def _velocity_path(t0_s: float, p0, v0, a0, v1, lim: Limits) -> list[Segment]:
    """Segments from (p0, v0, a0) at t0 to the rates v1 (within lim), within the limits raised
    to the start state: always an answer (a velocity change cannot be refused).

    One quintic from a start that still accelerates can overshoot: the duration the slowest
    channel needs lets another channel's start acceleration run on (moving down at 0.5 m/s
    and speeding up, then a horizontal goal: the descent passed 1.5 m/s). Then the start
    acceleration is first brought to zero over the shortest of 0.2 s, 0.1 s, ... that keeps
    within the bounds (the rates move on by a0 tau / 2), and the rates change from there: a
    change from zero acceleration is a smooth step between the two rates, within them."""
    dv = np.abs(v1 - v0)
    T = max(1.875 * math.hypot(dv[1], dv[2]) / lim.horizontal_mps2,
            1.875 * dv[3] / lim.vertical_mps2, MIN_DURATION_S)
    b = _bounds(lim, v0, a0)
    fit = _fit(p0, v0, a0, None, v1, T, b)
    if fit is not None:
        return [_segment(t0_s, fit, v1)]
    tau = MIN_DURATION_S
    for _ in range(SETTLE_TRIES):
        settle = _rates_segment(t0_s, p0, v0, a0, v0 + 0.5 * a0 * tau, tau)
        if _violation(np.asarray(settle.coeffs), tau, b) <= TOL:
            break
        tau *= 0.5
    r, dr, _ = settle.evaluate(settle.end_s)
    p1, vm, zero = r[2:6].copy(), dr[2:6].copy(), np.zeros(4)
    fit = _fit(p1, vm, zero, None, v1, T, _bounds(lim, vm, zero))
    rest = _segment(settle.end_s, fit, v1) if fit is not None else \
        _rates_segment(settle.end_s, p1, vm, zero, v1, T)  # (a smooth step: never reached)
    return [settle, rest]


def _start_state(previous, t0_s: float, start) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    if previous is not None:
        r, dr, ddr = previous.evaluate(t0_s)
        return r[2:6].copy(), dr[2:6].copy(), ddr[2:6].copy()
    p, v = (np.asarray(x, dtype=np.float64) for x in start)
    return p.copy(), np.where(np.isfinite(v), v, 0.0), np.zeros(4)


def _segment(t0_s: float, fit, v1) -> Segment:
    c, T = fit
    return Segment(float(t0_s), float(T), tuple(map(tuple, c)), tuple(float(x) for x in v1))


def clamp_rates(lim: Limits, rates) -> np.ndarray:
    """Rates [psi x y z] (NaN = 0) within the limits: the horizontal norm scaled down to
    horizontal_mps, climb/descent and yaw rate clamped (a huge setpoint is flown at the
    limit)."""
    v1 = np.asarray(rates, dtype=np.float64)
    v1 = np.where(np.isnan(v1), 0.0, np.clip(v1, -1e300, 1e300))
    hn = math.hypot(v1[1], v1[2])
    if hn > lim.horizontal_mps:
        v1[1:3] *= lim.horizontal_mps / hn
    v1[3] = min(max(v1[3], -lim.down_mps), lim.up_mps)
    v1[0] = min(max(v1[0], -lim.yaw_rate_radps), lim.yaw_rate_radps)
    return v1


def _rest_duration(p0, goal, lim: Limits) -> float:
    """The duration of the minimum-jerk quintic from rest at p0 to rest at goal at the limits
    (its peak speed is 1.875 d / T, its peak acceleration 5.77 d / T^2; the climb limit for
    either direction: `_fit` lengthens it for a descent)."""
    dist = np.abs(goal - p0)
    hd = math.hypot(dist[1], dist[2])
    return max(1.875 * hd / lim.horizontal_mps, math.sqrt(5.8 * hd / lim.horizontal_mps2),
               1.875 * dist[3] / lim.up_mps, math.sqrt(5.8 * dist[3] / lim.vertical_mps2),
               1.875 * dist[0] / lim.yaw_rate_radps, MIN_DURATION_S)


def _go_from_rest(t0_s: float, p0, goal, lim: Limits) -> Segment:
    """From rest at p0 to rest at goal: always within the limits (every rate scales as 1/T)."""
    zero = np.zeros(4)
    T = _rest_duration(p0, goal, lim)
    fit = _fit(p0, zero, zero, goal, zero, T, _bounds(lim))
    if fit is None:  # not reached: T * 1.1^MAX_TRIES is ~5000 times what the limits need
        T *= 1.1 ** MAX_TRIES
        fit = (_quintic(p0, zero, zero, goal, zero, T), T)
    return _segment(t0_s, fit, zero)


def plan(t0_s: float, limits: Limits, *, previous=None, start=None, position=None,
         velocity=None) -> Path:
    """A path (one or two segments) from the state at t0 to a position goal or to a constant
    velocity, within the limits.

    Parameters
    ----------
    t0_s : trajectory time the path starts at.
    limits : Limits.
    previous : the path or segment flown until now (start state = its state at t0), or
    start : ([psi x y z], [rates]) measured, when there is nothing flown before.
    position : goal [psi x y z]; a NaN channel keeps its start value (psi unwrapped near it).
    velocity : goal rates [psi x y z] (clamped to the limits); exactly one of the two goals.

    A position goal is reached directly (one quintic) when that keeps within the limits and is
    no slower than braking first; else (moving away from the goal, or faster than the limits)
    the path brakes to rest within the limits, then flies from rest to the goal. One quintic
    cannot always do it: moving up at 2.9 m/s to a goal below, every duration's quintic
    descends at about 1.875 x 2.9 m/s somewhere, over a 1.5 m/s descent limit.
    """
    if (position is None) == (velocity is None):
        raise ValueError("plan needs exactly one of position and velocity")
    p0, v0, a0 = _start_state(previous, t0_s, start)
    if velocity is not None:
        v1 = clamp_rates(limits, velocity)
        return Path(tuple(_velocity_path(t0_s, p0, v0, a0, v1, limits)))
    goal = np.where(np.isnan(np.asarray(position, dtype=np.float64)), p0, position)
    goal[0] = p0[0] + math.remainder(goal[0] - p0[0], 2 * math.pi)
    if not (np.any(v0) or np.any(a0)):
        return Path((_go_from_rest(t0_s, p0, goal, limits),))
    zero = np.zeros(4)
    brake = _velocity_path(t0_s, p0, v0, a0, zero, limits)
    go = _go_from_rest(brake[-1].end_s, brake[-1].goal(), goal, limits)
    direct = _fit(p0, v0, a0, goal, zero, _rest_duration(p0, goal, limits), _bounds(limits),
                  go.end_s - t0_s)
    if direct is not None:
        return Path((_segment(t0_s, direct, zero),))
    return Path((*brake, go))

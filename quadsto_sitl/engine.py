"""Offline closed-loop engine for the paper's scenarios (reduced model, six channels).

One compiled loop (`run_loop`) integrates eq. 19 with explicit Euler (the paper) or RK4, runs
the controller every `control_every` physics steps with a zero-order hold, feeds it either the
true velocities (case 1) or the STO's estimates (cases 2-3), optionally rounds measurements to
float32 as MAVLink carries them, and accumulates ISE/IAE/sum of squares on the fly. Under
NUMBA_DISABLE_JIT=1 the same code runs as plain per-step NumPy (the benchmark's baseline).
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
from numba import njit

from .compensation import KP, NONE, OB, CompensationConfig, compensated, observe_after_law, \
    observe_before_law, off_events, start_observers
from .controllers import BSMC, bsmc_accel, paper_inputs, stc_accel
from .disturbance_table import evaluate as disturbance_at
from .model import reduced_rhs
from .observer import IMPLICIT
from .params import P_G, P_M
from .trajectories import reference

EULER, RK4 = 0, 1
INTEGRATORS = {"euler": EULER, "rk4": RK4}


@njit(cache=True)
def _accel_total(x, u, table, t, ap, dx, d12):
    disturbance_at(table, t, d12)
    reduced_rhs(x, u, d12[:6], ap, dx)


@njit(cache=True)
def _rk4(x, u, table, t, dt, ap):
    d12 = np.zeros(12)
    k1 = np.empty(12)
    k2 = np.empty(12)
    k3 = np.empty(12)
    k4 = np.empty(12)
    _accel_total(x, u, table, t, ap, k1, d12)
    _accel_total(x + 0.5 * dt * k1, u, table, t + 0.5 * dt, ap, k2, d12)
    _accel_total(x + 0.5 * dt * k2, u, table, t + 0.5 * dt, ap, k3, d12)
    _accel_total(x + dt * k3, u, table, t + dt, ap, k4, d12)
    return x + (dt / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)


@njit(cache=True)
def run_loop(n_steps, dt, control_every, integrator, ap, traj_kind, traj_p, ctrl_kind, gains,
             use_observer, observer_kind, lam, alpha, offset_pos, offset_vel, table, float32_meas,
             log_every, x0, kp, settle_s):
    """Run the closed loop; return (ise, iae, sse, log_t, log_x, log_r, log_vhat, log_u,
    log_dhat, comp_on, sse_settled, n_settled); the settled sums cover t >= settle_s.

    kp: compensation parameters (compensation.KP). With kind none the arithmetic is the paper
    scheme's, operation for operation; sto/eso run the estimator even with measured velocities.
    """
    x = x0.copy()
    q = np.empty(6)
    vtrue = np.empty(6)
    for i in range(6):
        q[i] = x[2 * i]
        vtrue[i] = x[2 * i + 1]
    ob = np.zeros(OB.size)  # STO (the paper's), ESO and compensation state
    start_observers(ob, q + offset_pos, vtrue + offset_vel)
    dh, comp_on = ob[OB.dhat:OB.dhat + 6], ob[OB.on:OB.on + 6]
    w = np.zeros(6)  # STC integral states
    comp = int(kp[KP.kind])
    vmeas = np.empty(6)
    u = np.zeros(6)
    u[0] = ap[P_M] * ap[P_G]  # hover thrust until the first control update
    y = np.empty(6)
    vhat = np.empty(6)
    acc = np.empty(6)
    r = np.empty(6)
    dr = np.empty(6)
    ddr = np.empty(6)
    dx = np.empty(12)
    d12 = np.zeros(12)
    ise = np.zeros(6)
    iae = np.zeros(6)
    sse = np.zeros(6)
    sse_set = np.zeros(6)
    n_set = 0
    n_log = (n_steps + log_every - 1) // log_every
    log_t = np.empty(n_log)
    log_x = np.empty((n_log, 12))
    log_r = np.empty((n_log, 6))
    log_vhat = np.empty((n_log, 6))
    log_u = np.empty((n_log, 6))
    log_dhat = np.zeros((n_log, 6))
    h = dt * control_every
    implicit = observer_kind == IMPLICIT
    for k in range(n_steps):
        t = k * dt
        reference(traj_kind, traj_p, t, r, dr, ddr)
        for i in range(6):
            q[i] = x[2 * i]
            vtrue[i] = x[2 * i + 1]
            e = r[i] - q[i]
            ise[i] += e * e * dt
            iae[i] += abs(e) * dt
            sse[i] += e * e
            if t >= settle_s:
                sse_set[i] += e * e
        if t >= settle_s:
            n_set += 1
        if k % control_every == 0:
            for i in range(6):
                y[i] = np.float32(q[i]) if float32_meas else q[i]
            for i in range(6):
                vmeas[i] = np.float32(vtrue[i]) if float32_meas else vtrue[i]
            observe_before_law(ob, kp, use_observer, implicit, k == 0, y, u, ap, lam, alpha, h,
                               vmeas, vhat)
            for i in range(6):
                e = r[i] - y[i]
                de = dr[i] - vhat[i]
                if ctrl_kind == BSMC:
                    acc[i] = bsmc_accel(e, de, ddr[i], gains[i, 0], gains[i, 1], gains[i, 2])
                else:
                    acc[i] = stc_accel(e, de, ddr[i], gains[i, 0], gains[i, 1], gains[i, 2], w, i, h)
                if comp != NONE:
                    acc[i] = compensated(acc[i], i, dh, kp, comp_on)
            paper_inputs(y, vhat, acc, ap, u)
            observe_after_law(ob, kp, use_observer, implicit, y, u, ap, lam, alpha, h)
        if k % log_every == 0:
            j = k // log_every
            log_t[j] = t
            log_x[j, :] = x
            log_r[j, :] = r
            log_vhat[j, :] = vhat
            log_u[j, :] = u
            log_dhat[j, :] = dh
        if integrator == EULER:
            _accel_total(x, u, table, t, ap, dx, d12)
            for i in range(12):
                x[i] += dt * dx[i]
        else:
            x = _rk4(x, u, table, t, dt, ap)
    return ise, iae, sse, log_t, log_x, log_r, log_vhat, log_u, log_dhat, comp_on.copy(), sse_set, n_set


@dataclass(frozen=True)
class RunResult:
    """Metrics per state and decimated logs of one offline run."""

    ise: np.ndarray
    iae: np.ndarray
    rms: np.ndarray
    steps: int
    loop_wall_s: float
    t: np.ndarray
    x: np.ndarray
    r: np.ndarray
    vhat: np.ndarray
    u: np.ndarray
    dhat: np.ndarray | None = None      # logged disturbance estimate (zeros without compensation)
    compensation_off_events: int = 0    # channels whose compensation was switched off
    sse_settled: np.ndarray | None = None  # sum of squared errors over t >= settle_s, per state
    n_settled: int = 0
    settle_s: float = 5.0

    def rms_settled(self) -> np.ndarray:
        """RMS of the tracking error over t >= settle_s (NaN if the run is shorter)."""
        if self.sse_settled is None or self.n_settled == 0:
            return np.full(6, np.nan)
        return np.sqrt(self.sse_settled / self.n_settled)


def run_arrays(n_steps: int, dt: float, control_every: int, integrator: int, ap, traj_kind: int,
               traj_p, ctrl_kind: int, gains, use_observer: bool, observer_kind: int, lam, alpha,
               offset_pos, offset_vel, table, float32_meas: bool, log_every: int,
               x0=None, compensation: np.ndarray | None = None,
               settle_s: float = 5.0) -> RunResult:
    """Call the compiled loop with validated arrays and time it (loop only).

    compensation: CompensationConfig.packed() (None: off); settle_s: start of rms_settled.
    """
    x0 = np.zeros(12) if x0 is None else np.asarray(x0, dtype=np.float64)
    kp = CompensationConfig().packed() if compensation is None else compensation
    args = (int(n_steps), float(dt), int(control_every), int(integrator),
            np.ascontiguousarray(ap, dtype=np.float64), int(traj_kind),
            np.ascontiguousarray(traj_p, dtype=np.float64), int(ctrl_kind),
            np.ascontiguousarray(gains, dtype=np.float64), bool(use_observer), int(observer_kind),
            np.ascontiguousarray(lam, dtype=np.float64), np.ascontiguousarray(alpha, dtype=np.float64),
            np.ascontiguousarray(offset_pos, dtype=np.float64),
            np.ascontiguousarray(offset_vel, dtype=np.float64),
            np.ascontiguousarray(table, dtype=np.float64), bool(float32_meas), int(log_every), x0,
            np.ascontiguousarray(kp, dtype=np.float64), float(settle_s))
    t0 = time.perf_counter()
    ise, iae, sse, lt, lx, lr, lv, lu, ld, on, sse_set, n_set = run_loop(*args)
    wall = time.perf_counter() - t0
    return RunResult(ise, iae, np.sqrt(sse / max(n_steps, 1)), int(n_steps), wall, lt, lx, lr, lv,
                     lu, ld, off_events(on), sse_set, int(n_set), float(settle_s))

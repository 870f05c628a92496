"""Offline closed-loop engine for the paper's scenarios (reduced model, six channels).

One compiled loop (`run_loop`) integrates eq. 19 with explicit Euler (the paper) or RK4, runs
the controller every `control_every` physics steps with a zero-order hold, feeds it either the
true velocities (case 1) or the STO's estimates (cases 2-3), optionally rounds measurements to
float32 as MAVLink carries them, and accumulates the metrics of `loop_metrics.M` on the fly.
The same loop serves `simulate`, `paper` and the sweep's `paper` engine; what a sweep varies is
off by default and then costs no arithmetic on the paper's path:

- the active disturbance compensation (`controller.compensation`, compensation.py);
- the plant integrates with its own packed airframe `ap_plant` (mass, inertias), the observer
  and the controller keep the model's `ap`;
- the applied input is the command delayed by `delay_steps` physics steps, then passed through
  a first-order lag of time constant `lag_s` (thrust and the three torques);
- seeded Gaussian noise on the measured channels (numba's Mersenne Twister, seeded per run);
- the fraction of control steps whose rotor forces (the '+' mixer of u1..u4, `rigidbody.mix`)
  leave [0, max_rotor_thrust_n] (the paper model applies them unclamped), and divergence: an
  |error| above `diverge_bound` or a non-finite one stops the run.

Logs are optional (`log_every` = 0: none), so a sweep runs without per-step memory. Under
NUMBA_DISABLE_JIT=1 the same code runs as plain per-step NumPy (the benchmark's baseline).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np
from .kernel_cache import njit

from .compensation import KP, NONE, OB, OFF, compensated, observe_after_law, observe_before_law, \
    start_observers
from .controllers import BSMC, bsmc_accel, paper_inputs, stc_accel
from .disturbance_table import evaluate as disturbance_at
from .kernel_util import seed_noise
from .loop_metrics import M, accumulate
from .model import reduced_rhs
from .observer import IMPLICIT
from .params import P_G, P_M
from .rigidbody import mix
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
def run_loop(n_steps, dt, control_every, integrator, ap, ap_plant, prm_plant, traj_kind, traj_p,
             ctrl_kind, gains, use_observer, observer_kind, lam, alpha, offset_pos, offset_vel,
             table, float32_meas, x0, kp, lag_s, delay_steps, noise, noise_seed, settle_s,
             diverge_bound, log_every, m):
    """Run the closed loop, metrics into m (layout loop_metrics.M, zeroed here); return the logs
    (log_t, log_x, log_r, log_vhat, log_u, log_dhat), empty if log_every = 0.

    ap: the controller's and observer's model; ap_plant, prm_plant: the plant's airframe (packed
    for reduced_rhs and rigidbody.mix). kp: compensation parameters (compensation.KP): with kind
    none the arithmetic is the paper scheme's, operation for operation; sto/eso run the
    estimator even with measured velocities. The run stops at the first |error| above
    diverge_bound or non-finite.
    """
    m[:] = 0.0
    x = x0.copy()
    q = np.empty(6)
    vtrue = np.empty(6)
    for i in range(6):
        q[i] = x[2 * i]
        vtrue[i] = x[2 * i + 1]
    ob = np.zeros(OB.size)  # STO (the paper's), ESO and compensation state (compensation.py)
    start_observers(ob, q + offset_pos, vtrue + offset_vel)
    dh, comp_on = ob[OB.dhat:OB.dhat + 6], ob[OB.on:OB.on + 6]
    w = np.zeros(6)  # STC integral states
    comp = int(kp[KP.kind])
    implicit = observer_kind == IMPLICIT
    vmeas = np.empty(6)
    u = np.zeros(6)
    u[0] = ap[P_M] * ap[P_G]  # the model's hover thrust until the first control update
    ua = u.copy()  # what the plant gets
    nb = delay_steps + 1
    buf = np.empty((nb, 6))
    for j in range(nb):
        buf[j, :] = u
    lag_a = 1.0 - math.exp(-dt / lag_s) if lag_s > 0.0 else 1.0
    noisy = seed_noise(noise, noise_seed)
    y = np.empty(6)
    vhat = np.empty(6)
    acc = np.empty(6)
    r = np.empty(6)
    dr = np.empty(6)
    ddr = np.empty(6)
    dx = np.empty(12)
    e6 = np.empty(6)
    d12 = np.zeros(12)
    f_rot = np.empty(4)
    applied = np.empty(4)
    n_log = (n_steps + log_every - 1) // log_every if log_every > 0 else 0
    log_t = np.empty(n_log)
    log_x = np.empty((n_log, 12))
    log_r = np.empty((n_log, 6))
    log_vhat = np.empty((n_log, 6))
    log_u = np.empty((n_log, 6))
    log_dhat = np.zeros((n_log, 6))
    h = dt * control_every
    # phase counters instead of k % n: an integer division per test costs more than the
    # metrics of a step
    ctrl_phase = 0
    log_phase = 0
    j = 0
    wi = 0  # delay ring: written at wi, read one slot on (the oldest command)
    for k in range(n_steps):
        t = k * dt
        reference(traj_kind, traj_p, t, r, dr, ddr)
        for i in range(6):
            q[i] = x[2 * i]
            vtrue[i] = x[2 * i + 1]
            e6[i] = r[i] - q[i]
        if accumulate(m, e6, dt, t >= settle_s, diverge_bound):
            break
        if ctrl_phase == 0:
            for i in range(6):
                yi = q[i]
                if noisy:
                    yi += noise[i] * np.random.standard_normal()
                y[i] = np.float32(yi) if float32_meas else yi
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
            m[M.ctrl_steps] += 1.0
            if mix(u[0], u[1], u[2], u[3], prm_plant, f_rot, applied) > 0:
                m[M.sat_steps] += 1.0
        ctrl_phase += 1
        if ctrl_phase == control_every:
            ctrl_phase = 0
        if log_every > 0 and log_phase == 0:
            log_t[j] = t
            log_x[j, :] = x
            log_r[j, :] = r
            log_vhat[j, :] = vhat
            log_u[j, :] = u
            log_dhat[j, :] = dh
            j += 1
        log_phase += 1
        if log_phase == log_every:
            log_phase = 0
        buf[wi, :] = u
        wi = wi + 1 if wi + 1 < nb else 0
        src = buf[wi]
        for i in range(6):
            if i < 4 and lag_s > 0.0:
                ua[i] += lag_a * (src[i] - ua[i])
            else:
                ua[i] = src[i]
        if integrator == EULER:
            _accel_total(x, ua, table, t, ap_plant, dx, d12)
            for i in range(12):
                x[i] += dt * dx[i]
        else:
            x = _rk4(x, ua, table, t, dt, ap_plant)
    for i in range(6):
        if comp_on[i] == OFF:
            m[M.comp_off] += 1.0
    return log_t, log_x, log_r, log_vhat, log_u, log_dhat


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


def run_logged(args: tuple, settle_s: float, diverge_bound: float, log_every: int) -> RunResult:
    """Run the loop with logs every log_every steps and time it (loop only).

    args: run_loop's arguments up to settle_s (scenario.loop_args). A run stopped by divergence
    keeps the steps and logs it made.
    """
    m = np.zeros(M.size)
    n_steps = int(args[0])
    t0 = time.perf_counter()
    lt, lx, lr, lv, lu, ld = run_loop(*args, float(settle_s), float(diverge_bound), int(log_every), m)
    wall = time.perf_counter() - t0
    n = int(m[M.steps])
    keep = lt.size if n >= n_steps else (n + log_every - 1) // log_every
    return RunResult(m[M.ise:M.ise + 6].copy(), m[M.iae:M.iae + 6].copy(),
                     np.sqrt(m[M.sse:M.sse + 6] / max(n, 1)), n, wall, lt[:keep], lx[:keep],
                     lr[:keep], lv[:keep], lu[:keep], ld[:keep], int(m[M.comp_off]),
                     m[M.sse_settled:M.sse_settled + 6].copy(), int(m[M.settled_steps]),
                     float(settle_s))


def run_metrics(args: tuple, settle_s: float, diverge_bound: float) -> tuple[np.ndarray, float]:
    """Run the loop without logs: (metrics vector m, loop wall time in s)."""
    m = np.zeros(M.size)
    t0 = time.perf_counter()
    run_loop(*args, float(settle_s), float(diverge_bound), 0, m)
    return m, time.perf_counter() - t0

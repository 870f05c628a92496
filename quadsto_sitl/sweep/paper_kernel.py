"""The paper engine's loop (engine.run_loop) with the plant apart from the controller's model.

Same arithmetic, in the same order, as `engine.run_loop` (it calls the engine's compiled step
functions), so a scenario whose plant equals its model gives the same numbers to the last bit.
What it adds, all off by default:

- the same active disturbance compensation (`controller.compensation`, compensation.py);
- the plant integrates with its own packed airframe `ap_plant` (mass, inertias), the observer
  and the controller keep the model's `ap`;
- the applied input is the command delayed by `delay_steps` physics steps, then passed through
  a first-order lag of time constant `lag_s` (thrust and the three torques);
- seeded Gaussian noise on the measured channels (numba's Mersenne Twister, seeded per run);
- metrics beyond ISE/IAE/RMS, accumulated on the fly into `m` (layout M): RMS over
  t >= settle_s, maximum |error|, 3-D settled position RMS, the fraction of control steps whose
  rotor forces (the '+' mixer of u1..u4, `rigidbody.mix`) leave [0, max_rotor_thrust_n] (the
  paper model applies them unclamped), and divergence: an |error| above `diverge_bound` or a
  non-finite one stops the run.

Logs are optional (`log_every` = 0: none), so a sweep runs without per-step memory.
"""

from __future__ import annotations

import math
import time

import numpy as np
from numba import njit

from ..compensation import KP, NONE, OB, OFF, compensated, observe_after_law, observe_before_law, \
    start_observers
from ..controllers import BSMC, CONTROLLERS, bsmc_accel, paper_inputs, stc_accel
from ..engine import EULER, INTEGRATORS, RunResult, _accel_total, _rk4
from ..kernel_util import packed_layout
from ..observer import IMPLICIT, KINDS as OBSERVER_KINDS
from ..params import P_G, P_M
from ..rigidbody import mix, pack_params
from ..trajectories import reference

# The metrics vector `m` of one run (shared with cascade_kernel).
M = packed_layout("M", (("ise", 6), ("iae", 6), ("sse", 6), ("sse_settled", 6), ("max_abs", 6),
                        "pos_sse_settled", "steps", "settled_steps", "sat_steps", "ctrl_steps",
                        "diverged", "comp_off"))


@njit(cache=True)
def paper_run(n_steps, dt, control_every, integrator, ap, ap_plant, prm_plant, traj_kind, traj_p,
              ctrl_kind, gains, use_observer, observer_kind, lam, alpha, offset_pos, offset_vel,
              table, float32_meas, x0, kp, lag_s, delay_steps, noise, noise_seed, settle_s,
              diverge_bound, log_every, m):
    """Run the closed loop, metrics into m (zeroed here); return the logs (empty if log_every=0).

    kp: compensation parameters (compensation.KP), used exactly as engine.run_loop uses them.
    """
    m[:] = 0.0
    x = x0.copy()
    q = np.empty(6)
    vtrue = np.empty(6)
    for i in range(6):
        q[i] = x[2 * i]
        vtrue[i] = x[2 * i + 1]
    ob = np.zeros(OB.size)  # STO, ESO and compensation state (compensation.py)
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
    noisy = False
    for i in range(6):
        if noise[i] > 0.0:
            noisy = True
    if noisy:
        np.random.seed(noise_seed)
    y = np.empty(6)
    vhat = np.empty(6)
    acc = np.empty(6)
    r = np.empty(6)
    dr = np.empty(6)
    ddr = np.empty(6)
    dx = np.empty(12)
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
    for k in range(n_steps):
        t = k * dt
        reference(traj_kind, traj_p, t, r, dr, ddr)
        settled = t >= settle_s
        bad = False
        for i in range(6):
            q[i] = x[2 * i]
            vtrue[i] = x[2 * i + 1]
            e = r[i] - q[i]
            m[M.ise + i] += e * e * dt
            m[M.iae + i] += abs(e) * dt
            m[M.sse + i] += e * e
            ae = abs(e)
            if not ae <= diverge_bound:  # also NaN
                bad = True
            elif ae > m[M.max_abs + i]:
                m[M.max_abs + i] = ae
            if settled:
                m[M.sse_settled + i] += e * e
                if i >= 3:
                    m[M.pos_sse_settled] += e * e
        m[M.steps] += 1.0
        if settled:
            m[M.settled_steps] += 1.0
        if bad:
            m[M.diverged] = 1.0
            break
        if k % control_every == 0:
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
        if log_every > 0 and k % log_every == 0:
            j = k // log_every
            log_t[j] = t
            log_x[j, :] = x
            log_r[j, :] = r
            log_vhat[j, :] = vhat
            log_u[j, :] = u
            log_dhat[j, :] = dh
        buf[k % nb, :] = u
        src = buf[(k + 1) % nb]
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


def scenario_args(sc) -> tuple:
    """paper_run's arguments up to (not including) settle_s, from a scenario.Scenario."""
    lam, alpha, off_p, off_v = sc.observer.arrays()
    plant_air = sc.plant.airframe(sc.airframe)
    s = sc.sensor
    noise = np.array([s.noise_angle_rad] * 3 + [s.noise_position_m] * 3, dtype=np.float64)
    c = np.ascontiguousarray
    return (int(sc.sim.n_steps), float(sc.sim.dt), int(sc.sim.control_every),
            int(INTEGRATORS[sc.sim.integrator]), sc.airframe.as_array(), plant_air.as_array(),
            pack_params(plant_air), int(sc.trajectory.code), c(sc.trajectory.as_array(), np.float64),
            int(CONTROLLERS[sc.controller.kind]), c(sc.controller.gains(), np.float64),
            bool(sc.observer.enabled), int(OBSERVER_KINDS[sc.observer.kind]), lam, alpha, off_p,
            off_v, c(sc.disturbance.table, np.float64), bool(sc.sim.float32_measurements),
            np.zeros(12), c(sc.controller.compensation_config().packed(), np.float64),
            float(sc.plant.motor_time_constant_s), sc.plant.delay_steps(sc.sim.dt),
            noise, int(s.seed))


def run_metrics(sc, settle_s: float, diverge_bound: float) -> tuple[np.ndarray, float]:
    """One run without logs: (metrics vector m, loop wall time in s)."""
    m = np.zeros(M.size)
    args = scenario_args(sc)
    t0 = time.perf_counter()
    paper_run(*args, float(settle_s), float(diverge_bound), 0, m)
    return m, time.perf_counter() - t0


def run_scenario_logged(sc, settle_s: float = 5.0, diverge_bound: float = math.inf) -> RunResult:
    """What scenario.run_scenario returns, for a plant apart from its model or noisy sensors."""
    m = np.zeros(M.size)
    args = scenario_args(sc)
    t0 = time.perf_counter()
    lt, lx, lr, lv, lu, ld = paper_run(*args, float(settle_s), float(diverge_bound),
                                       int(sc.sim.log_every), m)
    wall = time.perf_counter() - t0
    n = int(m[M.steps])
    rms = np.sqrt(m[M.sse:M.sse + 6] / max(n, 1))
    keep = lt.size if n >= sc.sim.n_steps else (n + sc.sim.log_every - 1) // sc.sim.log_every
    return RunResult(m[M.ise:M.ise + 6].copy(), m[M.iae:M.iae + 6].copy(), rms, n, wall,
                     lt[:keep], lx[:keep], lr[:keep], lv[:keep], lu[:keep], ld[:keep],
                     int(m[M.comp_off]), m[M.sse_settled:M.sse_settled + 6].copy(),
                     int(m[M.settled_steps]), float(settle_s))

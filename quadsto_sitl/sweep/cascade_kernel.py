"""Sweep engine `cascade`: the underactuated rigid body flown by the physical cascade.

One compiled loop: the vehicle's plant (`rigidbody`: thrust along body z, '+' mixer with each
rotor limited to [0, max_rotor_thrust_n], optional rotor lag, ground contact, RK4 sub-steps,
the disturbance evaluated per sub-step) and the daemon's controller (`cascade.cascade_step`:
STO, position BSMC/STC -> tilt -> command filter -> attitude BSMC/STC, compensation), with the
plant's airframe apart from the controller's model, a pure delay of the wrench, seeded sensor
noise and the metrics of loop_metrics' layout M (errors of the true state against the
references the cascade tracks: x, y, z, psi from the trajectory, phi and theta from the
filtered desired tilt). No per-step logs.

From the scenario: sim.dt is the physics sub-step, sim.control_every sub-steps make one control
step; controller.kind, the gains kappa1/rho1/gamma1 (stc_*) of the position loop, compensation;
observer.enabled/kind/lam/alpha; the attitude and yaw loops keep CascadeConfig's gains. The
plant's motor lag is the rigid body's rotor lag; float32_measurements rounds the measurement as
MAVLink carries it. The vehicle starts at rest on the ground at the origin, level.
"""

from __future__ import annotations

import time
from dataclasses import replace

import numpy as np
from ..kernel_cache import njit

from ..cascade import ST, CascadeConfig, cascade_step
from ..controllers import BsmcGains, StcGains
from ..kernel_util import seed_noise
from ..rigidbody import N_STATE, advance_rows, measure, mix, pack_params, table_rows
from ..loop_metrics import M, accumulate


@njit(cache=True)
def cascade_run(n_ctrl, h, n_sub, cp, gains, lam, alpha, ap, prm_plant, traj_kind, traj_p, table,
                float32_meas, delay_steps, noise, noise_seed, settle_s, diverge_bound, m):
    """Fly n_ctrl control steps of length h (n_sub RK4 sub-steps each); metrics into m."""
    m[:] = 0.0
    x = np.zeros(N_STATE)
    x[6] = 1.0  # level, yaw 0
    st = np.zeros(ST.size)
    meas = np.empty(15)
    y_true = np.empty(6)
    e6 = np.empty(6)
    y = np.empty(6)
    vmeas = np.empty(6)
    r = np.empty(6)
    vhat = np.empty(6)
    wrench = np.zeros(4)
    nb = delay_steps + 1
    buf = np.zeros((nb, 4))
    for j in range(nb):
        buf[j, 0] = ap[0] * ap[1]  # the model's hover thrust until the first command arrives
    fcmd = np.zeros(4)
    applied = np.empty(4)
    rows = np.zeros((n_sub, 12))
    work = np.empty((5, N_STATE))
    dt = h / n_sub
    noisy = seed_noise(noise, noise_seed)
    for k in range(n_ctrl):
        t = k * h
        measure(x, meas)
        for i in range(3):
            y_true[i] = meas[i]
            y_true[3 + i] = meas[9 + i]
            vmeas[i] = meas[3 + i]
            vmeas[3 + i] = meas[12 + i]
        for i in range(6):
            yi = y_true[i]
            if noisy:
                yi += noise[i] * np.random.standard_normal()
            y[i] = np.float32(yi) if float32_meas else yi
        cascade_step(cp, gains, lam, alpha, ap, traj_kind, traj_p, st, y, vmeas, t, h, k == 0,
                     r, vhat, wrench)
        for i in range(6):
            e6[i] = r[i] - y_true[i]
        if accumulate(m, e6, h, t >= settle_s, diverge_bound):
            break
        buf[k % nb, :] = wrench
        src = buf[(k + 1) % nb]
        m[M.ctrl_steps] += 1.0
        if mix(src[0], src[1], src[2], src[3], prm_plant, fcmd, applied) > 0:
            m[M.sat_steps] += 1.0
        table_rows(table, t, dt, rows)
        advance_rows(x, fcmd, prm_plant, dt, rows, work)
    m[M.comp_off] = st[ST.comp_events]


def cascade_config(sc, settle_s: float) -> CascadeConfig:
    """The cascade a scenario describes (module docstring: which keys map where)."""
    c, o = sc.controller, sc.observer
    lam, alpha, _, _ = o.arrays()
    return replace(CascadeConfig(), controller=c.kind,
                   estimator="sto" if o.enabled else "measured", observer=o.kind,
                   position=BsmcGains(c.kappa1, c.rho1, c.gamma1),
                   position_stc=StcGains(c.stc_c, c.stc_k1, c.stc_k2),
                   sto_lambda=tuple(float(v) for v in lam), sto_alpha=tuple(float(v) for v in alpha),
                   late_start_s=float(settle_s), compensation=c.compensation)


def run_metrics(sc, settle_s: float, diverge_bound: float) -> tuple[np.ndarray, float]:
    """One cascade run without logs: (metrics vector m, loop wall time in s)."""
    cfg = cascade_config(sc, settle_s)
    model = sc.airframe
    plant = replace(sc.plant.airframe(model), motor_time_constant_s=float(sc.plant.motor_time_constant_s))
    n_sub = int(sc.sim.control_every)
    h = float(sc.sim.dt) * n_sub
    n_ctrl = int(sc.sim.n_steps) // n_sub
    s = sc.sensor
    noise = np.array([s.noise_angle_rad] * 3 + [s.noise_position_m] * 3, dtype=np.float64)
    lam, alpha, _, _ = sc.observer.arrays()
    m = np.zeros(M.size)
    args = (n_ctrl, h, n_sub, cfg.packed(model, model.max_thrust_n, model.max_torque_nm),
            cfg.gains_array(), lam, alpha, model.as_array(), pack_params(plant),
            int(sc.trajectory.code), np.ascontiguousarray(sc.trajectory.as_array(), np.float64),
            np.ascontiguousarray(sc.disturbance.table, np.float64), bool(sc.sim.float32_measurements),
            int(round(sc.plant.delay_s / h)), noise, int(s.seed), float(settle_s),
            float(diverge_bound), m)
    t0 = time.perf_counter()
    cascade_run(*args)
    return m, time.perf_counter() - t0


__all__ = ["cascade_run", "cascade_config", "run_metrics"]

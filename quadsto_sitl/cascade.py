"""Physical cascade controller for the underactuated quadrotor (shared/MODEL.md, "Physical cascade").

One control step, compiled (`cascade_step`), from the six measured channels
[phi theta psi x y z] (paper frame) to the thrust and three body torques:

1. STO on the six channels (observer.py; implicit discretisation by default, the
   paper's explicit Euler selectable) or the measured rates, giving v_hat.
2. Position channels x, y, z: BSMC (or STC) law -> desired acceleration a = [ax, ay, az + g].
3. a is limited (vertical component >= `min_vertical_accel`, tilt <= `max_tilt_rad`);
   its direction n = a/|a| gives, with the measured yaw, phi_d = asin(nx sin psi - ny cos psi),
   theta_d = asin((nx cos psi + ny sin psi)/cos phi_d); thrust u1 = m az/(cos theta cos phi)
   (the paper's eq. for u1 at the measured attitude), clamped to [0, max thrust].
4. phi_d, theta_d pass through a command filter (3rd order, (s + wf)^3 for zeta = 1, semi-implicit
   Euler, so that ddr is a filter state: a 2nd-order filter would pass the position loop's
   sign-term chatter straight into ddr) or a super-twisting (Levant 2nd-order robust exact) differentiator: both give
   r, dr, ddr for the attitude channels. Yaw follows the trajectory's psi reference.
5. Attitude channels: the same BSMC (or STC) law with their own faster gains; torques from
   controllers.paper_inputs (the paper's inversion, Coriolis terms at v_hat), clamped per axis.
6. The STO is fed the command as applied: thrust and torques rounded as the caller sends them
   (`round_float32`), and the physical thrust direction (model.thrust_direction) for ux, uy.

With `compensation` sto or eso (compensation.py, which also runs the observers for both this
kernel and the offline engine) both loops subtract the bounded disturbance estimate from their
desired accelerations (steps 2 and 5); the ESO runs beside the STO and its rates replace the
STO's once it has converged. "none" leaves every operation as above.

Tracking metrics (ISE, IAE, sum of squares per state, and the 3-D position error over
t >= `late_start_s`) are accumulated in the same kernel from the measurements the controller saw.
The roll and pitch errors are measured against the filtered phi_d, theta_d actually tracked.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from .kernel_cache import njit

from .compensation import KP, NONE, OB, CompensationConfig, compensated_counted, \
    config_of as compensation_config_of, observe_after_law, observe_before_law, start_observers
from .controllers import CONTROLLERS, STC, BsmcGains, StcGains, bsmc_accel, gains_table, \
    paper_inputs, stc_accel
from .kernel_util import clamp, field_view, packed_layout, sign
from .model import STATE_NAMES, thrust_direction
from .observer import IMPLICIT, KINDS as OBSERVER_KINDS
from .params import P_G, P_L, P_M, Airframe, ConfigError
from .trajectories import N_SEGMENT_P, reference

FILTER, STD = 0, 1
DIFFERENTIATORS = {"filter": FILTER, "std": STD}
ESTIMATORS = ("sto", "measured")

# Packed scalar configuration (cascade_step's `cp`), filled by CascadeConfig.packed.
CP = packed_layout("CP", (
    "controller", "use_observer", "observer_kind", "differentiator", "max_tilt", "min_az",
    "thrust_max", ("torque_max", 3), "filter_omega", "filter_zeta", "std_lipschitz",
    "late_start", "round32", "boundary_layer", ("comp", KP.size)))

# Packed controller state (cascade_step's `st`): controller state first, then the metrics, so
# that a resynchronisation (`st[:ST.ise] = 0`) forgets the one and keeps the other.
ST = packed_layout("ST", (
    ("obs", OB.size),            # STO estimates, the ESO beside it, compensation (OB)
    ("u", 6),                    # applied input [u1..u4, ux, uy]
    ("w", 6),                    # STC integral states
    ("filt", 6),                 # phi_d, theta_d command filters: (x, dx, ddx) each
    ("ise", 6), ("iae", 6), ("sse", 6),   # metrics per state
    "late_sse", "late_n", "n",   # 3-D position sum of squares over t >= late_start, counts
    "comp_events"))              # compensation switched off (observer diverged), all segments

# One CascadeController's arrays, packed in one float64 buffer (each attribute a view of its
# slot) so that a compiled caller binds the whole cascade in one argument (the daemon's
# lockstep lane). traj_p holds the longest parameter vector (a Segment's), zero-padded.
N_AP, N_TRAJ_P = P_L + 1, N_SEGMENT_P  # Airframe.as_array()'s length
CB = packed_layout("CB", (
    ("cp", CP.size), ("gains", 18), ("lam", 6), ("alpha", 6), ("ap", N_AP),
    "traj_kind", ("traj_p", N_TRAJ_P), ("st", ST.size),
    ("y", 6), ("vmeas", 6),                          # the step's inputs (the caller fills them)
    ("r", 6), ("vhat", 6), ("wrench", 4)))           # its outputs

# Levant's 2nd-order differentiator coefficients (Levant 2003, n = 2).
_STD_L0, _STD_L1, _STD_L2 = 3.0, 1.5, 1.1


@dataclass(frozen=True)
class CascadeConfig:
    """Everything the cascade needs besides the airframe and the trajectory.

    Gains: position channels x, y, z use `position`; roll and pitch `attitude`; yaw `yaw`.
    `*_stc` are used with controller "stc". STO gains per channel [phi theta psi x y z].
    """

    controller: str = "bsmc"
    estimator: str = "sto"
    observer: str = "implicit"
    position: BsmcGains = BsmcGains(kappa1=1.0, rho1=1.0, gamma1=1.0)
    attitude: BsmcGains = BsmcGains(kappa1=1.0, rho1=30.0, gamma1=30.0)
    yaw: BsmcGains = BsmcGains(kappa1=1.0, rho1=10.0, gamma1=10.0)
    position_stc: StcGains = StcGains(c=1.0, k1=1.5, k2=1.1)
    attitude_stc: StcGains = StcGains(c=30.0, k1=6.0, k2=20.0)
    yaw_stc: StcGains = StcGains(c=10.0, k1=3.0, k2=5.0)
    sto_lambda: tuple = (16.0,) * 6
    sto_alpha: tuple = (8.0,) * 6
    differentiator: str = "filter"
    filter_omega_rad_s: float = 40.0
    filter_zeta: float = 1.0
    std_lipschitz: float = 5.0
    max_tilt_rad: float = 0.6
    min_vertical_accel_mps2: float = 1.0
    position_boundary_layer_mps: float = 0.05
    late_start_s: float = 5.0
    round_float32: bool = True
    # Active disturbance compensation (compensation.py), position and attitude loops.
    compensation: str = "none"
    compensation_bound: float | tuple = (20.0, 20.0, 20.0, 5.0, 5.0, 5.0)
    compensation_divergence: float = 100.0
    compensation_filter_s: float = 0.005
    eso_lipschitz: float = 30.0
    compensation_gate: float = 1e-3
    compensation_gate_s: float = 0.2

    def __post_init__(self) -> None:
        for name, options in (("controller", CONTROLLERS), ("estimator", ESTIMATORS),
                              ("observer", OBSERVER_KINDS), ("differentiator", DIFFERENTIATORS)):
            if getattr(self, name) not in options:
                raise ConfigError(f"cascade.{name} must be one of {', '.join(options)}, "
                                  f"got {getattr(self, name)!r}")
        for name in ("sto_lambda", "sto_alpha"):
            v = getattr(self, name)
            if len(v) != 6 or not all(isinstance(a, (int, float)) and math.isfinite(a) and a >= 0
                                      for a in v):
                raise ConfigError(f"cascade.{name} must be 6 finite numbers >= 0, got {v!r}")
        for name in ("filter_omega_rad_s", "filter_zeta", "std_lipschitz", "max_tilt_rad",
                     "min_vertical_accel_mps2"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ConfigError(f"cascade.{name} must be a finite number > 0, got {v!r}")
        if not self.max_tilt_rad < math.pi / 2:
            raise ConfigError("cascade.max_tilt_rad must be < pi/2")
        self.compensation_config()

    def compensation_config(self) -> CompensationConfig:
        return compensation_config_of(self, "cascade")

    def gains_array(self) -> np.ndarray:
        """(6, 3) gains per channel [phi theta psi x y z] (controllers.gains_table)."""
        if self.controller == "bsmc":
            return gains_table([self.attitude, self.attitude, self.yaw] + [self.position] * 3)
        return gains_table([self.attitude_stc, self.attitude_stc, self.yaw_stc]
                           + [self.position_stc] * 3)

    def packed(self, airframe: Airframe, thrust_scale_n: float, torque_scale_nm) -> np.ndarray:
        """Scalar configuration for the kernel; scales are the vehicle's normalisation limits."""
        cp = np.zeros(CP.size)
        cp[CP.controller] = CONTROLLERS[self.controller]
        cp[CP.use_observer] = 1.0 if self.estimator == "sto" else 0.0
        cp[CP.observer_kind] = OBSERVER_KINDS[self.observer]
        cp[CP.differentiator] = DIFFERENTIATORS[self.differentiator]
        cp[CP.max_tilt] = self.max_tilt_rad
        cp[CP.min_az] = self.min_vertical_accel_mps2
        cp[CP.thrust_max] = thrust_scale_n
        cp[CP.torque_max:CP.torque_max + 3] = torque_scale_nm
        cp[CP.filter_omega] = self.filter_omega_rad_s
        cp[CP.filter_zeta] = self.filter_zeta
        cp[CP.std_lipschitz] = self.std_lipschitz
        cp[CP.late_start] = self.late_start_s
        cp[CP.round32] = 1.0 if self.round_float32 else 0.0
        cp[CP.boundary_layer] = self.position_boundary_layer_mps
        cp[CP.comp:CP.comp + KP.size] = self.compensation_config().packed()
        return cp


@njit(cache=True)
def _r32(v: float, on: bool) -> float:
    return float(np.float32(v)) if on else v


@njit(cache=True)
def _bsmc_layer(e, de, ddr, gamma, kappa, rho, layer):
    """BSMC with the switching term kappa sign(s) smoothed to kappa sat(s/layer) (layer > 0).

    The continuous part is controllers.bsmc_accel with kappa = 0; layer = 0 is the paper's law.
    """
    if layer <= 0.0:
        return bsmc_accel(e, de, ddr, gamma, kappa, rho)
    s = de + gamma * e
    return bsmc_accel(e, de, ddr, gamma, 0.0, rho) + kappa * clamp(s / layer, -1.0, 1.0)


@njit(cache=True)
def _desired_tilt(acc_x, acc_y, acc_z, psi, g, tilt_max, az_min):
    """Tilt- and vertical-limited acceleration -> (phi_d, theta_d, az) (az includes g)."""
    az = acc_z + g
    if az < az_min:
        az = az_min
    hx, hy = acc_x, acc_y
    hn = math.sqrt(hx * hx + hy * hy)
    hmax = az * math.tan(tilt_max)
    if hn > hmax:
        hx *= hmax / hn
        hy *= hmax / hn
    norm = math.sqrt(hx * hx + hy * hy + az * az)
    nx, ny = hx / norm, hy / norm
    sp, cpsi = math.sin(psi), math.cos(psi)
    phi_d = math.asin(clamp(nx * sp - ny * cpsi, -1.0, 1.0))
    theta_d = math.asin(clamp((nx * cpsi + ny * sp) / math.cos(phi_d), -1.0, 1.0))
    return phi_d, theta_d, az


@njit(cache=True)
def _shape(st, j, raw, h, first, kind, wf, zf, lip):
    """Advance the command filter / differentiator j (0 phi_d, 1 theta_d) on `raw`."""
    b = ST.filt + 3 * j
    if first:
        st[b], st[b + 1], st[b + 2] = raw, 0.0, 0.0
        return
    if kind == FILTER:
        # Third order (1 + s/wf)^3-like with damping zf: ddx is a filter state, so the chattering
        # of the position loop's sign term never reaches the attitude loop's feed-forward.
        jerk = wf * wf * wf * (raw - st[b]) - (1.0 + 2.0 * zf) * wf * wf * st[b + 1] \
            - (1.0 + 2.0 * zf) * wf * st[b + 2]
        st[b + 2] += h * jerk
        st[b + 1] += h * st[b + 2]
        st[b] += h * st[b + 1]
    else:
        e0 = st[b] - raw
        v0 = -_STD_L0 * lip ** (1.0 / 3.0) * abs(e0) ** (2.0 / 3.0) * sign(e0) + st[b + 1]
        e1 = st[b + 1] - v0
        v1 = -_STD_L1 * math.sqrt(lip) * math.sqrt(abs(e1)) * sign(e1) + st[b + 2]
        v2 = -_STD_L2 * lip * sign(st[b + 2] - v1)
        st[b] += h * v0
        st[b + 1] += h * v1
        st[b + 2] += h * v2


@njit(cache=True)
def cascade_step(cp, gains, lam, alpha, ap, traj_kind, traj_p, st, y, vmeas, t, h, first,
                 r, vhat, wrench):
    """One control step (in place on the state `st`).

    Parameters
    ----------
    cp, gains, lam, alpha, ap : packed configuration, gains (6, 3), STO gains, airframe.
    traj_kind, traj_p : trajectory code and parameters (trajectories.reference).
    st : float64[ST.size] controller state; `first` resets it from this measurement.
    y : measured [phi theta psi x y z] (paper frame); vmeas: measured rates (estimator measured).
    t : trajectory time (s); h : time since the previous step (s), also the metric weight.
    r, vhat : out, the references tracked and the velocity estimates used (6 each).
    wrench : out, [thrust_n, tau_roll, tau_pitch, tau_yaw] (FLU, N m), as sent.
    """
    ob = st[ST.obs:ST.obs + OB.size]
    u = st[ST.u:ST.u + 6]
    w = st[ST.w:ST.w + 6]
    use_obs = cp[CP.use_observer] > 0.5
    implicit = int(cp[CP.observer_kind]) == IMPLICIT
    rnd = cp[CP.round32] > 0.5
    kp = cp[CP.comp:CP.comp + KP.size]
    comp = int(kp[KP.kind])
    dh, on = ob[OB.dhat:OB.dhat + 6], ob[OB.on:OB.on + 6]
    if first:
        st[:ST.ise] = 0.0  # controller state only; metrics survive a resynchronisation
        start_observers(ob, y, np.zeros(6))
        u[0] = ap[P_M] * ap[P_G]
    observe_before_law(ob, kp, use_obs, implicit, first, y, u, ap, lam, alpha, h, vmeas, vhat)
    dr = np.empty(6)
    ddr = np.empty(6)
    reference(traj_kind, traj_p, t, r, dr, ddr)
    acc = np.empty(6)
    stc = int(cp[CP.controller]) == STC
    # Position loop.
    for i in range(3, 6):
        e = r[i] - y[i]
        de = dr[i] - vhat[i]
        if stc:
            acc[i] = stc_accel(e, de, ddr[i], gains[i, 0], gains[i, 1], gains[i, 2], w, i, h)
        else:
            acc[i] = _bsmc_layer(e, de, ddr[i], gains[i, 0], gains[i, 1], gains[i, 2], cp[CP.boundary_layer])
        if comp != NONE:
            acc[i] = compensated_counted(acc[i], i, dh, kp, on, st, ST.comp_events)
    g = ap[P_G]
    phi_d, theta_d, az = _desired_tilt(acc[3], acc[4], acc[5], y[2], g, cp[CP.max_tilt], cp[CP.min_az])
    acc[5] = az - g
    kind = int(cp[CP.differentiator])
    _shape(st, 0, phi_d, h, first, kind, cp[CP.filter_omega], cp[CP.filter_zeta], cp[CP.std_lipschitz])
    _shape(st, 1, theta_d, h, first, kind, cp[CP.filter_omega], cp[CP.filter_zeta], cp[CP.std_lipschitz])
    for j in range(2):
        b = ST.filt + 3 * j
        r[j], dr[j], ddr[j] = st[b], st[b + 1], st[b + 2]
    # Attitude loop.
    for i in range(3):
        e = r[i] - y[i]
        de = dr[i] - vhat[i]
        if stc:
            acc[i] = stc_accel(e, de, ddr[i], gains[i, 0], gains[i, 1], gains[i, 2], w, i, h)
        else:
            acc[i] = bsmc_accel(e, de, ddr[i], gains[i, 0], gains[i, 1], gains[i, 2])
        if comp != NONE:
            acc[i] = compensated_counted(acc[i], i, dh, kp, on, st, ST.comp_events)
    paper_inputs(y, vhat, acc, ap, u)
    # Limits, then the command exactly as it will be applied (float32 on the wire).
    tmax = cp[CP.thrust_max]
    u[0] = _r32(clamp(u[0], 0.0, tmax) / tmax, rnd) * tmax
    for j in range(3):
        lim = cp[CP.torque_max + j]
        u[1 + j] = _r32(clamp(u[1 + j], -lim, lim) / lim, rnd) * lim
    ux, uy = thrust_direction(y[0], y[1], y[2])
    u[4] = ux
    u[5] = uy
    for j in range(4):
        wrench[j] = u[j]
    observe_after_law(ob, kp, use_obs, implicit, y, u, ap, lam, alpha, h)
    # Metrics from what the controller saw.
    for i in range(6):
        e = r[i] - y[i]
        st[ST.ise + i] += e * e * h
        st[ST.iae + i] += abs(e) * h
        st[ST.sse + i] += e * e
    st[ST.n] += 1.0
    if t >= cp[CP.late_start]:
        ex, ey, ez = r[3] - y[3], r[4] - y[4], r[5] - y[5]
        st[ST.late_sse] += ex * ex + ey * ey + ez * ez
        st[ST.late_n] += 1.0


@dataclass
class CascadeController:
    """Python holder of one cascade: configuration, packed arrays, state and outputs.

    Parameters
    ----------
    airframe : Airframe
    trajectory : trajectories.Trajectory
    config : CascadeConfig
    thrust_scale_n, torque_scale_nm : the vehicle's normalisation limits (default: airframe's).
    """

    airframe: Airframe
    trajectory: object
    config: CascadeConfig = field(default_factory=CascadeConfig)
    thrust_scale_n: float | None = None
    torque_scale_nm: tuple | None = None

    def __post_init__(self) -> None:
        ts = self.airframe.max_thrust_n if self.thrust_scale_n is None else self.thrust_scale_n
        qs = self.airframe.max_torque_nm if self.torque_scale_nm is None else self.torque_scale_nm
        self.thrust_scale_n, self.torque_scale_nm = float(ts), tuple(float(v) for v in qs)
        self.buf = np.zeros(CB.size)  # every array below is a view of its slot (CB)
        v = lambda name: field_view(self.buf, CB, name)  # noqa: E731
        self.cp, self.lam, self.alpha, self.ap = v("cp"), v("lam"), v("alpha"), v("ap")
        self.traj_p, self.state, self.y, self.vmeas = v("traj_p"), v("st"), v("y"), v("vmeas")
        self.r, self.vhat, self.wrench = v("r"), v("vhat"), v("wrench")
        self.gains = v("gains").reshape(6, 3)
        self.cp[:] = self.config.packed(self.airframe, self.thrust_scale_n, self.torque_scale_nm)
        self.gains[:] = self.config.gains_array()
        self.lam[:], self.alpha[:] = self.config.sto_lambda, self.config.sto_alpha
        self.ap[:] = self.airframe.as_array()
        self.set_trajectory(self.trajectory)
        self.started = False

    def set_trajectory(self, trajectory) -> None:
        """Track `trajectory` (a Trajectory or reference.Segment) from the next step on, on the
        caller's clock `t_s`; the observer, filters and metrics keep their state."""
        self.trajectory = trajectory
        self.traj_kind = int(trajectory.code)
        p = trajectory.as_array()  # into the slot, zero-padded (the kernel reads p by index)
        self.traj_p[:] = 0.0
        self.traj_p[:p.size] = p
        self.buf[CB.traj_kind] = self.traj_kind

    @property
    def position_estimate(self) -> np.ndarray:
        """STO estimates of [phi theta psi x y z] (a view into the state)."""
        return self.state[ST.obs + OB.z1h:ST.obs + OB.z1h + 6]

    @property
    def disturbance_estimate(self) -> np.ndarray:
        """The estimate d_hat the compensation uses (zeros when it is off)."""
        return self.state[ST.obs + OB.dhat:ST.obs + OB.dhat + 6]

    def reset(self, metrics: bool = True) -> None:
        """Forget the observer and filters (the next step restarts them); optionally the metrics."""
        self.started = False
        if metrics:
            self.state[:] = 0.0

    def step(self, y: np.ndarray, vmeas: np.ndarray, t_s: float, h_s: float) -> np.ndarray:
        """One control step; returns the wrench [thrust_n, tau_roll, tau_pitch, tau_yaw] (FLU)."""
        cascade_step(self.cp, self.gains, self.lam, self.alpha, self.ap, self.traj_kind,
                     self.traj_p, self.state, y, vmeas, t_s, h_s, not self.started,
                     self.r, self.vhat, self.wrench)
        self.started = True
        return self.wrench

    def metrics(self) -> dict:
        """ISE, IAE, RMS per state and the 3-D position RMS over t >= late_start_s."""
        st = self.state
        n = max(st[ST.n], 1.0)
        out = {"ise": {}, "iae": {}, "rms": {}}
        for i, name in enumerate(STATE_NAMES):
            out["ise"][name] = float(st[ST.ise + i])
            out["iae"][name] = float(st[ST.iae + i])
            out["rms"][name] = float(math.sqrt(st[ST.sse + i] / n))
        ln = st[ST.late_n]
        out["position_rms_m"] = float(math.sqrt(st[ST.late_sse] / ln)) if ln > 0 else float("nan")
        out["steps"] = int(st[ST.n])
        out["compensation"] = self.config.compensation
        out["compensation_off_events"] = int(st[ST.comp_events])
        return out


_GAIN_FIELDS = {"position": BsmcGains, "attitude": BsmcGains, "yaw": BsmcGains,
                "position_stc": StcGains, "attitude_stc": StcGains, "yaw_stc": StcGains}


def config_from_mapping(data: dict, where: str = "cascade", **overrides) -> CascadeConfig:
    """CascadeConfig from a TOML-style mapping (gain sets as sub-tables), then `overrides`.

    Unknown keys are rejected with a ConfigError naming them.
    """
    from dataclasses import fields as dc_fields

    from .params import from_mapping

    if not isinstance(data, dict):
        raise ConfigError(f"{where} must be a table")
    known = {f.name for f in dc_fields(CascadeConfig)}
    unknown = sorted(set(data) - known)
    if unknown:
        raise ConfigError(f"{where}: unknown key(s) {', '.join(unknown)}; known: {', '.join(sorted(known))}")
    kw = {}
    for k, v in data.items():
        if k in _GAIN_FIELDS:
            if not isinstance(v, dict):
                raise ConfigError(f"{where}.{k} must be a table of gains")
            v = from_mapping(_GAIN_FIELDS[k], v, f"{where}.{k}")
        elif k in ("sto_lambda", "sto_alpha"):
            v = tuple(v) if isinstance(v, list) else (v,) * 6
        elif k == "compensation_bound" and isinstance(v, list):
            v = tuple(v)
        elif isinstance(v, int) and not isinstance(v, bool) and k not in ("controller",):
            v = float(v)
        kw[k] = v
    kw.update({k: v for k, v in overrides.items() if v is not None})
    try:
        return CascadeConfig(**kw)
    except TypeError as exc:
        raise ConfigError(f"{where}: {exc}") from None

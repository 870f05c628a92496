"""Active disturbance compensation: per-channel disturbance estimates and their bounded use.

The paper's BSMC-STO rejects disturbances passively (sec. 5-6: "inherent limitations ...
future work: active disturbance compensation"). Per channel, with z1 measured, z2 its rate and
z2' = f(z, u) + d(t), two estimators of d run at the control step:

``sto`` -- the STO's equivalent output injection. On the sliding set (e1 = e2 = 0) the
    observer's z2 equation z2h' = f + alpha sign(e1) must reproduce z2' = f + d, so the *mean*
    of the injection alpha sign(e1) is d. The explicit STO switches that term +-alpha every few
    steps, so it is low-pass filtered: d_hat' = (alpha s - d_hat) / tau, discretised backward
    (d_hat += h / (tau + h) (alpha s - d_hat), stable for any h). With the implicit STO, s is the
    set-valued sign solved at the new error, already continuous inside the band; the same filter
    (tau may be 0 there) only removes float32 measurement noise. Default tau = 5 ms: the
    filter's lag costs a residual of about omega tau |d| (3 % at 1 Hz), while its ripple at the
    1e-4 s engine step is alpha h / tau = 0.16 m/s^2 at 5 kHz, which the double integrator does
    not pass. It needs |d| < alpha (8) to stay in the sliding mode.

``eso`` -- an extended (third-order) super-twisting observer with the disturbance as a state,
    Levant's non-recursive second-order robust exact differentiator around the known model:

        e = z1 - z1h
        z1h' = z2h + 2.00 L^(1/3) |e|^(2/3) sign(e)
        z2h' = f + z3h + 2.12 L^(2/3) |e|^(1/3) sign(e)
        z3h' = 1.10 L sign(e)

    z3h converges in finite time to d whenever |d'| <= L: no filter lag at all. L = 30 covers
    the strong suite (2 sin(2 pi t): |d'| <= 12.6; a 3 m/s^2 0.5 s 1-cos gust: 18.8); a larger
    L follows faster disturbances at the price of more noise in z3h (it scales as L^(2/3)).
    It replaces the STO (z2h is also its velocity estimate) and runs explicit Euler at the
    control step in both observer settings.

Compensation: the controller's desired acceleration of channel i becomes
acc_i - clamp(d_hat_i, -bound_i, bound_i). A channel starts WAITING and turns ON once its
observer's output error has stayed below `gate` (1e-3 rad or m) for `gate_s` (0.2 s): the
injection is d only on the sliding set, and from a wrong start (the paper's case 2: 0.1 off)
both observers' estimates peak while they converge, and e1 crosses zero on the way. If an
estimate is not finite or exceeds `divergence` (an observer that lost the sliding mode, a
broken sensor), that channel goes OFF for the rest of the run and the event is counted.

Defaults. Paper model (scenario `[controller]`): bound 5 (the suite peaks at 3), divergence 50.
Cascade (`[cascade]`): bound 20 rad/s^2 on the attitude channels (a 0.2 N m roll torque on the
paper's airframe is 17 rad/s^2) and 5 m/s^2 on the position channels (a 30 %-of-weight gust is
2.9 m/s^2; a wrong estimate can tilt the thrust by half a g at most), divergence 100.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from .kernel_cache import njit

from .kernel_util import clamp, packed_layout, sign
from .model import known_accel
from .observer import sto_explicit_step, sto_implicit_step
from .params import ConfigError

NONE, STO, ESO = 0, 1, 2
COMPENSATIONS = {"none": NONE, "sto": STO, "eso": ESO}
# Levant's non-recursive coefficients for the second-order differentiator (n = 2).
ESO_K1, ESO_K2, ESO_K3 = 2.0, 2.12, 1.1

# Packed compensation parameters (what the kernels read).
KP = packed_layout("KP", ("kind", ("bound", 6), "divergence", "filter_s", "eso_lipschitz",
                          "gate", "gate_s"))
# Per-channel compensation state (`on` arrays): waiting for the observer, on, switched off.
WAITING, ON, OFF = 0.0, 1.0, -1.0
# The estimators' packed state (one float64[OB.size] per loop): the STO, the ESO beside it,
# the estimate used, the per-channel switch and the time its gate has been held.
OB = packed_layout("OB", (("z1h", 6), ("z2h", 6), ("z1e", 6), ("z2e", 6), ("z3h", 6),
                          ("dhat", 6), ("on", 6), ("gate_in", 6)))


@dataclass(frozen=True)
class CompensationConfig:
    """Which estimate is subtracted and how it is bounded (module docstring for the why).

    kind: none | sto | eso. bound: |d_hat| used, a number or six numbers per channel
    [phi theta psi x y z] (rad/s^2, m/s^2). divergence: beyond it the channel is switched off.
    filter_s: the STO injection's low-pass time constant. eso_lipschitz: L >= |d'| of the ESO.
    """

    kind: str = "none"
    bound: float | tuple = 5.0
    divergence: float = 50.0
    filter_s: float = 0.005
    eso_lipschitz: float = 30.0
    gate: float = 1e-3
    gate_s: float = 0.2
    where: str = "controller"

    def __post_init__(self) -> None:
        w = self.where
        if self.kind not in COMPENSATIONS:
            raise ConfigError(f"{w}.compensation must be one of {', '.join(COMPENSATIONS)}, "
                              f"got {self.kind!r}")
        b = self.bound_array()
        if not np.all(b > 0):
            raise ConfigError(f"{w}.compensation_bound must be > 0, got {self.bound!r}")
        for name, key, lo_ok in (("divergence", "compensation_divergence", False),
                                 ("filter_s", "compensation_filter_s", True),
                                 ("eso_lipschitz", "eso_lipschitz", False),
                                 ("gate", "compensation_gate", False),
                                 ("gate_s", "compensation_gate_s", True)):
            v = getattr(self, name)
            if (isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v)
                    or v < 0 or (v == 0 and not lo_ok)):
                raise ConfigError(f"{w}.{key} must be a finite number {'>=' if lo_ok else '>'} 0, "
                                  f"got {v!r}")
        if not self.divergence > b.max():
            raise ConfigError(f"{w}.compensation_divergence ({self.divergence!r}) must exceed "
                              f"the bound ({b.max()!r})")

    def bound_array(self) -> np.ndarray:
        v = self.bound
        ok_num = lambda x: isinstance(x, (int, float)) and not isinstance(x, bool)  # noqa: E731
        if ok_num(v):
            arr = np.full(6, float(v))
        elif isinstance(v, (list, tuple)) and len(v) == 6 and all(ok_num(x) for x in v):
            arr = np.array(v, dtype=np.float64)
        else:
            raise ConfigError(f"{self.where}.compensation_bound must be a number or six numbers, "
                              f"got {v!r}")
        if not np.all(np.isfinite(arr)):
            raise ConfigError(f"{self.where}.compensation_bound must be finite, got {v!r}")
        return arr

    def packed(self) -> np.ndarray:
        kp = np.zeros(KP.size)
        kp[KP.kind] = COMPENSATIONS[self.kind]
        kp[KP.bound:KP.bound + 6] = self.bound_array()
        kp[KP.divergence] = self.divergence
        kp[KP.filter_s] = self.filter_s
        kp[KP.eso_lipschitz] = self.eso_lipschitz
        kp[KP.gate] = self.gate
        kp[KP.gate_s] = self.gate_s
        return kp


def config_of(cfg, where: str) -> CompensationConfig:
    """The CompensationConfig of a configuration holding the flat `compensation*` fields
    (scenario.ControllerConfig, cascade.CascadeConfig), validated, errors naming `where`."""
    return CompensationConfig(cfg.compensation, cfg.compensation_bound,
                              cfg.compensation_divergence, cfg.compensation_filter_s,
                              cfg.eso_lipschitz, cfg.compensation_gate, cfg.compensation_gate_s,
                              where=where)


@njit(cache=True)
def lowpass_step(dh, inj, tau, h) -> None:
    """d_hat += h/(tau + h) (inj - d_hat), per channel (backward Euler of a first-order lag)."""
    a = h / (tau + h)
    for i in range(dh.shape[0]):
        dh[i] += a * (inj[i] - dh[i])


@njit(cache=True)
def eso_step(z1h, z2h, z3h, z1, f, lip, h) -> None:
    """One explicit-Euler step of the extended STO (in place), from z1(t_k) and f(t_k)."""
    l13 = lip ** (1.0 / 3.0)
    l23 = l13 * l13
    for i in range(z1h.shape[0]):
        e = z1[i] - z1h[i]
        a = abs(e)
        s = sign(e)
        c = a ** (1.0 / 3.0)
        d1 = z2h[i] + ESO_K1 * l13 * c * c * s
        d2 = f[i] + z3h[i] + ESO_K2 * l23 * c * s
        z3h[i] += h * ESO_K3 * lip * s
        z1h[i] += h * d1
        z2h[i] += h * d2


@njit(cache=True)
def gate_step(on, t_in, z1, z1h, kp, h) -> None:
    """A waiting channel turns on once its observer's output error |z1 - z1h| has stayed below
    `gate` for `gate_s` (t_in: time inside, per channel).

    The injection equals d only on the sliding set e1 = 0, and the ESO's estimates peak while it
    converges from a wrong start (e1 crosses zero on the way): before that they are not used.
    """
    for i in range(on.shape[0]):
        if on[i] != WAITING:
            continue
        if abs(z1[i] - z1h[i]) < kp[KP.gate]:
            t_in[i] += h
            if t_in[i] >= kp[KP.gate_s]:
                on[i] = ON
        else:
            t_in[i] = 0.0


@njit(cache=True)
def compensated(acc: float, i: int, dh, kp, on) -> float:
    """acc - clamp(d_hat_i, +-bound_i) while channel i is on; a diverged estimate turns it off.

    on: float[6] of WAITING / ON / OFF; returns the acceleration to use. A channel that goes OFF
    stays off (`off_events` counts them).
    """
    if on[i] != ON:
        return acc
    d = dh[i]
    if not math.isfinite(d) or abs(d) > kp[KP.divergence]:
        on[i] = OFF
        return acc
    b = kp[KP.bound + i]
    return acc - clamp(d, -b, b)


@njit(cache=True)
def compensated_counted(acc: float, i: int, dh, kp, on, counter, k: int) -> float:
    """`compensated`, adding 1 to counter[k] when it switches channel i off."""
    was_on = on[i] == ON
    out = compensated(acc, i, dh, kp, on)
    if was_on and on[i] == OFF:
        counter[k] += 1.0
    return out


@njit(cache=True)
def start_observers(ob, z1h0, z2h0) -> None:
    """Both observers from the same initial estimates; compensation waiting, no estimate."""
    ob[:] = 0.0
    for i in range(6):
        ob[OB.z1h + i] = z1h0[i]
        ob[OB.z1e + i] = z1h0[i]
        ob[OB.z2h + i] = z2h0[i]
        ob[OB.z2e + i] = z2h0[i]


@njit(cache=True)
def observe_before_law(ob, kp, use_obs, implicit, first, y, u, ap, lam, alpha, h, vmeas, vhat):
    """The estimation that precedes the control law, one control step, in place on `ob`.

    The implicit STO steps on the new measurement y (from the last applied input u), then the
    gate, then the rates the law uses: the STO's (the ESO's once its channel is on) or vmeas.
    With kind none and use_obs this is exactly the paper scheme's implicit step.
    """
    comp = int(kp[KP.kind])
    eso = comp == ESO
    z1h, z2h = ob[OB.z1h:OB.z1h + 6], ob[OB.z2h:OB.z2h + 6]
    on = ob[OB.on:OB.on + 6]
    if (use_obs or comp == STO) and implicit and not first:
        f, inj = np.empty(6), np.empty(6)
        known_accel(y, z2h, u, ap, f)
        sto_implicit_step(z1h, z2h, y, f, lam, alpha, h, inj)
        if comp == STO:
            lowpass_step(ob[OB.dhat:OB.dhat + 6], inj, kp[KP.filter_s], h)
    if comp != NONE:
        gate_step(on, ob[OB.gate_in:OB.gate_in + 6], y, ob[OB.z1e:OB.z1e + 6] if eso else z1h,
                  kp, h)
    for i in range(6):
        if not use_obs:
            vhat[i] = vmeas[i]
        elif eso and on[i] == ON:  # the ESO's rates once it has converged (no chattering)
            vhat[i] = ob[OB.z2e + i]
        else:
            vhat[i] = z2h[i]


@njit(cache=True)
def observe_after_law(ob, kp, use_obs, implicit, y, u, ap, lam, alpha, h) -> None:
    """The estimation that follows the law (the input u of this step known): the ESO and the
    explicit STO step from y(t_k) to t_{k+1}."""
    comp = int(kp[KP.kind])
    f = np.empty(6)
    if comp == ESO:
        z2e, z3h = ob[OB.z2e:OB.z2e + 6], ob[OB.z3h:OB.z3h + 6]
        known_accel(y, z2e, u, ap, f)
        eso_step(ob[OB.z1e:OB.z1e + 6], z2e, z3h, y, f, kp[KP.eso_lipschitz], h)
        ob[OB.dhat:OB.dhat + 6] = z3h
    if (use_obs or comp == STO) and not implicit:
        inj = np.empty(6)
        z2h = ob[OB.z2h:OB.z2h + 6]
        known_accel(y, z2h, u, ap, f)
        sto_explicit_step(ob[OB.z1h:OB.z1h + 6], z2h, y, f, lam, alpha, h, inj)
        if comp == STO:
            lowpass_step(ob[OB.dhat:OB.dhat + 6], inj, kp[KP.filter_s], h)


def off_events(on: np.ndarray) -> int:
    """Channels whose compensation was switched off (observer divergence)."""
    return int(np.sum(np.asarray(on) == OFF))

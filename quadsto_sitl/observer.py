"""Super-twisting observer (STO, paper sec. 3), per channel, in two discretisations.

Continuous form, with measured z1, estimate (z1h, z2h) and the known dynamics f at the estimate:

    e1 = z1 - z1h
    z1h' = z2h + lam sqrt|e1| sign(e1)
    z2h' = f + alpha sign(e1)

`sto_explicit_step` is the paper's explicit Euler. At 1-4 ms steps its sign term injects
alpha*h of velocity error every step and chatters (shared/MODEL.md). `sto_implicit_step` is the
implicit discretisation of Brogliato, Polyakov and Efimov (IEEE TAC 2020): the sign term is
evaluated at the new error, a set-valued inclusion with a closed-form solution, so inside the
sliding band the correction is proportional instead of +-alpha*h: no chattering at any step.
"""

from __future__ import annotations

import math

from .kernel_cache import njit

from .kernel_util import sign


@njit(cache=True)
def sto_explicit_step(z1h, z2h, z1, f, lam, alpha, h, inj) -> None:
    """One explicit-Euler step of the STO (in place): estimates at t_k -> t_{k+1} from z1(t_k).

    inj: out, the output injection alpha sign(e1) of the step (its mean is the disturbance).
    """
    for i in range(z1h.shape[0]):
        e = z1[i] - z1h[i]
        s = sign(e)
        inj[i] = alpha[i] * s
        z1h[i] += h * (z2h[i] + lam[i] * math.sqrt(abs(e)) * s)
        z2h[i] += h * (f[i] + inj[i])


@njit(cache=True)
def sto_implicit_step(z1h, z2h, z1, f, lam, alpha, h, inj) -> None:
    """One implicit step (in place): estimates at t_k -> t_{k+1} using z1(t_{k+1}).

    Solves  z1h+ = z1h + h z2h+ + h lam sqrt|e+| s,  z2h+ = z2h + h f + h alpha s,
    e+ = z1 - z1h+,  s in Sign(e+)  exactly. inj: out, alpha s (continuous inside the band).
    """
    for i in range(z1h.shape[0]):
        ebar = z1[i] - z1h[i] - h * z2h[i] - h * h * f[i]
        ha2 = h * h * alpha[i]
        if abs(ebar) <= ha2:
            s = ebar / ha2 if ha2 > 0.0 else 0.0
            w = 0.0
        else:
            s = sign(ebar)
            hl = h * lam[i]
            w = 0.5 * (-hl + math.sqrt(hl * hl + 4.0 * (abs(ebar) - ha2)))
        inj[i] = alpha[i] * s
        z2h[i] += h * f[i] + h * alpha[i] * s
        z1h[i] += h * z2h[i] + h * lam[i] * w * s


EXPLICIT, IMPLICIT = 0, 1
KINDS = {"explicit": EXPLICIT, "implicit": IMPLICIT}

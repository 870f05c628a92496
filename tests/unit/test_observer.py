"""Super-twisting observer: finite-time convergence on a known system, both discretisations."""

import math

import numpy as np
import pytest

from quadsto_sitl.observer import sto_explicit_step, sto_implicit_step


def _run(step, h, t_end=4.0, lam=16.0, alpha=8.0, disturbance=True):
    """Plant: x'' = -x + d(t) with |d'| bounded; the observer knows f = -x, not d."""
    n = int(round(t_end / h))
    x, v = 1.0, 0.0
    z1h = np.array([1.2])  # 0.2 off in position
    z2h = np.array([-0.5])  # 0.5 off in velocity
    lamv, alv = np.array([lam]), np.array([alpha])
    inj = np.zeros(1)
    err = np.empty(n)
    for k in range(n):
        t = k * h
        d = 0.5 * math.sin(t) if disturbance else 0.0
        f = np.array([-x])
        if step is sto_explicit_step:
            step(z1h, z2h, np.array([x]), f, lamv, alv, h, inj)
            a = -x + d
            x, v = x + h * v, v + h * a
        else:
            a = -x + d
            x, v = x + h * v, v + h * a
            step(z1h, z2h, np.array([x]), np.array([-x]), lamv, alv, h, inj)
        err[k] = z2h[0] - v
    return err


def test_explicit_converges_in_finite_time_at_small_step():
    err = _run(sto_explicit_step, 1e-4)
    n = len(err)
    assert abs(err[0]) > 0.3
    # after the reaching phase the velocity error is small and stays small
    assert np.max(np.abs(err[n // 2:])) < 0.01


def test_implicit_converges_and_does_not_chatter_at_4ms():
    err_i = _run(sto_implicit_step, 4e-3)
    err_e = _run(sto_explicit_step, 4e-3)
    tail_i = np.abs(err_i[len(err_i) // 2:])
    tail_e = np.abs(err_e[len(err_e) // 2:])
    assert tail_i.max() < 0.02
    assert np.sqrt(np.mean(tail_i ** 2)) < 0.5 * np.sqrt(np.mean(tail_e ** 2))


def test_implicit_error_is_smooth_where_explicit_chatters():
    # Chattering = the error's total variation over the tail, far above its net change.
    tail_i = _run(sto_implicit_step, 4e-3, disturbance=False)[500:]
    tail_e = _run(sto_explicit_step, 4e-3, disturbance=False)[500:]
    tv_i = np.sum(np.abs(np.diff(tail_i)))
    tv_e = np.sum(np.abs(np.diff(tail_e)))
    assert np.max(np.abs(tail_i)) < 0.01
    assert tv_i < 0.1 * tv_e


@pytest.mark.parametrize("step", [sto_explicit_step, sto_implicit_step])
def test_steps_are_in_place_and_per_channel(step):
    z1h, z2h = np.zeros(3), np.zeros(3)
    inj = np.full(3, np.nan)
    step(z1h, z2h, np.array([1.0, 0.0, -1.0]), np.zeros(3), np.full(3, 16.0), np.full(3, 8.0), 1e-3,
         inj)
    assert z1h[0] > 0 and z1h[2] < 0 and z1h[1] == 0
    assert z2h[0] > 0 and z2h[2] < 0 and z2h[1] == 0
    assert inj[0] > 0 and inj[2] < 0 and inj[1] == 0 and abs(inj[0]) <= 8.0

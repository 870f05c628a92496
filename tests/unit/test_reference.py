"""Smooth references (quadsto_sitl.reference): goals reached, limits kept, re-planning smooth."""

from __future__ import annotations

import math

import numpy as np
import pytest

from quadsto_sitl.params import ConfigError
from quadsto_sitl.reference import Limits, hold, plan

LIM = Limits(horizontal_mps=2.0, up_mps=1.0, down_mps=0.5, horizontal_mps2=1.0,
             vertical_mps2=2.0, yaw_rate_radps=0.5)


def _sample(seg, t0, t1, n=400):
    ts = np.linspace(t0, t1, n)
    out = [seg.evaluate(t) for t in ts]
    return ts, np.array([o[0] for o in out]), np.array([o[1] for o in out]), \
        np.array([o[2] for o in out])


def _check_limits(dr, ddr, lim=LIM):
    tol = 1.0 + 1e-3
    assert np.all(np.hypot(dr[:, 3], dr[:, 4]) <= lim.horizontal_mps * tol)
    assert np.all(dr[:, 5] <= lim.up_mps * tol) and np.all(-dr[:, 5] <= lim.down_mps * tol)
    assert np.all(np.hypot(ddr[:, 3], ddr[:, 4]) <= lim.horizontal_mps2 * tol)
    assert np.all(np.abs(ddr[:, 5]) <= lim.vertical_mps2 * tol)
    assert np.all(np.abs(dr[:, 2]) <= lim.yaw_rate_radps * tol)


def test_position_goal_from_rest_reached_within_limits():
    seg = plan(3.0, LIM, start=([0.0, 0.0, 0.0, 0.0], [0.0] * 4), position=[1.0, 10.0, -4.0, 5.0])
    ts, r, dr, ddr = _sample(seg, 3.0, seg.end_s + 1.0)
    _check_limits(dr, ddr)
    np.testing.assert_allclose(r[-1, 2:6], [1.0, 10.0, -4.0, 5.0], atol=1e-9)
    np.testing.assert_allclose(dr[-1, 2:6], 0.0, atol=1e-9)
    assert np.all(r[:, 0:2] == 0.0)  # roll/pitch come from the position loop
    # The limits bind: the horizontal speed reaches at least 80 % of the cruise speed.
    assert np.max(np.hypot(dr[:, 3], dr[:, 4])) > 0.8 * LIM.horizontal_mps
    assert seg.evaluate(2.0)[0][3] == 0.0  # before t0: the start value


def test_replanning_is_continuous_and_velocity_goal_cruises():
    a = plan(0.0, LIM, start=([0.0] * 4, [0.0] * 4), position=[0.0, 20.0, 0.0, 3.0])
    b = plan(4.0, LIM, previous=a, velocity=[0.0, 0.0, 1.5, -0.2])
    ra, dra, dda = a.evaluate(4.0)
    rb, drb, ddb = b.evaluate(4.0)
    np.testing.assert_allclose(rb[2:6], ra[2:6], atol=1e-9)
    np.testing.assert_allclose(drb[2:6], dra[2:6], atol=1e-9)
    np.testing.assert_allclose(ddb[2:6], dda[2:6], atol=1e-9)
    ts, r, dr, ddr = _sample(b, 4.0, b.end_s + 2.0)
    _check_limits(dr, ddr)
    np.testing.assert_allclose(dr[-1, 2:6], [0.0, 0.0, 1.5, -0.2], atol=1e-9)


def test_velocity_goal_is_clamped_and_yaw_takes_the_short_way():
    seg = plan(0.0, LIM, start=([3.0, 0, 0, 0], [0.0] * 4), velocity=[0.0, 9.0, 0.0, 9.0])
    assert seg.final_rate[1] == pytest.approx(2.0) and seg.final_rate[3] == pytest.approx(1.0)
    seg = plan(0.0, LIM, start=([3.0, 0, 0, 0], [0.0] * 4), position=[-3.0, math.nan, 0, 0])
    assert seg.goal()[0] == pytest.approx(-3.0 + 2 * math.pi)  # 0.28 rad, not 6 rad back
    assert seg.goal()[1] == 0.0  # NaN keeps the start value


def test_hold_and_bad_inputs():
    h = hold(1.0, [0.5, 1.0, 2.0, 3.0])
    r, dr, _ = h.evaluate(7.0)
    assert list(r[2:6]) == [0.5, 1.0, 2.0, 3.0] and not np.any(dr)
    with pytest.raises(ValueError):
        plan(0.0, LIM, start=([0.0] * 4, [0.0] * 4))
    with pytest.raises(ConfigError):
        Limits(horizontal_mps=math.nan)
    assert LIM.with_horizontal_speed(-1.0) is LIM
    assert LIM.with_horizontal_speed(3.0).horizontal_mps == 3.0

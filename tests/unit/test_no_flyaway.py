"""No flyaway under valid setpoints (issue 20 #3), socket-free: the planner, the mode machine and
the onboard autopilot on a real VehicleCore.

The planner (quadsto_sitl.reference.plan) is what every position/velocity goal goes through
(offboard setpoints, DO_REPOSITION, takeoff, land, RTL, mission legs). Moving up at 2.9 m/s
to a goal below it used to give a ~800 s segment that climbed on (one quintic cannot slow and
come back within a 1.5 m/s descent limit). Property: from any start (a previous path at any
time, or a measured state beyond the limits, as after attitude, rate or actuator setpoints)
to any finite goal (velocities up to 1e300), the reference stays within the limits raised to
the start's own speeds and accelerations, and reaches the goal within a bounded time.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from quadsto_sitl.reference import Limits, clamp_rates, plan
from vehicle.modes import Attitude, External, FlightModes, GoTo, Mode, Sample, Velocity

from test_flight_modes import Flight, _mission, _params, _raw

LIM = Limits()  # the MPC_* defaults: 5, 3, 1.5 m/s, 3, 4 m/s^2, 45 deg/s
huge = st.floats(-1e300, 1e300, allow_nan=False)
pos = st.floats(-1e4, 1e4, allow_nan=False)


def _bounds(p, v0, a0, lim=LIM):
    return (max(lim.horizontal_mps, math.hypot(v0[1], v0[2])), max(lim.up_mps, v0[3]),
            max(lim.down_mps, -v0[3]), max(lim.horizontal_mps2, math.hypot(a0[1], a0[2])),
            max(lim.vertical_mps2, abs(a0[3])), max(lim.yaw_rate_radps, abs(v0[0])))


def _check(path, t0, goal_kind, goal, lim=LIM):
    """Within the (start-raised) limits on a dense sampling; the goal reached at the end."""
    r0, v0, a0 = (x[2:6] for x in path.evaluate(t0))
    b = _bounds(r0, v0, a0, lim)
    tol = 1.02  # the planner checks 64 samples a segment; between them a little more
    for seg in path.segments:
        for t in np.linspace(seg.t0_s, seg.end_s, 200):
            _, dr, ddr = path.evaluate(t)
            v, a = dr[2:6], ddr[2:6]
            assert math.hypot(v[1], v[2]) <= b[0] * tol + 1e-9
            assert v[3] <= b[1] * tol + 1e-9 and -v[3] <= b[2] * tol + 1e-9
            assert math.hypot(a[1], a[2]) <= b[3] * tol + 1e-9
            assert abs(a[3]) <= b[4] * tol + 1e-9 and abs(v[0]) <= b[5] * tol + 1e-9
    r, dr, _ = path.evaluate(path.end_s + 1.0)
    if goal_kind == "position":
        scale = 1.0 + float(np.max(np.abs(goal)))
        np.testing.assert_allclose(r[3:6], goal[1:4], atol=1e-6 * scale)
        np.testing.assert_allclose(dr[2:6], 0.0, atol=1e-6)
    else:
        np.testing.assert_allclose(dr[2:6], clamp_rates(lim, goal), atol=1e-9)
    # bounded: braking from the start's speed, then flying the distance at the limits
    speed = float(np.max(np.abs(v0))) + 1.0
    dist = (float(np.max(np.abs(goal[1:4] - r0[1:4]))) if goal_kind == "position" else 0.0) \
        + speed * speed
    t_max = 4 * (1.875 * speed / 3.0 + 1.875 * dist / 1.5 + math.sqrt(5.8 * dist / 3.0)) + 5
    assert path.end_s - t0 <= t_max


def test_the_issue_reproduction_climb_then_position_below_comes_back():
    for vz in (2.9, 5.0, 20.0, 1e9):  # paper frame: z up
        climb = plan(0.0, LIM, start=([0, 0, 0, 2.5], [0] * 4), velocity=[0, 0, 0, vz])
        back = plan(3.0, LIM, previous=climb, position=[0, 0, 0, 2.5])
        _check(back, 3.0, "position", np.array([0, 0, 0, 2.5]))
        assert back.end_s - 3.0 < 16.0  # brake (~1.4 s) and descend at 1.5 m/s; was ~800 s
        assert max(back.evaluate(t)[0][5] for t in np.linspace(3, back.end_s, 100)) < 12.0


goal_st = st.tuples(st.sampled_from(["position", "velocity"]), st.tuples(pos, pos, pos, pos),
                    st.tuples(huge, huge, huge, huge))


@settings(max_examples=300, deadline=None)
@given(first=goal_st, second=goal_st, switch=st.floats(0.0, 1.2),
       start_v=st.tuples(st.floats(-3, 3), st.floats(-30, 30), st.floats(-30, 30),
                         st.floats(-30, 30)),
       measured=st.booleans())
def test_every_pair_of_goals_stays_within_limits_and_converges(first, second, switch, start_v,
                                                              measured):
    """Position/velocity then position/velocity, switched at any fraction of the first path;
    or (measured) the second from a measured state at up to 30 m/s per axis (what attitude,
    body-rate and actuator setpoints hand back to the autopilot)."""
    def goal(g):
        kind, p, v = g
        return kind, np.array(p) if kind == "position" else np.array(v)
    k1, g1 = goal(first)
    k2, g2 = goal(second)
    p0 = [0.3, 1.0, -2.0, 3.0]
    if measured:
        prev, t0 = None, 0.0
        kw = {"start": (p0, list(start_v))}
    else:
        prev = plan(0.0, LIM, start=(p0, [0.0] * 4), **{k1: g1})
        t0 = switch * (prev.end_s if math.isfinite(prev.end_s) else 1.0)
        kw = {"previous": prev}
        _check(prev, 0.0, k1, g1)
    path = plan(t0, LIM, **kw, **{k2: g2})
    _check(path, t0, k2, g2)
    if prev is not None:  # continuous across the switch
        for a, b in zip(prev.evaluate(t0), path.evaluate(t0)):
            np.testing.assert_allclose(b[2:6], a[2:6], atol=1e-6 * (1 + np.max(np.abs(a))))


# ------------------------------------------------------------------ the mode machine
KIND_GOALS = {
    "position": ("local", GoTo((1.0, 2.0, -3.0))),
    "velocity": ("local", Velocity((1e9, 0.0, -1e9))),
    "attitude": ("attitude", Attitude(0.45, attitude_ned=(0.1, 0.0, 0.0))),
    "rates": ("attitude", Attitude(0.45, body_rates_frd=(0.0, 0.0, 0.3))),
    "actuator": ("actuator", External()),
}


@pytest.mark.parametrize("a", list(KIND_GOALS))
@pytest.mark.parametrize("b", list(KIND_GOALS))
def test_every_ordered_pair_of_setpoint_kinds_ends_on_the_last_valid_goal(a, b):
    m = FlightModes(_params())
    s = Sample(1.0, armed=True, on_ground=False, position_ned=(0.0, 0.0, -3.0))

    def send(kind, t):
        name, goal = KIND_GOALS[kind]
        here = Sample(t, True, False, (0.0, 0.0, -3.0))
        if name == "actuator":
            return m.actuator_setpoint(here)[1]
        return m.offboard_setpoint(here, name, goal)

    send(a, 1.0)
    assert m.set_mode(Mode.OFFBOARD, s).result == 0
    send(a, 1.05)
    assert m.goal == KIND_GOALS[a][1] and m.mode is Mode.OFFBOARD
    d = send(b, 1.1)
    assert m.goal == KIND_GOALS[b][1] and m.mode is Mode.OFFBOARD
    assert d.goal == (KIND_GOALS[b][1] if a != b else None)  # the same again: nothing new


# ------------------------------------------------------------------ modes entered at speed
def _at_speed(**params) -> Flight:
    """Airborne, then 3 s of OFFBOARD velocity (1e9, 0, -1e9): 5 m/s north, 3 m/s up."""
    f = Flight(MIS_TAKEOFF_ALT=3.0, COM_OF_LOSS_T=0.5, **params)
    m = f.ob.modes
    f.airborne()
    vel = Velocity((1e9, 0.0, -1e9))
    f.do(m.offboard_setpoint(f.ob.sample(), "local", vel))
    assert f.do(m.set_mode(Mode.OFFBOARD, f.ob.sample())) == 0
    for _ in range(60):
        f.do(m.offboard_setpoint(f.ob.sample(), "local", vel))
        f.run(0.05)
    v = f.core.telemetry().local_ned[3:6]
    assert v[0] == pytest.approx(5.0, abs=0.1) and v[2] == pytest.approx(-3.0, abs=0.1)
    return f


@pytest.mark.parametrize("mode", ["hold", "reposition", "rtl", "land", "takeoff", "mission"])
def test_modes_that_replan_entered_at_speed_converge_within_limits(mode):
    from vehicle.telemetry import mavlink as mav
    f = _at_speed(RTL_RETURN_ALT=5.0, COM_DISARM_LAND=0.5)
    if mode == "mission":  # a leg back to a waypoint (the mission then ends in Hold)
        _mission(f, [_raw(mav.MAV_CMD_NAV_WAYPOINT, -2.0, 1.0, 4.0, p2=0.3)])
    m, s = f.ob.modes, f.ob.sample()
    switch = f.ned.copy()
    target = {"reposition": (0.0, 0.0, -4.0), "rtl": (0.0, 0.0, None),
              "land": (None, None, 0.0), "hold": (None, None, None),
              "takeoff": (None, None, -3.0), "mission": (-2.0, 1.0, -4.0)}[mode]
    d = {"hold": lambda: m.set_mode(Mode.HOLD, s),
         "reposition": lambda: m.reposition(s, (0.0, 0.0, -4.0), math.nan, math.nan),
         "rtl": lambda: m.rtl(s), "land": lambda: m.land(s),
         "takeoff": lambda: m.takeoff(s, 3.0), "mission": lambda: m.start_mission(s, None)}[mode]()
    assert f.do(d) == 0
    vh = vup = vdn = 0.0
    still = 0
    for _ in range(400):  # up to 40 s of simulated time
        f.run(0.1)
        v = f.core.telemetry().local_ned[3:6]
        vh, vup, vdn = max(vh, math.hypot(v[0], v[1])), max(vup, -v[2]), max(vdn, v[2])
        still = still + 1 if (np.linalg.norm(v) < 0.05 or not f.core.armed) else 0
        if still >= 10:
            break
    assert still >= 10, f"{mode}: still moving at {v}"
    assert vh <= 5.0 * 1.03 + 0.1 and vup <= 3.0 * 1.03 + 0.1 and vdn <= 1.5 * 1.03 + 0.1
    here = f.ned
    for i, want in enumerate(target):
        if want is not None:
            assert here[i] == pytest.approx(want, abs=0.2), (mode, here)
    if mode == "hold":  # braked: within the braking distances (half speed x the brake time of
        t_brake = max(1.875 * 5.0 / 3.0, 1.875 * 3.0 / 4.0)  # the slower axis, +20 %)
        brake_n, brake_up = 5.0 * t_brake / 2, 3.0 * t_brake / 2
        assert 0.0 < here[0] - switch[0] < 1.2 * brake_n
        assert 0.0 < switch[2] - here[2] < 1.2 * brake_up

"""No flyaway under valid setpoints (issue 20, table item 3 and class 3), in a real flight.

One lockstep quadsto-vehicle, flown over MAVLink by tests/offboard_pilot.py (every wait is on
simulated steps). It first flies the issue's reproduction: OFFBOARD at 2.5 m, a velocity
setpoint vz = -2.9 m/s (then -5, -20, -1e9) for 3 s, then position (0, 0, -2.5) at 20 Hz; the
vehicle used to climb on at 2.9 m/s (to 148 m in 40 s). Then one circuit through every ordered
pair of setpoint kinds (position, velocity, acceleration, attitude, body rates, actuator; an
Eulerian circuit of the complete digraph with loops: 36 legs). Each leg must reach its target
within bounded simulated time, and while the autopilot flies (position, velocity) the speeds
stay within MPC_XY_CRUISE / MPC_Z_VEL_MAX_UP / MPC_Z_VEL_MAX_DN (or, entered faster than those,
never above the entry speed). Acceleration setpoints are ignored by the vehicle (counted, see
vehicle.commands): during their legs the last valid setpoint streams on and is what converges.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import pytest

from offboard_pilot import TICK, Pilot, State, attitude, local
from quadsto_sitl.params import Airframe
from vehicle.launch import Peer, launch_vehicle
from vehicle.telemetry import mavlink

pytestmark = [pytest.mark.sitl]
AF = Airframe()
HOVER = AF.hover_thrust_n / AF.max_thrust_n
H_MPS, UP_MPS, DN_MPS = 5.0, 3.0, 1.5     # MPC_XY_CRUISE, MPC_Z_VEL_MAX_UP, _DN (defaults)
EVERY = 12                                # steps between setpoints: 20.8 Hz at 4 ms
STEPS_S = 250                             # steps per simulated second
SETTLE = 25                               # a target is reached when held this many steps
KINDS = ("position", "velocity", "acceleration", "attitude", "rates", "actuator")
VALUES = {  # cycled per visit; velocities above the limits are flown at the limits
    "position": [(0.0, 0.0, -3.0), (4.0, -3.0, -4.0), (-3.0, 2.0, -3.5), (2.0, 2.0, -5.0),
                 (-2.0, -2.0, -3.0), (0.0, 0.0, -2.5)],
    "velocity": [(1e9, 0.0, 0.0), (0.0, 0.0, -1e9), (0.0, -3.0, 0.5), (-1e9, 1e9, 0.0),
                 (3.0, 0.0, -1.0), (0.0, 0.0, 0.0)],
    "acceleration": [(0.0, 0.0, -1e9), (1e9, 0.0, 0.0), (0.0, 3.0, 0.0)],
    "attitude": [(0.1, 0.0, 0.3), (0.0, -0.1, -0.3), (0.05, 0.05, 0.0)],
    "rates": [(0.0, 0.0, 0.3), (0.0, 0.0, -0.3), (0.0, 0.0, 0.0)],
    "actuator": [(0.0, 0.0, 0.0, HOVER), (0.0, 0.0, 0.0, 1.02 * HOVER)],
}


@dataclass(frozen=True)
class Leg:
    kind: str
    value: tuple


def circuit(kinds=KINDS) -> list[str]:
    """An Eulerian circuit (Hierholzer) of the complete digraph with loops on `kinds`, from
    and back to kinds[0]: consecutive entries give every ordered pair exactly once."""
    out_edges = {k: list(kinds) for k in kinds}
    stack, path = [kinds[0]], []
    while stack:
        if out_edges[stack[-1]]:
            stack.append(out_edges[stack[-1]].pop())
        else:
            path.append(stack.pop())
    return path[::-1]


def clamped(v: tuple) -> tuple:
    """A NED velocity within the limits, as the vehicle flies it."""
    n = math.hypot(v[0], v[1])
    s = min(1.0, H_MPS / n) if n > 0 else 1.0
    return (v[0] * s, v[1] * s, min(max(v[2], -UP_MPS), DN_MPS))


def _message(leg: Leg):
    if leg.kind in ("position", "velocity", "acceleration"):
        return local(leg.kind, leg.value)
    if leg.kind == "attitude":
        tilt = math.cos(leg.value[0]) * math.cos(leg.value[1])
        return attitude(HOVER / tilt, *leg.value)
    if leg.kind == "rates":
        return attitude(HOVER, rates=leg.value)
    return None  # actuator: the tick carries the controls


def _error(leg: Leg, s: State, entry: State) -> float:
    if leg.kind == "position":
        return max(math.dist(s.position, leg.value) / 0.15, math.hypot(*s.velocity) / 0.1)
    if leg.kind == "velocity":
        return math.dist(s.velocity, clamped(leg.value)) / 0.1
    if leg.kind == "attitude":
        return max(abs(s.attitude[0] - leg.value[0]), abs(s.attitude[1] - leg.value[1]),
                   abs(math.remainder(s.attitude[2] - leg.value[2], 2 * math.pi))) / 0.03
    if leg.kind == "rates":
        return max(abs(a - b) for a, b in zip(s.rates, leg.value)) / 0.03
    # actuator: zero torque, so the body rates stay what they were (nothing else steers)
    return max(abs(a - b) for a, b in zip(s.rates, entry.rates)) / 0.02


class Flight:
    """The pilot plus what the legs found (each failure message names the leg)."""

    def __init__(self, pilot: Pilot) -> None:
        self.p = pilot
        self.valid: Leg | None = None  # the last valid setpoint (what must converge)

    def fly(self, leg: Leg, max_s: float, fixed_s: float | None = None) -> list[State]:
        """Stream `leg` (20 Hz) until its target (the last valid one for an ignored kind) is
        held SETTLE steps, or for fixed_s; fails past max_s simulated seconds."""
        if leg.kind != "acceleration":
            self.valid = leg
        target = self.valid
        msg, held = _message(leg), _message(target)
        controls = target.value if target.kind == "actuator" else TICK
        start = self.p.now()
        states, good = [start], 0
        for i in range(int(max_s * STEPS_S)):
            sp = msg if i % EVERY == 0 else (held if i % EVERY == EVERY // 2 and
                                             leg.kind == "acceleration" else None)
            s = self.p.step(sp, controls)
            states.append(s)
            assert s.position[2] < -0.3, f"{leg}: at {s.t_s:.2f} s down to {-s.position[2]} m"
            if fixed_s is not None:
                if i + 1 >= fixed_s * STEPS_S:
                    assert _error(target, s, start) <= 1.0, f"{leg} -> {target}: not reached: {s}"
                    break
                continue
            good = good + 1 if _error(target, s, start) <= 1.0 else 0
            if good >= SETTLE:
                break
        else:
            pytest.fail(f"{leg} (target {target}): not reached in {max_s} s: {states[-1]}")
        if target.kind in ("position", "velocity"):
            _within_limits(leg, states)
        return states


def _within_limits(leg: Leg, states: list[State], margin_mps: float = 0.1) -> None:
    """Speeds within the limits (3 % + margin_mps for tracking), or the entry speed if above
    (entered from an attitude, rate or actuator leg: the autopilot engages on a vehicle that
    is moving, tilted and turning; vehicle.autopilot seeds its observer's velocity)."""
    e = states[0].velocity
    h_max = max(H_MPS, math.hypot(e[0], e[1])) * 1.03 + margin_mps
    up_max = max(UP_MPS, -e[2]) * 1.03 + margin_mps
    dn_max = max(DN_MPS, e[2]) * 1.03 + margin_mps
    for s in states:
        v = s.velocity
        assert math.hypot(v[0], v[1]) <= h_max and -v[2] <= up_max and v[2] <= dn_max, \
            f"{leg}: speed {v} at {s.t_s:.2f} s over the limits (entry {states[0]})"


def _leg_time(kind: str) -> dict:
    return {"attitude": {"max_s": 1.0, "fixed_s": 1.0}, "rates": {"max_s": 1.0, "fixed_s": 1.0},
            "actuator": {"max_s": 0.5, "fixed_s": 0.5}}.get(kind, {"max_s": 30.0})


def test_velocity_then_position_converges_and_every_kind_pair_converges_within_limits():
    with Peer() as gcs, Peer() as ctl, launch_vehicle(gcs_target=gcs.port,
                                                      offboard_target=ctl.port) as v:
        p = Pilot(v, gcs, ctl)
        f = Flight(p)
        R = mavlink
        assert p.command(R.MAV_CMD_COMPONENT_ARM_DISARM, 1) == R.MAV_RESULT_ACCEPTED
        assert p.command(R.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, math.nan, math.nan, math.nan,
                         2.5) == R.MAV_RESULT_ACCEPTED
        for _ in range(10 * STEPS_S):  # bounded: the takeoff takes ~2 s
            s = p.step()
            if abs(s.position[2] + 2.5) < 0.05 and abs(s.velocity[2]) < 0.05:
                break
        else:
            pytest.fail(f"takeoff to 2.5 m not done in 10 s: {s}")
        hover = Leg("position", (0.0, 0.0, -2.5))
        for _ in range(2):
            p.step(_message(hover))
        assert p.command(R.MAV_CMD_DO_SET_MODE, 1, 6, 0) == R.MAV_RESULT_ACCEPTED
        f.fly(hover, 10.0)
        # The reproduction: 3 s of climb, then back to (0, 0, -2.5).
        for vz in (-2.9, -5.0, -20.0, -1e9):
            climb = f.fly(Leg("velocity", (0.0, 0.0, vz)), 3.0, fixed_s=3.0)
            assert -climb[-1].velocity[2] == pytest.approx(min(-vz, UP_MPS), abs=0.1)
            back = f.fly(hover, 30.0)
            assert max(-s.position[2] for s in back) < 2.5 + 3 * UP_MPS + 3.0
        # Every ordered pair of kinds, each leg to its own target.
        kinds = circuit()
        visits = {k: 0 for k in KINDS}
        for kind in kinds:
            value = VALUES[kind][visits[kind] % len(VALUES[kind])]
            visits[kind] += 1
            f.fly(Leg(kind, value), **_leg_time(kind))
        f.fly(hover, 30.0)  # and back where it started
        stats = v.stop()
    c = stats["counters"]
    assert len(kinds) == len(KINDS) ** 2 + 1
    assert {(a, b) for a, b in zip(kinds, kinds[1:])} == {(a, b) for a in KINDS for b in KINDS}
    assert c.get("handler_error", 0) == 0
    assert c["setpoint_ignored.SET_POSITION_TARGET_LOCAL_NED"] >= visits["acceleration"]
    assert c["setpoint_SET_ATTITUDE_TARGET"] > 0 and c["setpoint_accepted"] > 0

"""Every field the vehicle takes from outside, with any value, against one real vehicle process.

Hypothesis sends every command the vehicle handles (COMMAND_LONG and COMMAND_INT), every
offboard setpoint message, PARAM_SET and a mission item upload, with values drawn from the
whole float32 range MAVLink carries (finite, huge, subnormal, inf, NaN) in every field; after
each example it requests every message the vehicle can send (REQUEST_MESSAGE for each id it
builds) and requires: the process alive, exactly one COMMAND_ACK per command (in order),
every requested message delivered, and the state it reports finite and inside the flight
envelope of vehicle.field_ranges (10 km, 1 km, a speed the airframe can reach). The vehicle
runs in real time (x4), so the accepted commands really fly. Bounded: a moderate number of
examples per test, deadline=None (a shared machine), one vehicle for the module.

Also the regressions of issue 20's table as reproduced there (items 1 and 5; item 9 and the
flown speeds: tests/sitl/test_field_ranges.py).
"""

from __future__ import annotations

import io
import math
import time

import pytest
from hypothesis import HealthCheck, given, settings, strategies as st

from quadsto_sitl.params import Airframe
from test_flight_badinput import _texts
from vehicle import field_ranges as fr
from vehicle.config import VehicleConfig
from vehicle.launch import Peer, launch_vehicle
from vehicle.runner import VehicleProcess
from vehicle.telemetry import Home, mavlink

pytestmark = pytest.mark.sitl
BUDGET = settings(max_examples=60, deadline=None, derandomize=True,
                  suppress_health_check=[HealthCheck.too_slow])
HOME = Home()
NAN = math.nan
# What the airframe can reach in any mode, raw actuator setpoints included: the autopilot's
# references stay within MPC_XY_VEL_MAX (<= 20 m/s) and MPC_Z_VEL_MAX_UP/DN (<= 8 / 4 m/s);
# a raw wrench is held at most COM_OF_LOSS_T before the hold failsafe brakes.
MAX_SPEED_MPS = 30.0


def _handled() -> tuple[list[int], list[int], list[str]]:
    """(command ids, message ids the vehicle builds, its parameter names), from a real
    VehicleProcess's own tables (never run), so nothing it handles is left out."""
    any_ = ("127.0.0.1", 0)
    p = VehicleProcess(VehicleConfig(clock="lockstep", gcs_bind=any_, offboard_bind=any_,
                                     zenoh=False), Airframe(), out=io.StringIO(),
                       err=io.StringIO())
    try:
        return sorted(p.commands), sorted(p._builders), [s.name for s in p.params.specs]
    finally:
        p.close()


COMMANDS, MESSAGES, PARAMS = _handled()
F32 = st.one_of(
    st.floats(width=32),  # NaN, +-inf, subnormals, huge and ordinary values
    st.sampled_from([0.0, -0.0, 1.0, -1.0, -2.0, 0.5, 1e-30, 1e-45, 1.1754944e-38, 1e38,
                     -1e38, 3.4028235e38, math.inf, -math.inf, math.nan, 21196.0]))
NEAR = st.floats(-0.05, 0.05)  # degrees: inside 10 km, so accepted paths are flown too
LAT = st.one_of(F32, NEAR.map(lambda d: HOME.lat_deg + d))
LON = st.one_of(F32, NEAR.map(lambda d: HOME.lon_deg + d))
ALT = st.one_of(F32, st.floats(-50, 300).map(lambda h: HOME.alt_m + h))
I32 = st.integers(-2**31, 2**31 - 1)
FRAMES = st.sampled_from([0, 1, 3, 5, 6, 255])


@pytest.fixture(scope="module")
def vehicle():
    with Peer() as gcs, Peer() as ctl:
        with launch_vehicle("--speed-factor", "4", gcs_target=gcs.port,
                            offboard_target=ctl.port, clock="realtime") as v:
            assert gcs.recv("HEARTBEAT", 10) is not None
            # flying when the fuzz begins (it may land, disarm or fly it anywhere after)
            for m in (_long(400, 1), _long(22, 0, 0, 0, NAN, NAN, NAN, NAN)):
                assert _ack(v, gcs, m) == mavlink.MAV_RESULT_ACCEPTED
            assert gcs.recv("LOCAL_POSITION_NED", 30.0, cond=lambda m: m.z < -2.0) is not None
            yield v, gcs, ctl
            assert v.alive(), v.stderr()[-2000:]
            stats = v.stop()
    c = stats["counters"]
    print(f"\nfield-range property: {stats['steps']} steps, armed {stats['armed']}, most "
          f"{SEEN}, counters { {k: n for k, n in c.items() if 'rx' not in k} }")
    assert c.get("handler_error", 0) == 0 and c.get("pack_error", 0) == 0, c
    assert c.get("telemetry_error", 0) == 0 and c.get("command_ack_fixed", 0) == 0, c
    assert SEEN["altitude_m"] > 2.0, SEEN  # the fuzz met a flying vehicle


def _command(command: int, params, as_int: bool, frame: int = 0, x: int = 0, y: int = 0):
    if as_int:
        return mavlink.MAVLink_command_int_message(1, 1, frame, command, 0, 0, *params[0:4],
                                                   x, y, params[6])
    return mavlink.MAVLink_command_long_message(1, 1, command, 0, *params)


def _request(mid: int):
    return mavlink.MAVLink_command_long_message(1, 1, mavlink.MAV_CMD_REQUEST_MESSAGE, 0,
                                                mid, 0, 0, 0, 0, 0, 0)


def _exchange(v, gcs, first: list) -> None:
    """Send `first` (zero or one command, or other messages), then REQUEST_MESSAGE for every
    message the vehicle builds; require exactly one ACK per command, in order, every
    requested message, and a state inside the envelope."""
    gcs.drain()
    sent = []
    for m in first:
        gcs.send_to(v.gcs_addr, m)
        if m.get_type() in ("COMMAND_LONG", "COMMAND_INT"):
            sent.append(m.command)
    for mid in MESSAGES:
        gcs.send_to(v.gcs_addr, _request(mid))
        sent.append(mavlink.MAV_CMD_REQUEST_MESSAGE)
    acks, got, lpos = [], set(), None
    end = time.monotonic() + 10.0
    while (len(acks) < len(sent) or not set(MESSAGES) <= got) and time.monotonic() < end:
        for m in gcs._poll(end - time.monotonic()):
            if m.get_type() == "COMMAND_ACK":
                acks.append(m)
            got.add(m.get_msgId())
            if m.get_type() == "LOCAL_POSITION_NED":
                lpos = m
    acks += [m for m in gcs.collect(0.03) if m.get_type() == "COMMAND_ACK"]  # no extra ACK
    assert v.alive(), v.stderr()[-3000:]
    assert [a.command for a in acks] == sent, (sent, acks)
    assert all(a.result == mavlink.MAV_RESULT_ACCEPTED for a in acks[len(sent) - len(MESSAGES):])
    assert set(MESSAGES) <= got, set(MESSAGES) - got
    _inside_envelope(lpos)


SEEN = {"altitude_m": 0.0, "distance_m": 0.0, "speed_mps": 0.0}  # the most, over the module


def _inside_envelope(p) -> None:
    values = (p.x, p.y, p.z, p.vx, p.vy, p.vz)
    SEEN["altitude_m"] = max(SEEN["altitude_m"], -p.z)
    SEEN["distance_m"] = max(SEEN["distance_m"], math.hypot(p.x, p.y))
    SEEN["speed_mps"] = max(SEEN["speed_mps"], math.sqrt(p.vx ** 2 + p.vy ** 2 + p.vz ** 2))
    assert all(math.isfinite(c) for c in values), values
    assert abs(p.x) <= fr.MAX_DISTANCE_M and abs(p.y) <= fr.MAX_DISTANCE_M, values
    assert -fr.MAX_ALTITUDE_M <= p.z <= 0.01, values  # the ground is at z = 0
    assert math.sqrt(p.vx ** 2 + p.vy ** 2 + p.vz ** 2) <= MAX_SPEED_MPS, values


# ---------------------------------------------------------------------- issue 20's table
def _ack(v, gcs, msg) -> int:
    gcs.send_to(v.gcs_addr, msg)
    ack = gcs.recv("COMMAND_ACK", 5.0, cond=lambda m: m.command == msg.command)
    assert ack is not None, msg
    return ack.result


def _long(command: int, *params: float):
    p = list(params) + [0.0] * (7 - len(params))
    return mavlink.MAVLink_command_long_message(1, 1, command, 0, *p)


def test_issue20_item1_set_home_beyond_float32_then_get_home_position(vehicle):
    """DO_SET_HOME p5 = 1e38 (or p7 = 1e38), then GET_HOME_POSITION: the vehicle process died
    (OverflowError / struct.error); latitude 91 was ACCEPTED (home 4,853 km away)."""
    v, gcs, _ = vehicle
    gcs.drain()
    for params in ((0, 0, 0, 0, 1e38, HOME.lon_deg, HOME.alt_m),
                   (0, 0, 0, 0, HOME.lat_deg, HOME.lon_deg, 1e38),
                   (0, 0, 0, 0, 91.0, HOME.lon_deg, HOME.alt_m)):
        assert _ack(v, gcs, _long(179, *params)) == mavlink.MAV_RESULT_DENIED
    assert _ack(v, gcs, _long(410)) == mavlink.MAV_RESULT_ACCEPTED
    home = gcs.recv("HOME_POSITION", 5.0)
    assert home is not None and v.alive()
    texts = _texts(m for m in gcs.received if m.get_type() == "STATUSTEXT")
    assert any("DO_SET_HOME: latitude 1e+38" in t for t in texts), texts
    assert any("DO_SET_HOME: altitude" in t for t in texts), texts


def test_issue20_item5_reposition_to_infinite_latitude_is_answered(vehicle):
    """DO_REPOSITION with lat = inf got no COMMAND_ACK at all (handler_error: math domain
    error); p1 = 1e38 and DO_CHANGE_SPEED (1, 1e38) / (1, 1e-30) were ACCEPTED as given."""
    v, gcs, _ = vehicle
    gcs.drain()
    assert _ack(v, gcs, _long(192, -1, 1, 0, math.nan, math.inf, HOME.lon_deg, HOME.alt_m)) \
        == mavlink.MAV_RESULT_DENIED
    for speed in (1e38, 1e-30):
        assert _ack(v, gcs, _long(178, 1, speed)) == mavlink.MAV_RESULT_ACCEPTED
    gcs.collect(0.3)
    texts = _texts(m for m in gcs.received if m.get_type() == "STATUSTEXT")
    assert any("clamped to MPC_XY_VEL_MAX" in t for t in texts), texts
    assert v.alive()


# In-range values of each command, drawn as often as the random ones, so the accepted paths
# run too: the vehicle arms, takes off, flies to points near home at any speed, changes mode.
VALID = {
    400: (1, 0, 0, 0, 0, 0, 0), 22: (0, 0, 0, NAN, NAN, NAN, NAN),
    192: (1e38, 1, 0, NAN, HOME.lat_deg + 3e-4, HOME.lon_deg, HOME.alt_m + 5),
    178: (1, 1e38, -1, 0, 0, 0, 0), 176: (1, 4, 3, 0, 0, 0, 0), 20: (0,) * 7, 21: (0,) * 7,
    179: (0, 0, 0, 0, HOME.lat_deg, HOME.lon_deg, HOME.alt_m), 300: (0,) * 7,
    511: (30, 20_000, 0, 0, 0, 0, 0),
}


@settings(BUDGET, max_examples=150)
@given(st.data())
def test_every_command_with_any_value_gets_one_ack(vehicle, data):
    v, gcs, _ = vehicle
    command = data.draw(st.sampled_from([*COMMANDS, 31000]), "command")
    params = data.draw(st.one_of(st.tuples(F32, F32, F32, F32, LAT, LON, ALT),
                                 st.just(VALID.get(command, (0.0,) * 7))), "params")
    as_int = data.draw(st.booleans(), "COMMAND_INT")
    frame, x, y = 0, 0, 0
    if as_int:
        frame = data.draw(FRAMES, "frame")
        x = data.draw(st.one_of(I32, st.just(_deg_e7(params[4]))), "x")
        y = data.draw(st.one_of(I32, st.just(_deg_e7(params[5]))), "y")
    _exchange(v, gcs, [_command(command, params, as_int, frame, x, y)])


def _deg_e7(d: float) -> int:
    """Degrees as COMMAND_INT's x/y carry them (out of int32: the int32 nearest)."""
    return 0 if math.isnan(d) else int(max(-2**31, min(2**31 - 1, d * 1e7)))


MASKS = st.one_of(st.integers(0, 0xFFFF), st.sampled_from([0b110111111000, 0b110111000111,
                                                           0b010111000111, 0b111111111111]))


@BUDGET
@given(st.sampled_from(["local", "global", "attitude", "actuator"]), MASKS, FRAMES,
       st.lists(F32, min_size=16, max_size=16), I32, I32, st.integers(0, 2**64 - 1),
       st.integers(0, 255))
def test_every_setpoint_with_any_value_leaves_the_vehicle_sound(vehicle, kind, mask, frame,
                                                                f, lat, lon, t_us, group):
    v, gcs, ctl = vehicle
    if kind == "local":
        m = mavlink.MAVLink_set_position_target_local_ned_message(
            0, 1, 1, frame if frame != 0 else 1, mask, *f[0:11])
    elif kind == "global":
        m = mavlink.MAVLink_set_position_target_global_int_message(
            0, 1, 1, frame, mask, lat, lon, *f[0:9])
    elif kind == "attitude":
        m = mavlink.MAVLink_set_attitude_target_message(0, 1, 1, mask & 0xFF, f[0:4], *f[4:8])
    else:
        m = mavlink.MAVLink_set_actuator_control_target_message(t_us, group % 2, 1, 1, f[0:8])
    ctl.send_to(v.offboard_addr, m)
    _exchange(v, gcs, [])


@BUDGET
@given(st.sampled_from([*PARAMS, "NO_SUCH_PARAM"]), F32)
def test_param_set_with_any_value_is_applied_or_refused(vehicle, name, value):
    v, gcs, _ = vehicle
    gcs.drain()
    gcs.send_to(v.gcs_addr, mavlink.MAVLink_param_set_message(
        1, 1, name.encode(), value, mavlink.MAV_PARAM_TYPE_REAL32))
    if name in PARAMS:
        pv = gcs.recv("PARAM_VALUE", 5.0, cond=lambda m: m.param_id == name)
        assert pv is not None and math.isfinite(pv.param_value)  # applied or kept
    _exchange(v, gcs, [])


@BUDGET
@given(st.sampled_from([16, 19, 20, 21, 22, 178, 17, 0, 65535]), FRAMES,
       st.tuples(F32, F32, F32, F32), st.one_of(I32, LAT.filter(
           lambda d: math.isfinite(d) and abs(d) < 214).map(lambda d: int(d * 1e7))),
       st.one_of(I32, LON.filter(lambda d: math.isfinite(d) and abs(d) < 214).map(
           lambda d: int(d * 1e7))), ALT, st.booleans())
def test_mission_item_with_any_value_is_accepted_or_rejected(vehicle, command, frame, p, x, y,
                                                             z, legacy):
    v, gcs, _ = vehicle
    gcs.drain()
    gcs.send_to(v.gcs_addr, mavlink.MAVLink_mission_count_message(1, 1, 1, 0))
    req = gcs.recv(("MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_ACK"), 5.0)
    assert req is not None
    if req.get_type() != "MISSION_ACK":  # (a transfer under way on another link: busy)
        if legacy:
            item = mavlink.MAVLink_mission_item_message(1, 1, 0, frame, command, 0, 1, *p,
                                                        x / 1e7, y / 1e7, z, 0)
        else:
            item = mavlink.MAVLink_mission_item_int_message(1, 1, 0, frame, command, 0, 1, *p,
                                                            x, y, z, 0)
        gcs.send_to(v.gcs_addr, item)
        assert gcs.recv("MISSION_ACK", 5.0) is not None
    _exchange(v, gcs, [])

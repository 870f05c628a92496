"""The compiled held step (vehicle.lockstep_fast.HeldStep, quadsto_sitl.mavwire.step_kernel)
against the general path it replaces, bit for bit: VehicleCore.submit_setpoint + step +
telemetry and fastpack.FramePacker's frames, from the same random states and setpoints."""

from __future__ import annotations

import copy
import math
import os
import struct

import numpy as np
import pytest
from hypothesis import example, given, settings, strategies as st

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import common as mavlink  # noqa: E402

from quadsto_sitl.battery import Battery  # noqa: E402
from quadsto_sitl.disturbances import case3_set  # noqa: E402
from quadsto_sitl.mavwire.fastpack import (ATTITUDE, LOCAL_POSITION_NED,  # noqa: E402
                                           SET_ACTUATOR_CONTROL_TARGET, FramePacker)
from quadsto_sitl.params import Airframe  # noqa: E402
from quadsto_sitl.vehicle_step import wrap_pi  # noqa: E402
from quadsto_sitl.frames import wrap_pi as py_wrap_pi  # noqa: E402
from vehicle.core import CoreConfig, SetpointStatus, VehicleCore  # noqa: E402
from vehicle.lockstep_fast import HeldStep  # noqa: E402
from vehicle.params_table import ParamTable, default_specs  # noqa: E402

SYSID, COMPID = 1, 1


def _core(sensors="partial", lag=False, physics_hz=4000, control_ms=1) -> VehicleCore:
    af = Airframe(motor_time_constant_s=0.02) if lag else Airframe()
    cfg = CoreConfig(control_ms=control_ms, physics_hz=physics_hz, sensors=sensors,
                     initial_altitude_m=1.0)
    c = VehicleCore(af, cfg, ParamTable(default_specs(af, SYSID, control_ms, physics_hz)))
    c.arm()
    c.submit_setpoint([0.0, 0.0, 0.0, 0.5], 0)
    c.step()  # the scales and the loss timeout read at this parameter version
    assert c.held_step_ready()
    return c


CORES = {key: _core(*key) for key in (("partial", False), ("full", False), ("partial", True))}
HELD = {key: HeldStep(copy.deepcopy(c), SYSID, COMPID, rotor_lag=key[1])
        for key, c in CORES.items()}


def _bits(v) -> bytes:
    if isinstance(v, np.ndarray):
        return v.dtype.str.encode() + v.tobytes()
    if isinstance(v, float):
        return struct.pack("<d", v)
    if isinstance(v, tuple):
        return b"(" + b",".join(_bits(x) for x in v) + b")"
    return repr(v).encode()


def _state(c: VehicleCore) -> dict:
    skip = {"plant", "params", "airframe", "cfg", "_rng", "_scales", "_std", "_telemetry"}
    out = {k: _bits(v) for k, v in vars(c).items() if k not in skip}
    out["_applied"] = None if c._applied is None else (_bits(c._applied[0]), c._applied[1])
    out.update({f"plant.{k}": _bits(v) for k, v in vars(c.plant).items()
                if k not in ("airframe", "_zero_rows", "_work", "_meas")})
    out["telemetry"] = _bits(tuple(c.telemetry()))
    out["plant._meas"] = _bits(c.plant._meas)  # (after telemetry(): the same scratch values)
    return out


def _general_frames(c: VehicleCore, seq: int) -> bytes:
    mav = mavlink.MAVLink(None, SYSID, COMPID)
    mav.seq = seq
    t = c.telemetry()
    a = FramePacker(ATTITUDE, mav).pack(t.time_boot_ms, *t.attitude)
    mav.seq = (seq + 1) % 256
    return a + FramePacker(LOCAL_POSITION_NED, mav).pack(t.time_boot_ms, *t.local_ned)


def _setpoint(t_us, controls, group=0, ts=SYSID, tc=COMPID) -> bytes:
    mav = mavlink.MAVLink(None, 255, 190)
    return FramePacker(SET_ACTUATOR_CONTROL_TARGET, mav).pack(t_us, *controls, group, ts, tc)


def _battery_state(b: Battery) -> dict:
    return {k: _bits(v) if k != "_constants" else v for k, v in vars(b).items()}


def _fly_both(key, state, controls, seq, table=None, frame=None, group=0, ts=SYSID, tc=COMPID,
              stamp_offset=0, consumed_mah=0.0):
    general = copy.deepcopy(CORES[key])
    held = HELD[key]
    fast = held.core
    for c in (general, fast):  # the same start
        src = CORES[key]
        c.k, c.plant.x[:] = src.k, src.plant.x
        c.plant.x[0:len(state)] = state
        for name in ("command_thrust_n", "last_setpoint_us", "external", "_applied",
                     "applied_time_us", "_telemetry"):
            setattr(c, name, getattr(src, name))
        c.command_torque_nm[:] = src.command_torque_nm
        c.plant.rotor_cmd_n[:] = src.plant.rotor_cmd_n
        c.plant.applied[:] = src.plant.applied
        c.plant.on_ground, c.plant.time_s = src.plant.on_ground, src.plant.time_s
        c.plant.clamped_rotors = src.plant.clamped_rotors
    batteries = [Battery(), Battery()]
    for b in batteries:
        b.consumed_mah, b.energy_j = consumed_mah, 1000.0 * consumed_mah
    before = (_state(fast), _battery_state(batteries[1]))
    dt_s = general._control_s
    t_us = general.time_us + stamp_offset
    data = frame if frame is not None else _setpoint(t_us, controls, group, ts, tc)
    # the general path: Link._parse / _actuator's checks, submit_setpoint, step, publish
    c32 = [struct.unpack("<f", struct.pack("<f", v))[0] for v in controls]
    common = (frame is None and group == 0 and ts in (0, SYSID) and tc in (0, COMPID)
              and stamp_offset == 0)
    status = general.submit_setpoint(c32, t_us)[0] if common else None
    held.rx[:len(data)] = data
    if status is SetpointStatus.ACCEPTED:
        try:
            general.step(table)
        except ZeroDivisionError:  # a zero quaternion (not a flight's state): both raise
            with pytest.raises(ZeroDivisionError):
                held.run(len(data), SYSID, COMPID, seq, table, batteries[1], dt_s)
            return -1
        plant = general.plant  # VehicleProcess.advance's battery step
        batteries[0].step(plant.x[13:17] if key[1] else plant.rotor_cmd_n, dt_s)
    size = held.run(len(data), SYSID, COMPID, seq, table, batteries[1], dt_s)
    if status is SetpointStatus.ACCEPTED:
        assert size > 0, "the common case was refused"
        assert bytes(held.frames[:size]) == _general_frames(general, seq)
        assert _state(fast) == _state(general)
        assert _battery_state(batteries[1]) == _battery_state(batteries[0])
    else:
        assert size == 0  # refused: nothing changed, the general path decides
        assert (_state(fast), _battery_state(batteries[1])) == before
    return size


f32 = st.floats(width=32, allow_nan=True, allow_infinity=True)
ctrl = st.one_of(st.floats(-1.0, 1.0, width=32), st.just(-0.0), st.just(0.0), f32)
thrust = st.one_of(st.floats(0.0, 1.0, width=32), st.just(-0.0), f32)
special = st.sampled_from([0.0, -0.0, math.nan, -math.nan, math.inf, -math.inf, 1e39, 5e-324,
                           math.pi, -math.pi])
xval = st.one_of(st.floats(-5.0, 5.0), special)


@settings(max_examples=300, deadline=None)
@given(st.sampled_from(sorted(CORES)), st.lists(xval, min_size=13, max_size=13),
       st.tuples(ctrl, ctrl, ctrl, thrust), st.lists(ctrl, min_size=4, max_size=4),
       st.integers(0, 255), st.booleans(), st.one_of(st.floats(0.0, 6000.0), special))
@example(("partial", False), [0.0, 0.0, 1.0, 0, 0, 0, 1.0, 0, 0, 0, 0, 0, 0],
         (0.0, -0.0, 0.0, 0.5), [0.0] * 4, 255, False, 0.0)
@example(("full", False), [math.nan] * 13, (0.1, 0.2, -0.3, 0.5), [0.0] * 4, 7, False, 10.0)
@example(("full", False), [-math.nan] * 13, (0.1, 0.2, -0.3, 0.5), [0.0] * 4, 7, True, 0.0)
@example(("partial", True), [0, 0, 0, 0, 0, -1.0, 1, 0, 0, 0, 0, 0, 0], (0, 0, 0, 0.0),
         [0.0] * 4, 0, False, 5000.0)  # on the ground, zero thrust: resting, truncated payload
@example(("partial", False), [0.0, 0.0, 1.0, 0, 0, 0, 1.0, 0, 0, 0, 0, 0, 0],
         (0.0, 0.0, 0.0, 1.0), [0.0] * 4, 1, False, 4999.9)  # full thrust from an empty pack
def test_held_step_is_the_general_path_bit_for_bit(key, state, wrench, rest, seq, disturbed,
                                                    consumed_mah):
    """Any plant state (NaN, -0.0, huge, yaw at the wrap), any setpoint, any battery charge:
    the kernel either steps exactly as submit_setpoint + step + telemetry + FramePacker +
    Battery.step, or refuses and changes nothing; with and without a disturbance table."""
    table = case3_set().table if disturbed else None
    with np.errstate(all="ignore"):
        _fly_both(key, state, list(wrench) + list(rest), seq, table, consumed_mah=consumed_mah)


def test_refused_datagrams_change_nothing():
    good = [0.1, -0.1, 0.05, 0.5, 0.0, 0.0, 0.0, 0.0]
    key = ("partial", False)
    assert _fly_both(key, [], good, 3) > 0
    for kw in (dict(group=1), dict(ts=9), dict(ts=SYSID, tc=7), dict(stamp_offset=1000),
               dict(stamp_offset=-1000)):
        assert _fly_both(key, [], good, 3, **kw) == 0, kw
    for bad in ([0.1, -0.1, 0.05, 1.5] + [0.0] * 4, [2.0] + good[1:], good[:7] + [math.nan],
                good[:3] + [-0.5] + good[4:]):
        assert _fly_both(key, [], bad, 3) == 0, bad
    frame = bytearray(_setpoint(CORES[key].time_us, good))
    for broken in (frame[:-1], frame[:5], bytes([0xFE]) + frame[1:],
                   frame[:-2] + bytes([frame[-2] ^ 1, frame[-1]]),
                   bytes(frame[:2]) + b"\x01" + bytes(frame[3:]),  # incompat flags (signed)
                   ATTITUDE(0, 0, 0, 0, 0, 0, 0).pack(mavlink.MAVLink(None, 255, 190)),
                   frame + frame, b""):
        assert _fly_both(key, [], good, 3, frame=bytes(broken)) == 0


def test_the_compiled_wrap_is_pythons():
    @settings(max_examples=500, deadline=None)
    @given(st.one_of(st.floats(allow_nan=True, allow_infinity=True), special,
                     st.floats(-20.0, 20.0)))
    def check(a):
        assert struct.pack("<d", wrap_pi(a)) == struct.pack("<d", py_wrap_pi(a))
    check()


@pytest.mark.parametrize("physics_hz,control_ms", [(1000, 4), (1000, 1)])
def test_other_step_shapes(physics_hz, control_ms):
    c = _core(physics_hz=physics_hz, control_ms=control_ms)
    general = copy.deepcopy(c)
    held = HeldStep(c, SYSID, COMPID)
    for i in range(50):
        controls = [0.01 * math.sin(i), -0.02, 0.0, 0.55, 0.0, 0.0, 0.0, 0.0]
        data = _setpoint(c.time_us, controls)
        held.rx[:len(data)] = data
        size = held.run(len(data), SYSID, COMPID, i % 256)
        c32 = [struct.unpack("<f", struct.pack("<f", v))[0] for v in controls]
        assert general.submit_setpoint(c32, general.time_us)[0] is SetpointStatus.ACCEPTED
        general.step()
        assert bytes(held.frames[:size]) == _general_frames(general, i % 256)
        assert _state(c) == _state(general)


@settings(max_examples=300, deadline=None)
@given(st.binary(max_size=300), st.integers(0, 255), st.integers(0, 20))
def test_the_compiled_crc_is_mavlinks(data, extra, cut):
    """step_kernel.crc16 (the vehicle's kernel, the daemon's lane) == fastpack.crc16 (fastcrc)
    of a slice plus the CRC_EXTRA byte."""
    from quadsto_sitl.mavwire.fastpack import crc16 as reference
    from quadsto_sitl.mavwire.step_kernel import crc16
    buf = np.frombuffer(data + b"\0", dtype=np.uint8)  # (never empty)
    start = min(cut, len(data))
    assert crc16(buf, start, len(data), extra) == reference(data[start:] + bytes([extra]))

"""The lockstep fast step (vehicle.lockstep_fast) against the general path, whole vehicles on
loopback: two VehicleProcesses, one with the fast step and one without, fed the same datagrams
at the same (injected) times, send the same bytes on both links and end in the same state,
every attribute of every object of theirs compared (floats and arrays by their bits).

The flight goes through what must leave the fast path and come back: disarmed setpoints, the
mode change and arming, a take-off (landed-state changes), clamped / NaN / stale / wrong-group
/ other-target / truncated setpoints, datagrams ahead of the setpoint, a parameter change,
stream rates changed, telemetry re-sent while waiting, an offboard-loss failsafe and re-arm."""

from __future__ import annotations

import io
import math
import os
import select
import socket
import struct
from types import FunctionType, MethodType

import numpy as np
import pytest

os.environ.setdefault("MAVLINK20", "1")
from quadsto_sitl.disturbances import EMPTY, case3_set  # noqa: E402
from quadsto_sitl.mavwire.dialect import mavlink  # noqa: E402
from quadsto_sitl.params import Airframe  # noqa: E402
from vehicle.config import CoreConfig, VehicleConfig  # noqa: E402
from vehicle.runner import VehicleProcess  # noqa: E402
from vehicle.zenoh_channel import DisturbanceChannel  # noqa: E402

HOVER = Airframe().hover_thrust_n / Airframe().max_thrust_n


class Rig:
    """A vehicle, its controller socket and its ground-station sink; what each received."""

    def __init__(self, fast: bool, motor_lag: bool, channel: bool) -> None:
        self.ctl = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.ctl.bind(("127.0.0.1", 0))
        self.sink = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sink.bind(("127.0.0.1", 0))
        for s in (self.ctl, self.sink):
            s.setblocking(False)
        cfg = VehicleConfig(clock="lockstep", zenoh=False,
                            core=CoreConfig(control_ms=1, physics_hz=4000, sensors="partial"),
                            gcs_bind=("127.0.0.1", 0), gcs_target=self.sink.getsockname(),
                            offboard_bind=("127.0.0.1", 0), offboard_target=self.ctl.getsockname())
        af = Airframe(motor_time_constant_s=0.02) if motor_lag else Airframe()
        self.v = VehicleProcess(cfg, af, out=io.StringIO(), err=io.StringIO(), fast_step=fast)
        assert (self.v._fast is not None) == fast
        if channel:  # the real channel class, fed through its queue (no Zenoh session)
            self.v.channel = DisturbanceChannel("quad1")
        self.mav = mavlink.MAVLink(None, 255, 190)
        self.got: list[tuple[str, bytes]] = []

    def send(self, msg_or_bytes, link="offboard") -> None:
        data = msg_or_bytes if isinstance(msg_or_bytes, bytes) else msg_or_bytes.pack(self.mav)
        if not isinstance(msg_or_bytes, bytes):
            self.mav.seq = (self.mav.seq + 1) % 256
        lk = self.v.offboard if link == "offboard" else self.v.gcs
        self.ctl.sendto(data, lk.local_address)

    def serve(self, now: float) -> None:
        """What the vehicle's loop does with input waiting: on_readable, then loop_pass."""
        for link in self.v.links:
            if select.select([link.sock], [], [], 0.0)[0]:
                self.v.on_readable(link)
        self.v.loop_pass(now)
        self.drain()

    def drain(self) -> None:
        for name, s in (("ctl", self.ctl), ("gcs", self.sink)):
            while select.select([s], [], [], 0.0)[0]:
                self.got.append((name, s.recv(65535)))

    def close(self) -> None:
        self.v.close()
        self.ctl.close()
        self.sink.close()


def _setpoint(rig, controls, dt_us=0, group=0, ts=1, tc=1):
    c = list(controls) + [0.0] * (8 - len(controls))
    return mavlink.MAVLink_set_actuator_control_target_message(
        rig.v.core.time_us + dt_us, group, ts, tc, c)


def _script(rig, i: int) -> None:
    """Step i's datagrams (the same for both rigs)."""
    v = rig.v
    thrust = HOVER * (1.15 if i < 250 else 0.98) + 0.01 * math.sin(0.05 * i)
    good = [0.02 * math.sin(0.1 * i), -0.01 * math.cos(0.07 * i), 0.005, thrust]
    if i == 5:
        rig.send(mavlink.MAVLink_command_long_message(1, 1, 176, 0, 1, 6, 0, 0, 0, 0, 0))
    if i == 6:
        rig.send(mavlink.MAVLink_command_long_message(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0))
    if v.channel is not None and i == 300:  # two in one step: the first one superseded
        v.channel._enqueue("set", case3_set((0.2,) * 6), "doc1", recv_mono_s=0.0)
        v.channel._enqueue("set", case3_set((0.3,) * 6), "doc2", recv_mono_s=0.0)
    if v.channel is not None and i == 520:
        v.channel._enqueue("clear", EMPTY, "doc3", recv_mono_s=0.0)
    if i == 120:  # a parameter change: the scales are read again (general step), then fast
        rig.send(mavlink.MAVLink_param_set_message(1, 1, b"QS_THR_MAX_N", 30.0,
                                                   mavlink.MAV_PARAM_TYPE_REAL32))
    if i == 150:  # a stream switched on, on the offboard link (due at once)
        rig.send(mavlink.MAVLink_command_long_message(1, 1, 511, 0, 30, 20_000, 0, 0, 0, 0, 0))
    if i == 700:  # a short loss timeout, then rejected setpoints: the failsafe lands
        rig.send(mavlink.MAVLink_param_set_message(1, 1, b"COM_OF_LOSS_T", 0.002,
                                                   mavlink.MAV_PARAM_TYPE_REAL32))
    if 701 <= i <= 706:
        good[1] = math.nan
    if i == 760:
        rig.send(mavlink.MAVLink_param_set_message(1, 1, b"COM_OF_LOSS_T", 1.0,
                                                   mavlink.MAV_PARAM_TYPE_REAL32))
    if i == 770:  # re-arm: failsafe cleared
        rig.send(mavlink.MAVLink_command_long_message(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0))
    if i == 771:
        rig.send(mavlink.MAVLink_command_long_message(1, 1, 176, 0, 1, 6, 0, 0, 0, 0, 0))
    r = i % 40
    if r == 10:
        good[3] = 1.3  # clamped
    elif r == 12:
        good[0] = math.nan  # rejected whole, still releases the step
    elif r == 14:
        rig.send(_setpoint(rig, good, dt_us=-1000))  # stale, ahead of the right one
    elif r == 16:
        rig.send(mavlink.MAVLink_heartbeat_message(18, 8, 0, 0, 4, 3))  # ahead of it
    elif r == 18:
        rig.send(_setpoint(rig, good, group=2))  # wrong group: ignored, no step
    elif r == 20:
        rig.send(_setpoint(rig, good, ts=7))  # another system's
    elif r == 22:
        rig.send(_setpoint(rig, good, tc=0), link="gcs")  # truncated payload, the GCS link
        return
    elif r == 24:
        good = [0.0, -0.0, 0.0, thrust]  # -0.0 torque
    if i == 400:  # nothing this step: the vehicle waits, re-sends at 0.25 s (clock below)
        return
    rig.send(_setpoint(rig, good))


def _flatten(obj, out: dict, seen: set, path: str = "", depth: int = 0) -> dict:
    """Everything of an object graph as {path: comparable leaf} (floats, arrays by their bits)."""
    if isinstance(obj, float):
        out[path] = ("f", struct.pack("<d", obj))
    elif isinstance(obj, (int, str, bytes, bool, type(None))):
        out[path] = obj
    elif isinstance(obj, np.ndarray):
        out[path] = ("a", obj.dtype.str, obj.shape, obj.tobytes())
    elif isinstance(obj, (np.floating, np.integer)):
        out[path] = ("n", obj.tobytes())
    elif isinstance(obj, (bytearray, memoryview)):
        out[path] = bytes(obj)
    elif isinstance(obj, (list, tuple)) or hasattr(obj, "_fields"):
        out[path] = (type(obj).__name__, len(obj))
        for i, x in enumerate(obj):
            _flatten(x, out, seen, f"{path}[{i}]", depth + 1)
    elif isinstance(obj, dict):
        out[path] = ("d", len(obj))
        for k, v in obj.items():
            _flatten(v, out, seen, f"{path}[{k!r}]", depth + 1)
    elif isinstance(obj, (set, frozenset)):
        out[path] = ("s", sorted(repr(x) for x in obj))
    elif isinstance(obj, (FunctionType, MethodType, type, socket.socket, io.IOBase)):
        out[path] = type(obj).__name__
    elif hasattr(obj, "value") and hasattr(obj, "name") and not hasattr(obj, "__dict__"):
        out[path] = ("enum", obj.name)
    elif id(obj) in seen or depth > 14:
        out[path] = ("seen", type(obj).__name__)
    else:
        seen.add(id(obj))
        mod = type(obj).__module__
        if not (mod.startswith("vehicle") or mod.startswith("quadsto_sitl")):
            out[path] = type(obj).__name__
            return out
        if hasattr(obj, "value") and hasattr(obj, "name") and type(obj).__mro__[1].__name__ \
                in ("Enum", "IntEnum"):
            out[path] = ("enum", obj.name)
            return out
        items = list(vars(obj).items()) if hasattr(obj, "__dict__") else \
            [(n, getattr(obj, n, None)) for n in getattr(type(obj), "__slots__", ())]
        out[path] = type(obj).__name__
        for k, v in items:
            if k not in SKIP:
                _flatten(v, out, seen, f"{path}.{k}", depth + 1)
    return out


# Not the same in two processes by design: the fast step itself, sockets and their addresses,
# the wall clocks of log throttling, of the flood window and of pymavlink's start.
SKIP = {"_fast", "sock", "target", "last_sender", "local_address", "_window_s", "_last_log",
        "_suppressed", "_stream", "_clock", "out", "gcs_target", "offboard_target",
        "startup_time", "_tokens_t"}


def _state(rig) -> dict:
    v = rig.v
    v.core.telemetry()  # (the fast step leaves the measurement to be computed when asked)
    out = _flatten(v, {}, set(), "v")
    out["offboard.last_sender"] = v.offboard.last_sender == rig.ctl.getsockname()
    out["gcs.last_sender"] = v.gcs.last_sender in (None, rig.ctl.getsockname())
    out["mav.seq"] = (v.offboard.mav.seq, v.gcs.mav.seq)
    return out


def _same(a: dict, b: dict, when: str) -> None:
    diff = [k for k in sorted(set(a) | set(b)) if a.get(k, "<none>") != b.get(k, "<none>")]
    assert not diff, f"{when}: {[(k, a.get(k, '<none>'), b.get(k, '<none>')) for k in diff[:8]]}"


@pytest.mark.parametrize("motor_lag,channel", [(False, False), (True, False), (False, True)])
def test_fast_step_flies_exactly_the_general_path(monkeypatch, motor_lag, channel):
    clock = [1000.0]
    monkeypatch.setattr(VehicleProcess, "now", staticmethod(lambda: clock[0]))
    rigs = [Rig(True, motor_lag, channel), Rig(False, motor_lag, channel)]
    try:
        for rig in rigs:
            rig.v.begin_loop(clock[0])
            rig.v.loop_pass(clock[0])
            rig.drain()
        fast_steps = [0]
        fs = rigs[0].v._fast
        receive = fs.receive

        def counted(link):
            k = fs.v.core.k
            out = receive(link)
            fast_steps[0] += fs.v.core.k != k
            return out
        fs.receive = counted
        for i in range(900):
            clock[0] += 0.3 if i == 400 else 0.001
            for rig in rigs:
                _script(rig, i)
                rig.serve(clock[0])
            if i % 100 == 0 or i > 695:
                _same(_state(rigs[0]), _state(rigs[1]), f"step {i}")
        fast, general = rigs
        assert fast.got == general.got  # every datagram, both links, in order
        _same(_state(fast), _state(general), "the end")
        c = fast.v.counters.counts
        # what the flight went through (and that the fast path did fly most of it)
        assert c["setpoint_clamped"] > 0 and c["setpoint_nonfinite"] > 0 and \
            c["setpoint_stale"] > 0 and c["other_target"] > 0 and c["resends"] > 0 and \
            c["setpoint_wrong_group"] > 0 and c["setpoint_ignored_disarmed"] > 0
        assert fast_steps[0] > 600, fast_steps  # the fast path flew most steps
        assert fast.v.core.k > 800 and fast.v.core.armed and fast.v.core.failsafe is None
        texts = [d for name, d in fast.got if b"Failsafe" in d]
        assert texts, "the loss failsafe was not flown"
        assert len({d for name, d in fast.got if name == "gcs"}) > 50
        assert not fast.v.core.plant.on_ground
        if channel:
            assert [d for name, d in fast.got if b"Disturbance applied" in d]
            assert fast.v.channel.stats["applied"] == 2 and fast.v.channel.stats["cleared"] == 1
    finally:
        for rig in rigs:
            rig.close()

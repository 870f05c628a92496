"""The daemon's lockstep lane (quadsto_sitl/offboard/lane.py) against the general path.

A closed loop in-process: the vehicle's own per-step core (vehicle.core, as the offline mirror
uses it), its step datagrams packed as the vehicle packs them, the supervisor handling each
datagram as the shell does, once with the lane and once without. Every frame the daemon would
send (bytes: sequence and CRC included), every action, the summary and the plant must be the
same (a setpoint compared as its frame), with anomalies on the way (duplicates, an old sample,
NaN, another system, a bad CRC, a lost step, a telemetry gap, the heartbeat timer, the end of
the trajectory). The compiled CRC the lane uses is tested in test_lockstep_fast.py.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from quadsto_sitl.actuation import NonFiniteSetpoint
from quadsto_sitl.mavwire.dialect import mavlink
from quadsto_sitl.mavwire.fastpack import (ATTITUDE, LOCAL_POSITION_NED, SET_ACTUATOR_CONTROL_TARGET,
                                           FramePacker, decode_setpoint)
from quadsto_sitl.mavwire.parser import new_parser
from quadsto_sitl.offboard import events as ev
from quadsto_sitl.offboard.config import DaemonConfig, load_config
from quadsto_sitl.offboard.lane import STEP_BYTES
from quadsto_sitl.offboard.shell import decode
from quadsto_sitl.offboard.supervisor import CMD_ARM, PERIOD_PARAM, SCALE_PARAMS, Phase, \
    OffboardSupervisor
from quadsto_sitl.params import Airframe
from quadsto_sitl.sitl_mirror import MirrorSetup, float32_scales, make_vehicle

VEHICLE = ("127.0.0.1", 14580)
SENT = (ev.Estimates, ev.Command, ev.ParamRequest, ev.SendHeartbeat)  # frames besides setpoints


class Loop:
    """A vehicle core and a supervisor on a loopback without sockets (see module doc)."""

    def __init__(self, lane: bool, control_ms: int = 1, sensors: str = "partial",
                 **cfg) -> None:
        config = DaemonConfig(connect="udpin:127.0.0.1:0", **cfg)
        self.sup = OffboardSupervisor(config, *load_config(config))
        self.use_lane = lane
        self.mav = new_parser(config.source_system, config.source_component, None)
        self.sp_packer = FramePacker(SET_ACTUATOR_CONTROL_TARGET, self.mav)
        self.veh = make_vehicle(Airframe(), MirrorSetup(control_ms=control_ms, physics_hz=1000,
                                                        sensors=sensors))
        self.control_ms = control_ms
        self.t = 0.0
        self.frames: list[bytes] = []
        self.actions: list = []
        self.lane_steps = 0
        self.packers = {}
        self.execute(self.sup.begin(self.t))

    def packer(self, sysid: int):
        if sysid not in self.packers:
            m = new_parser(sysid, 1, None)
            self.packers[sysid] = (m, FramePacker(ATTITUDE, m), FramePacker(LOCAL_POSITION_NED, m))
        return self.packers[sysid]

    def step_datagram(self, att=None, sysid: int = 1) -> bytes:
        """The vehicle's step datagram now (ATTITUDE + LOCAL_POSITION_NED, its sequence)."""
        tel = self.veh.telemetry()
        m, pa, pl = self.packer(sysid)
        a = pa.pack(tel.time_boot_ms, *(tel.attitude if att is None else att))
        m.seq = (m.seq + 1) % 256
        b = pl.pack(tel.time_boot_ms, *tel.local_ned)
        m.seq = (m.seq + 1) % 256
        return a + b

    # -- the shell's part -------------------------------------------------------------------
    def datagram(self, data: bytes, dt_s: float = 0.0) -> None:
        self.t += dt_s
        sup, n = self.sup, len(data)
        sup.lane.rx[:n] = data  # what the shell's recvfrom_into does
        if self.use_lane and n == STEP_BYTES and sup.step_datagram(n, VEHICLE, self.t, self.mav.seq):
            self.lane_steps += 1
            self.send(bytes(sup.lane.tx))
            if sup.pending():
                self.execute(sup.take_actions())
            return
        for e in decode(self.mav, data, VEHICLE, True):
            self.execute(sup.handle(e, self.t))

    def event(self, e, dt_s: float = 0.0) -> None:
        self.t += dt_s
        self.execute(self.sup.handle(e, self.t))

    def execute(self, actions) -> None:
        for a in actions:
            if type(a) is not ev.Setpoint:  # a setpoint: its frame is kept
                self.actions.append(a)
            if type(a) is ev.Setpoint:
                self.send(self.sp_packer.pack(a.time_boot_ms * 1000, *a.controls, 0,
                                              self.sup.target, 1))
            elif type(a) in SENT:
                self.mav.seq = (self.mav.seq + 1) % 256
            if type(a) is ev.Command and a.command == CMD_ARM:  # arm, or disarm after landing
                if a.param1 == 1.0:
                    self.veh.arm()
                self.event(ev.Ack(1, CMD_ARM, mavlink.MAV_RESULT_ACCEPTED, VEHICLE))

    def send(self, frame: bytes) -> None:
        self.mav.seq = (self.mav.seq + 1) % 256
        self.frames.append(frame)
        d = decode_setpoint(frame)
        self.veh.submit_setpoint(np.array(d[4]), d[3])

    # -- the flight -------------------------------------------------------------------------
    def to_flight(self) -> None:
        self.event(ev.Heartbeat(1, 1, mavlink.MAV_TYPE_QUADROTOR, 0, mavlink.MAV_STATE_STANDBY,
                                VEHICLE))
        sc = float32_scales(self.veh.scales())
        for name, v in zip(SCALE_PARAMS + (PERIOD_PARAM,),
                           (sc.max_thrust_n, *sc.max_torque_nm, float(self.control_ms))):
            self.event(ev.Parameter(1, name, v, VEHICLE))
        while self.sup.phase is not Phase.TRAJECTORY:
            self.datagram(self.step_datagram(), self.control_ms * 1e-3)
            self.veh.step()
        self.event(ev.Heartbeat(1, 1, mavlink.MAV_TYPE_QUADROTOR,
                                mavlink.MAV_MODE_FLAG_SAFETY_ARMED, mavlink.MAV_STATE_ACTIVE,
                                VEHICLE))

    def fly(self, anomalies: bool) -> None:
        self.to_flight()
        dt = self.control_ms * 1e-3
        old = None
        for k in range(5000):
            if self.sup.phase not in (Phase.TRAJECTORY, Phase.END):
                break
            data = self.step_datagram()
            if anomalies and k == 40:
                old = data
            if anomalies and k in (60, 61):
                self.datagram(data, dt)          # a re-sent step
            elif anomalies and k == 80:
                self.datagram(old, dt)           # an old sample on the link
            elif anomalies and k == 100:
                self.datagram(self.step_datagram(att=(math.nan,) * 6), dt)  # rejected
            elif anomalies and k == 120:
                self.datagram(self.step_datagram(sysid=7), dt)  # another system's
            elif anomalies and k == 140:
                self.datagram(data[:-1] + bytes([data[-1] ^ 1]), dt)  # a bad CRC
            elif anomalies and k == 160:
                self.veh.step()                  # a step lost on the link
                self.veh.step()
                continue
            elif anomalies and k == 200:
                self.datagram(data, 0.7)         # a telemetry gap (> 0.5 s)
                self.veh.step()
                continue
            self.datagram(data, dt)
            self.veh.step()

    def result(self) -> str:
        tel = self.veh.telemetry()
        doc = self.sup.summary()
        assert doc.pop("lane_steps") == self.lane_steps  # the one difference: who flew them
        return repr((self.frames, self.actions, doc, self.sup.phase, tel,
                     self.sup.store_sizes()))  # repr: NaN == NaN


@pytest.mark.parametrize("anomalies", (False, True))
@pytest.mark.parametrize("control_ms, sensors, cfg", [
    (1, "partial", {}),
    (1, "partial", {"estimates_rate_hz": 100.0, "log_path": "x.csv", "hold_s": 0.05}),
    (4, "full", {"estimator": "measured", "controller": "stc"}),
    (1, "full", {"end": "land", "observer": "explicit"}),
])
def test_the_lane_gives_the_general_paths_frames_actions_and_flight(anomalies, control_ms,
                                                                    sensors, cfg):
    runs = []
    for lane in (True, False):
        loop = Loop(lane, control_ms, sensors, duration_s=1.2, **cfg)
        loop.fly(anomalies)
        runs.append(loop)
    with_lane, general = runs
    trajectory_steps = 1200 // control_ms  # the lane flies the trajectory phase, nothing else
    assert general.lane_steps == 0 and with_lane.lane_steps > 0.9 * trajectory_steps
    assert with_lane.sup.phase is Phase.DONE and with_lane.sup.error is None
    assert with_lane.result() == general.result()
    if anomalies:
        doc = with_lane.sup.summary()
        assert doc["duplicates"] >= 2 and doc["telemetry_rejected"] >= 2
        assert doc["foreign_messages"] >= 1 and doc["bad_packets"] >= 1
        assert doc["telemetry_lost"] >= 1 and doc["telemetry_gaps"] == 1


def test_a_non_finite_wrench_raises_as_the_general_path_does():
    outcomes = []
    for lane in (True, False):
        loop = Loop(lane, duration_s=1.0)
        loop.to_flight()
        for _ in range(30):
            loop.datagram(loop.step_datagram(), 0.001)
            loop.veh.step()
        loop.sup.core.ctrl.traj_p[:] = math.nan  # the reference, hence the wrench, NaN
        with pytest.raises(NonFiniteSetpoint) as info:
            loop.datagram(loop.step_datagram(), 0.001)
        core = loop.sup.core
        outcomes.append(repr((str(info.value), core.metrics(), core.t_s, core.last_accepted_ms,
                              loop.frames)))
    assert outcomes[0] == outcomes[1]

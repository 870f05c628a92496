"""A pymavlink lockstep pilot for real OFFBOARD flights (tests/sitl/test_offboard_transitions.py).

The vehicle's lockstep clock advances on a SET_ACTUATOR_CONTROL_TARGET stamped with the step
it waits in. A non-finite one is rejected whole before it decides anything (vehicle.commands),
so it ticks the clock without touching the mode or the offboard goal: the pilot's tick. Every
offboard setpoint goes out on the same socket just before the tick of its step (UDP on
loopback keeps their order) and every command waits for its COMMAND_ACK while the vehicle waits
for the tick: the flight is a function of the steps only, never of wall time.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

from vehicle.launch import Peer, setpoint_message
from vehicle.telemetry import mavlink

TICK = (math.nan, 0.0, 0.0, 0.0)
POS_MASK = 0b110111111000       # position used (yaw kept)
VEL_MASK = 0b110111000111       # velocity used (yaw rate 0)
ACC_MASK = 0b110000111111       # acceleration only (the vehicle ignores it, counted)
ATT_MASK = 0b00000111           # quaternion + thrust (body rates ignored)
RATE_MASK = 0b10000000          # body rates + thrust (attitude ignored)


@dataclass(frozen=True)
class State:
    """One step's telemetry, NED (m, m/s) and FRD (rad, rad/s)."""

    t_s: float
    position: tuple
    velocity: tuple
    attitude: tuple
    rates: tuple


def local(kind: str, values, yaw: float = 0.0):
    """SET_POSITION_TARGET_LOCAL_NED of `kind` position | velocity | acceleration."""
    mask = {"position": POS_MASK, "velocity": VEL_MASK, "acceleration": ACC_MASK}[kind]
    p = list(values) if kind == "position" else [0.0] * 3
    v = list(values) if kind == "velocity" else [0.0] * 3
    a = list(values) if kind == "acceleration" else [0.0] * 3
    return mavlink.MAVLink_set_position_target_local_ned_message(
        0, 1, 1, mavlink.MAV_FRAME_LOCAL_NED, mask, *p, *v, *a, yaw, 0.0)


def attitude(thrust: float, roll: float = 0.0, pitch: float = 0.0, yaw: float = 0.0,
             rates=None):
    """SET_ATTITUDE_TARGET: an attitude (rad, NED) or, with `rates`, body rates (FRD)."""
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    q = [cr * cp * cy + sr * sp * sy, sr * cp * cy - cr * sp * sy,
         cr * sp * cy + sr * cp * sy, cr * cp * sy - sr * sp * cy]
    r = rates if rates is not None else (0.0, 0.0, 0.0)
    return mavlink.MAVLink_set_attitude_target_message(
        0, 1, 1, RATE_MASK if rates is not None else ATT_MASK, q, *r, thrust)


class Pilot:
    """Steps a lockstep vehicle (vehicle.launch.VehicleHandle) from `ctl` (offboard link),
    commands from `gcs` (GCS link)."""

    def __init__(self, v, gcs: Peer, ctl: Peer, control_ms: int = 4,
                 timeout_s: float = 20.0) -> None:
        self.v, self.gcs, self.ctl = v, gcs, ctl
        self.control_ms = control_ms
        self.timeout_s = timeout_s
        self.k_ms: int | None = None
        self.state: State | None = None

    def _frames(self) -> State:
        """Wait for the frames of the step the vehicle waits in (re-sends matched on time)."""
        att = lpn = None
        end = time.monotonic() + self.timeout_s  # a stall guard, not a wait for the flight
        while att is None or lpn is None:
            if time.monotonic() > end:
                raise TimeoutError(f"lockstep stalled at {self.k_ms} ms")
            for msg in self.ctl._poll(0.05):
                t = msg.get_type()
                if t not in ("ATTITUDE", "LOCAL_POSITION_NED"):
                    continue
                if self.k_ms is None:
                    self.k_ms = msg.time_boot_ms
                if msg.time_boot_ms != self.k_ms:
                    continue
                if t == "ATTITUDE":
                    att = msg
                else:
                    lpn = msg
        return State(self.k_ms * 1e-3, (lpn.x, lpn.y, lpn.z), (lpn.vx, lpn.vy, lpn.vz),
                     (att.roll, att.pitch, att.yaw),
                     (att.rollspeed, att.pitchspeed, att.yawspeed))

    def now(self) -> State:
        if self.state is None:
            self.state = self._frames()
        return self.state

    def step(self, setpoint=None, controls=TICK) -> State:
        """Send `setpoint` (if any) and the step's tick (or actuator `controls`); returns the
        next step's state."""
        self.now()
        if setpoint is not None:
            self.ctl.send_to(self.v.offboard_addr, setpoint)
        self.ctl.send_to(self.v.offboard_addr, setpoint_message(self.k_ms * 1000, controls))
        self.k_ms += self.control_ms
        self.state = self._frames()
        return self.state

    def command(self, command: int, *params: float) -> int:
        """COMMAND_LONG on the GCS link, handled at the current step; its MAV_RESULT."""
        self.now()
        p = [float(x) for x in params] + [0.0] * (7 - len(params))
        self.gcs.send_to(self.v.gcs_addr, mavlink.MAVLink_command_long_message(
            1, 1, command, 0, *p))
        ack = self.gcs.recv("COMMAND_ACK", self.timeout_s, cond=lambda m: m.command == command)
        assert ack is not None, f"no COMMAND_ACK for {command}"
        return ack.result

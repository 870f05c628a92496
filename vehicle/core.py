"""The vehicle's per-step logic, free of sockets and clocks (the offline engine mirrors it).

One control step k covers simulated time [k T, (k+1) T), T = control_ms (a whole number of ms).
What the vehicle does, exactly (the runner only adds I/O around it):

1. ``telemetry()`` is the measurement of step k: the plant state at t_k = k T (paper frame)
   converted by quadsto_sitl.frames to NED/FRD, plus the step's sensor noise (12 Gaussian draws
   made when the step begins, from ``numpy.random.default_rng(noise_seed)``, order: roll, pitch,
   yaw, p, q, r (FRD), x, y, z, vx, vy, vz (NED), each times its standard deviation; drawn only
   if a deviation is non-zero), yaw wrapped to [-pi, pi), then every value rounded to float32
   as MAVLink carries it. ``sensors="partial"``: rates and velocities are NaN.
   ``time_boot_ms = k control_ms``; ``time_usec = 1000 time_boot_ms``.
2. ``submit_setpoint(controls, time_usec)`` (the controller's reply for step k, float32 values
   widened to float64) is decoded by quadsto_sitl.actuation with the vehicle's scale parameters:
   any non-finite value rejects it whole; out-of-range values are clamped. It is obeyed only while
   armed and not in failsafe; it then replaces the held command and restarts the loss timer.
3. ``step(table)``: the command held for the whole step is the last accepted setpoint (zero
   thrust and torque right after arming), the failsafe lander while landing, or rotors off when
   disarmed. It is mixed once into four rotor forces clamped to [0, max] (RigidBodyPlant.
   set_command; ``applied_controls`` is what was really applied, normalised like a setpoint,
   ``applied_time_us`` = t_k, the stamp of the setpoint it came from), then
   the plant integrates n = physics_hz T / 1000 RK4 sub-steps of T/n, the disturbance
   (DisturbanceSet table, or None) evaluated at each sub-step start t_k + i T/n, t_k computed as
   ``k * control_us / 1e6``. Then k += 1 and the failsafe rules run in integer microseconds:
   armed, under external control (a setpoint accepted since arming), not in failsafe and
   ``t_{k+1} - t_last_setpoint > COM_OF_LOSS_T`` loses offboard; COM_OBL_RC_ACT says what
   follows: land (failsafe "land", the built-in lander), disarm at once (failsafe "disarm"), or
   hold / return, which the onboard autopilot flies (``loss_action`` tells the process; no
   failsafe state, external control ends). A landing vehicle that has rested on the ground for
   ``land_disarm_s`` disarms. Failsafe ends only with an explicit arm(). The onboard
   autopilot's command enters by ``pilot()`` (armed, no failsafe), without the loss timer.

Around it, the process (vehicle.runner) does, in lockstep: publish ATTITUDE then
LOCAL_POSITION_NED of step k on the offboard link (re-sent unchanged every ``--resend-s`` of wall
time while waiting); the first SET_ACTUATOR_CONTROL_TARGET (group 0, for this system) whose
``time_usec == k * control_us`` releases the step: ``submit_setpoint`` (whatever its outcome: a
rejected NaN reply still releases the step with the previous command held, so the loss timer
can run out in simulated time), then the disturbance channel's ``poll(t_k)`` and its ``table``,
then ``step(table)``, then step k+1 is published at once. Other stamps are counted
``setpoint_stale`` and ignored. In real time the same ``step`` runs every control_ms /
speed_factor of wall time with the latest accepted setpoint. An offline mirror that reproduces
a lockstep flight therefore calls, per step: telemetry() -> controller -> submit_setpoint(float32
controls) -> step(table evaluated by the same DisturbanceSet).
"""

from __future__ import annotations

import enum
import math
import struct
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from quadsto_sitl import frames
from quadsto_sitl.actuation import (ActuationScales, NonFiniteSetpoint, controls_from_wrench,
                                    wrench_floats, wrench_from_controls)
from quadsto_sitl.params import Airframe, ConfigError
from quadsto_sitl.rigidbody import RigidBodyPlant

from .failsafe import land_command
from .params_table import FS_DISARM, FS_LAND, FS_RETURN, FS_TERMINATE, ParamTable

# MAV_STATE and MAV_LANDED_STATE values (common dialect).
MAV_STATE_STANDBY, MAV_STATE_ACTIVE, MAV_STATE_CRITICAL = 3, 4, 5
LANDED_ON_GROUND, LANDED_IN_AIR, LANDED_LANDING = 1, 2, 4


@dataclass(frozen=True)
class CoreConfig:
    """Simulation options of the vehicle (not changeable while it runs)."""

    control_ms: int = 4
    physics_hz: int = 1000
    sensors: str = "full"  # "full" | "partial"
    noise_seed: int = 0
    noise_attitude_rad: float = 0.0
    noise_rate_radps: float = 0.0
    noise_position_m: float = 0.0
    noise_velocity_mps: float = 0.0
    initial_altitude_m: float = 0.0
    initial_yaw_rad: float = 0.0  # NED yaw (clockwise from north)
    land_disarm_s: float = 0.5

    def __post_init__(self) -> None:
        if not isinstance(self.control_ms, int) or self.control_ms < 1:
            raise ConfigError(f"control step must be a whole number >= 1 ms, "
                              f"got {self.control_ms!r}")
        if not isinstance(self.physics_hz, int) or self.physics_hz < 1:
            raise ConfigError(f"physics rate must be a whole number >= 1 Hz, "
                              f"got {self.physics_hz!r}")
        if (self.physics_hz * self.control_ms) % 1000 or self.physics_hz * self.control_ms < 1000:
            raise ConfigError(f"physics rate {self.physics_hz} Hz must be a whole multiple of the "
                              f"control rate (1/{self.control_ms} ms)")
        if self.sensors not in ("full", "partial"):
            raise ConfigError(f"sensors must be 'full' or 'partial', got {self.sensors!r}")
        for name in ("noise_attitude_rad", "noise_rate_radps", "noise_position_m",
                     "noise_velocity_mps", "initial_altitude_m", "initial_yaw_rad",
                     "land_disarm_s"):
            v = getattr(self, name)
            if not math.isfinite(v) or (v < 0 and name != "initial_yaw_rad"):
                raise ConfigError(f"{name} must be finite and >= 0, got {v!r}")

    @property
    def n_substeps(self) -> int:
        return self.physics_hz * self.control_ms // 1000

    @property
    def control_us(self) -> int:
        return self.control_ms * 1000

    @property
    def noise_std(self) -> np.ndarray:
        return np.repeat([self.noise_attitude_rad, self.noise_rate_radps, self.noise_position_m,
                          self.noise_velocity_mps], 3)


# measurement_array() indices sent (angles, body rates, position, velocity) and their signs
_MEASURED = np.array([0, 1, 2, 6, 7, 8, 9, 10, 11, 12, 13, 14])
_TO_NED = np.array([1.0, -1.0, -1.0] * 4)
_F32x16 = struct.Struct("<16f")  # the 12 measured values and the quaternion, as float32


class Telemetry(NamedTuple):
    """The measurement of one step, NED/FRD, float32 values as MAVLink carries them."""

    time_boot_ms: int
    time_usec: int
    attitude: tuple  # roll, pitch, yaw, rollspeed, pitchspeed, yawspeed (rad, rad/s)
    local_ned: tuple  # x, y, z, vx, vy, vz (m, m/s)
    quaternion: tuple  # w, x, y, z (NED)


class SetpointStatus(enum.Enum):
    ACCEPTED = "accepted"
    CLAMPED = "clamped"            # accepted after clamping out-of-range values
    NONFINITE = "nonfinite"        # rejected whole
    IGNORED_DISARMED = "ignored_disarmed"
    IGNORED_FAILSAFE = "ignored_failsafe"


class VehicleCore:
    """State machine + plant of one vehicle. See the module docstring for the step contract."""

    def __init__(self, airframe: Airframe, cfg: CoreConfig, params: ParamTable) -> None:
        self.airframe = airframe
        self.cfg = cfg
        self.params = params
        self.plant = RigidBodyPlant(airframe)
        _, _, psi = frames.euler_paper_from_ned(0.0, 0.0, cfg.initial_yaw_rad)
        self.plant.reset(position_m=(0.0, 0.0, cfg.initial_altitude_m), yaw_rad=psi)
        self.k = 0
        self._control_us, self._control_ms = cfg.control_us, cfg.control_ms  # read every step
        self._control_s, self._n_substeps = cfg.control_ms / 1000.0, cfg.n_substeps
        self._loss_timeout_us, self._loss_version = 0, -1  # COM_OF_LOSS_T in us, at version
        self.armed = False
        self.failsafe: str | None = None  # None | "land" | "disarm"
        self.command_thrust_n = 0.0
        self.command_torque_nm = np.zeros(3)
        self.last_setpoint_us = 0
        self.external = False  # a setpoint was accepted since arming: the loss timer runs
        self.loss_action: int | None = None  # hold/return after an offboard loss, for the process
        self.ground_since_us: int | None = None
        self._applied: tuple | None = None  # (applied wrench, scales) of the last step
        self._applied_controls = np.zeros(8)
        self.applied_time_us = 0  # start of the step the applied controls were held over
        self._rng = np.random.default_rng(cfg.noise_seed)
        self._std = cfg.noise_std
        self._noisy = bool(np.any(self._std > 0))
        self._partial = cfg.sensors == "partial"
        self._noise = np.zeros(12)
        self._telemetry: Telemetry | None = None
        self._scales_key: tuple | None = None
        self._scales: ActuationScales | None = None
        self._scales_version = -1
        self._begin_step()

    # ------------------------------------------------------------------ queries
    @property
    def time_us(self) -> int:
        return self.k * self._control_us

    @property
    def time_boot_ms(self) -> int:
        return self.k * self._control_ms

    def scales(self) -> ActuationScales:
        """The scales the parameters say now (built again only when one of them changed)."""
        p = self.params
        if p.version == self._scales_version:  # no parameter changed since (twice a step)
            return self._scales
        key = (p["QS_THR_MAX_N"], p["QS_TRQ_R_MAX"], p["QS_TRQ_P_MAX"], p["QS_TRQ_Y_MAX"])
        if key != self._scales_key:
            self._scales = ActuationScales(key[0], key[1:])
            self._scales_key = key
        self._scales_version = p.version
        return self._scales

    @property
    def applied_controls(self) -> np.ndarray:
        """The last step's applied wrench normalised like a setpoint, with the scales of that
        step (computed when asked: the 10 Hz streams read it, not every step)."""
        if self._applied is not None:
            (applied, scales), self._applied = self._applied, None
            self._applied_controls, _ = controls_from_wrench(float(applied[0]), applied[1:4],
                                                             scales)
        return self._applied_controls

    @property
    def landed_state(self) -> int:
        if self.plant.on_ground:
            return LANDED_ON_GROUND
        return LANDED_LANDING if self.failsafe == "land" and self.armed else LANDED_IN_AIR

    @property
    def system_status(self) -> int:
        if self.failsafe is not None:
            return MAV_STATE_CRITICAL
        return MAV_STATE_ACTIVE if self.armed else MAV_STATE_STANDBY

    def telemetry(self) -> Telemetry:
        """The measurement of the current step (computed once per step)."""
        if self._telemetry is None:
            self._telemetry = self._measure()
        return self._telemetry

    def _measure(self) -> Telemetry:
        # paper -> MAVLink: (phi, -theta, -psi), FLU -> FRD rates, NWU -> NED position and
        # velocity (frames.euler_ned_from_paper, body_frd_from_flu, vec_ned_from_paper: the
        # same products by +-1.0), yaw wrapped, + 0.0 (no -0.0 on the wire), noise, then
        # float32 as MAVLink carries it. Python floats: the IEEE operations NumPy did on the
        # gathered array (_measure_numpy, checked bit for bit in tests/unit/test_vehicle_core.py)
        # at a third of the cost, every control step.
        m = self.plant.measurement_array().tolist()
        if self._partial and not self._noisy:  # rates and velocities NaN: not computed
            nan = math.nan
            v = [m[0] + 0.0, m[1] * -1.0 + 0.0, frames.wrap_pi(m[2] * -1.0) + 0.0, nan, nan, nan,
                 m[9] + 0.0, m[10] * -1.0 + 0.0, m[11] * -1.0 + 0.0, nan, nan, nan]
        else:
            v = [m[0] + 0.0, m[1] * -1.0 + 0.0, frames.wrap_pi(m[2] * -1.0) + 0.0,
                 m[6] + 0.0, m[7] * -1.0 + 0.0, m[8] * -1.0 + 0.0,
                 m[9] + 0.0, m[10] * -1.0 + 0.0, m[11] * -1.0 + 0.0,
                 m[12] + 0.0, m[13] * -1.0 + 0.0, m[14] * -1.0 + 0.0]
            if self._noisy:
                v = [a + b for a, b in zip(v, self._noise.tolist())]
                v[2] = frames.wrap_pi(v[2])
            if self._partial:
                v[3] = v[4] = v[5] = v[9] = v[10] = v[11] = math.nan
        q = frames.quaternion_from_euler(v[0], v[1], v[2])
        try:
            f32 = _F32x16.unpack(_F32x16.pack(*v, *q))
        except OverflowError:  # beyond float32: NumPy's cast gives inf
            return self._measure_numpy()
        k = self.k
        return Telemetry(k * self._control_ms, k * self._control_us, f32[0:6], f32[6:12],
                         f32[12:16])

    def _measure_numpy(self) -> Telemetry:
        """The measurement as NumPy computes it (the reference of _measure)."""
        m = self.plant.measurement_array()
        v = m[_MEASURED] * _TO_NED
        v[2] = frames.wrap_pi(v[2])
        v += 0.0  # no -0.0 on the wire
        if self._noisy:
            v = v + self._noise
            v[2] = frames.wrap_pi(v[2])
        if self.cfg.sensors == "partial":
            v[3:6] = np.nan
            v[9:12] = np.nan
        q = frames.quaternion_from_euler(v[0], v[1], v[2])
        with np.errstate(over="ignore"):
            f32 = v.astype(np.float32).tolist()
            qf = tuple(np.asarray(q, dtype=np.float32).tolist())
        return Telemetry(self.time_boot_ms, self.time_us, tuple(f32[0:6]), tuple(f32[6:12]), qf)

    # ------------------------------------------------------------------ commands
    def arm(self) -> list[tuple[str, str]]:
        """Arm (also the explicit re-arm that ends a failsafe). Returns STATUSTEXT events."""
        events = []
        if self.failsafe is not None:
            events.append(("NOTICE", "Failsafe cleared by re-arm"))
        self.failsafe = None
        was = self.armed
        self.armed = True
        self.command_thrust_n = 0.0
        self.command_torque_nm[:] = 0.0
        self.last_setpoint_us = self.time_us
        self.external = False
        self.ground_since_us = None
        if not was:
            events.append(("INFO", "Armed"))
        return events

    def disarm(self, reason: str = "") -> list[tuple[str, str]]:
        if not self.armed:
            return []
        self.armed = False
        self.command_thrust_n = 0.0
        self.command_torque_nm[:] = 0.0
        return [("INFO", "Disarmed" + (f": {reason}" if reason else ""))]

    def submit_setpoint(self, controls, time_usec: int | None = None
                        ) -> tuple[SetpointStatus, int]:
        """Decode and (if armed, no failsafe) hold a group-0 setpoint.

        Returns (status, n_clamped). ``time_usec`` is informational (the runner matches it).
        """
        scales = self.scales()
        w = wrench_floats(controls, scales)  # the per-step case, in Python floats
        if w is None:
            try:
                wr = wrench_from_controls(controls, scales)
            except NonFiniteSetpoint:
                return SetpointStatus.NONFINITE, 0
            thrust, torque, n_clamped = wr.thrust_n, wr.torque_flu_nm, wr.n_clamped
        else:
            thrust, torque, n_clamped = w[0], w[1:4], w[4]
        if not self.armed:
            return SetpointStatus.IGNORED_DISARMED, n_clamped
        if self.failsafe is not None:
            return SetpointStatus.IGNORED_FAILSAFE, n_clamped
        self.command_thrust_n = thrust
        self.command_torque_nm[:] = torque
        self.last_setpoint_us = self.k * self._control_us
        self.external = True
        return (SetpointStatus.CLAMPED if n_clamped else SetpointStatus.ACCEPTED), n_clamped

    def pilot(self, thrust_n: float, torque_flu_nm) -> None:
        """Hold the onboard autopilot's wrench (armed, no failsafe); ends external control."""
        if not self.armed or self.failsafe is not None:
            return
        self.command_thrust_n = float(thrust_n)
        self.command_torque_nm[:] = torque_flu_nm
        self.external = False

    # ------------------------------------------------------------------ the step
    def step(self, table: np.ndarray | None = None) -> list[tuple[str, str]]:
        """Integrate step k -> k+1 (see module docstring). Returns STATUSTEXT events."""
        if self.armed and self.failsafe == "land":
            thrust, torque = land_command(self.plant.measurement_array(), self.airframe,
                                          self.params["QS_LAND_SPEED"])
        elif self.armed:
            thrust, torque = self.command_thrust_n, self.command_torque_nm
        else:
            thrust, torque = 0.0, (0.0, 0.0, 0.0)
        self._applied = (self.plant.set_command(thrust, torque), self.scales())
        t_us = self.applied_time_us = self.k * self._control_us
        self.plant.advance(self._control_s, self._n_substeps, t0_s=t_us / 1e6, table=table)
        self.k += 1
        events = self._rules()
        self._begin_step()
        return events

    # ------------------------------------------------------------------ the held step
    # The lockstep loop's common step (vehicle.lockstep_fast): an accepted, unclamped setpoint
    # stamped t_k, then step(None), with nothing for the rules to do. The compiled kernel
    # (quadsto_sitl.mavwire.step_kernel) does the numerics on the plant's and this core's
    # arrays; these two say when that is the whole step and carry out the rest of its state.
    def held_step_ready(self) -> bool:
        """submit_setpoint of a finite, in-range setpoint then step(None) would only hold it
        and integrate: armed, no failsafe, no loss action pending, no sensor noise, no
        parameter changed since the scales and the loss timeout were read, and that timeout
        not shorter than one step (it cannot run out at t_{k+1})."""
        v = self.params.version
        return self.armed and self.failsafe is None and self.loss_action is None \
            and not self._noisy and v == self._scales_version and v == self._loss_version \
            and self._control_us <= self._loss_timeout_us

    def held_step_done(self, thrust_n: float, n_clamped: int, on_ground: bool) -> None:
        """The Python state of submit_setpoint + step(None) after the kernel held the setpoint
        (thrust_n, the torque it wrote) and integrated the plant (n_clamped rotors)."""
        t_us = self.k * self._control_us
        self.command_thrust_n = thrust_n
        self.last_setpoint_us = t_us
        self.external = True
        plant = self.plant
        plant.clamped_rotors = n_clamped
        self._applied = (plant.applied.copy(), self._scales)
        self.applied_time_us = t_us
        plant.on_ground = on_ground
        plant.time_s = t_us / 1e6 + self._control_s
        self.k += 1
        self._telemetry = None  # (_begin_step without noise)

    def _rules(self) -> list[tuple[str, str]]:
        now = self.k * self._control_us
        if self.armed and self.failsafe is None and self.external:
            p = self.params
            if p.version != self._loss_version:  # no parameter changed: the timeout is known
                self._loss_timeout_us = int(round(p["COM_OF_LOSS_T"] * 1e6))
                self._loss_version = p.version
            timeout_us = self._loss_timeout_us
            if now - self.last_setpoint_us > timeout_us:
                lost = (now - self.last_setpoint_us) / 1e6
                action = int(self.params["COM_OBL_RC_ACT"])
                if action in (FS_TERMINATE, FS_DISARM):
                    self.failsafe = "disarm"
                    return [("CRITICAL", f"Failsafe: no setpoint for {lost:.3f} s, disarming")] \
                        + self.disarm("failsafe")
                if action == FS_LAND:
                    self.failsafe = "land"
                    self.ground_since_us = None
                    return [("CRITICAL", f"Failsafe: no setpoint for {lost:.3f} s, landing")]
                self.external = False
                self.loss_action = action
                what = "returning" if action == FS_RETURN else "holding"
                return [("CRITICAL", f"Failsafe: no setpoint for {lost:.3f} s, {what} "
                         f"(COM_OBL_RC_ACT {action})")]
        if self.armed and self.failsafe == "land":
            if self.plant.on_ground:
                if self.ground_since_us is None:
                    self.ground_since_us = now
                elif now - self.ground_since_us >= int(round(self.cfg.land_disarm_s * 1e6)):
                    return [("NOTICE", "Failsafe landing complete")] + self.disarm("landed")
            else:
                self.ground_since_us = None
        return []

    def _begin_step(self) -> None:
        self._telemetry = None
        if self._noisy:
            self._noise = self._rng.standard_normal(12) * self._std

"""The vehicle's onboard autopilot: the paper's cascade on the vehicle's own measurements.

`Autopilot` runs quadsto_sitl.offboard_core.OffboardCore, the very class the offboard daemon
runs (STO on the measured [phi theta psi x y z], position BSMC -> attitude BSMC), once per
control step on the step's telemetry (float32 NED/FRD, with the configured sensor noise) and
hands the wrench to VehicleCore.pilot. Its references are quadsto_sitl.reference segments,
planned to each goal with the limits of PX4's MPC_* parameters and re-planned from the current
reference state, so position, velocity and acceleration stay continuous across goal changes
(a path of two segments, brake then go, when one cannot keep within the limits; `step`
switches the controller to the next at its start). Engaging (from Idle, an attitude or
actuator setpoint) starts a fresh OffboardCore (observer and filters reset) and plans from the
measured state, brought within the limits at their accelerations.

`Onboard` joins the flight-mode machine (vehicle.modes) to the autopilot and the core: it turns
the machine's Decisions into arming, goals and STATUSTEXTs. No sockets here.
"""

from __future__ import annotations

import math

import numpy as np

from quadsto_sitl import frames
from quadsto_sitl.cascade import ST, CascadeConfig
from quadsto_sitl.compensation import OB
from quadsto_sitl.offboard_core import OffboardCore
from quadsto_sitl.params import Airframe
from quadsto_sitl.reference import Limits, hold, plan

from .core import Telemetry, VehicleCore
from .mission_exec import MissionExecutor
from .failsafe import attitude_command
from .modes import Attitude, Decision, External, FlightModes, GoTo, Idle, Mode, Sample, Velocity


def _paper(position_ned) -> np.ndarray:
    return np.array([position_ned[0], -position_ned[1], -position_ned[2]], dtype=np.float64)


class Autopilot:
    """Goals (vehicle.modes GoTo / Velocity) -> smooth references -> cascade wrench."""

    def __init__(self, airframe: Airframe, core: VehicleCore,
                 config: CascadeConfig = CascadeConfig()) -> None:
        self.airframe = airframe
        self.vcore = core
        self.config = config
        self.period_s = core.cfg.control_ms / 1000.0
        self.oc: OffboardCore | None = None
        self.path = None          # the reference.Path flown (its goal at its end)
        self.segment = None       # the path's segment the controller tracks now
        self.goal = None
        self.start_ms = 0
        self._seed = False  # the observer's velocity estimate still to be set (engaged anew)

    @property
    def engaged(self) -> bool:
        return self.oc is not None

    def limits(self, speed_mps: float = math.nan) -> Limits:
        p = self.vcore.params
        vmax = p["MPC_XY_VEL_MAX"]  # every horizontal speed flown is capped by it (PX4)
        return Limits(min(p["MPC_XY_CRUISE"], vmax), p["MPC_Z_VEL_MAX_UP"],
                      p["MPC_Z_VEL_MAX_DN"], p["MPC_ACC_HOR"], p["MPC_ACC_UP_MAX"],
                      math.radians(p["MPC_YAWRAUTO_MAX"])).with_horizontal_speed(
                          min(speed_mps, vmax) if speed_mps > 0 else speed_mps)

    def _t(self, tel: Telemetry) -> float:
        return (tel.time_boot_ms - self.start_ms) * 1e-3

    def disengage(self) -> None:
        self.oc, self.path, self.segment, self.goal = None, None, None, None

    def fly(self, goal, tel: Telemetry) -> None:
        """Plan the reference to `goal` from the state at this step (engaging if needed)."""
        start = None
        if self.oc is None:
            self.oc = OffboardCore(self.airframe, hold(0.0, [0.0] * 4), self.config,
                                   self.vcore.scales(),
                                   duration_s=math.inf, period_s=self.period_s)
            self.oc.start()
            self._seed = True
            self.start_ms = tel.time_boot_ms
            _, _, psi = frames.euler_paper_from_ned(*tel.attitude[0:3])
            pos, vel = _paper(tel.local_ned[0:3]), _paper(tel.local_ned[3:6])
            start = ([psi, *pos], [0.0, *vel])
        t0 = self._t(tel)
        if isinstance(goal, GoTo):
            target = [math.nan if math.isnan(goal.yaw_ned) else -goal.yaw_ned,
                      *_paper(goal.position_ned)]
            path = plan(t0, self.limits(goal.speed_mps), previous=self.path, start=start,
                        position=target)
        else:
            v = _paper(goal.velocity_ned)
            path = plan(t0, self.limits(), previous=self.path, start=start,
                        velocity=[-goal.yaw_rate, *v])
        self.path, self.goal = path, goal
        self.segment = path.at(t0)
        self.oc.set_trajectory(self.segment)

    def step(self, tel: Telemetry) -> np.ndarray | None:
        """The wrench [thrust_n, tau_roll, tau_pitch, tau_yaw] (FLU) for this step, or None."""
        seg = self.path.at(self._t(tel))
        if seg is not self.segment:  # the path's next segment (it starts in the last's state)
            self.segment = seg
            self.oc.set_trajectory(seg)
        if self.oc.process(tel.time_boot_ms, tel.attitude, tel.local_ned) is None:
            return None
        if self._seed:
            self._seed_velocity()
        return self.oc.ctrl.wrench

    def _seed_velocity(self) -> None:
        """After the first step of a fresh OffboardCore: its STO started at a zero velocity
        estimate (cascade.start_observers), right from rest but not when the autopilot takes
        over a moving vehicle (after attitude or actuator setpoints): the law then sees the
        reference's speed as an error and speeds up (+0.9 m/s entering at 4.9 m/s). The
        measured rates (paper frame, as the core took them) start the estimate instead."""
        self._seed = False
        v = self.oc.vmeas
        if np.all(np.isfinite(v)):
            ob = self.oc.ctrl.state[ST.obs:ST.obs + OB.size]
            ob[OB.z2h:OB.z2h + 6] = v
            ob[OB.z2e:OB.z2e + 6] = v

    def reached(self, tel: Telemetry, radius_m: float) -> bool:
        """The reference has arrived; for a position goal the vehicle is within radius_m too."""
        if self.path is None or self._t(tel) < self.path.end_s:
            return False
        if not isinstance(self.goal, GoTo):
            return True
        g = self.path.goal()
        return float(np.linalg.norm(_paper(tel.local_ned[0:3]) - g[1:4])) <= radius_m


class Onboard:
    """Flight modes + autopilot + core: Decisions carried out, one call per event."""

    def __init__(self, airframe: Airframe, core: VehicleCore,
                 config: CascadeConfig = CascadeConfig()) -> None:
        self.core = core
        self.airframe = airframe
        self.modes = FlightModes(core.params)
        self.autopilot = Autopilot(airframe, core, config)

    def attach_mission(self, store, home) -> None:
        """Fly `store` (vehicle.mission.MissionStore) in AUTO.MISSION, positions from `home`."""
        self.modes.mission = MissionExecutor(store, self.core.params, home,
                                             lambda: self.modes.home_ned[2])

    def sample(self) -> Sample:
        c = self.core
        t = c.telemetry()
        return Sample(c.time_us / 1e6, c.armed, c.plant.on_ground, tuple(t.local_ned[0:3]),
                      t.attitude[2], c.failsafe is not None)

    @property
    def custom_mode(self) -> int:
        if self.core.failsafe == "land":
            return Mode.LAND.custom_mode  # the core's own failsafe lander
        return self.modes.mode.custom_mode

    def apply(self, d: Decision) -> list:
        """Carry out a Decision; returns the STATUSTEXT events to send."""
        texts = list(d.texts)
        if d.arm is True:
            texts = self.core.arm() + texts
        elif d.arm is False:
            texts += self.core.disarm(d.reason)
        if d.goal is not None:
            if isinstance(d.goal, (GoTo, Velocity)) and self.core.armed:
                self.autopilot.fly(d.goal, self.core.telemetry())
            else:
                self.autopilot.disengage()
        return texts

    def before_step(self) -> None:
        """The autopilot's (or idle) command for this step; External leaves the setpoints."""
        c = self.core
        if not c.armed or c.failsafe is not None or isinstance(self.modes.goal, External):
            return
        g = self.modes.goal
        if isinstance(g, Attitude):
            phi, theta, psi = (None, None, None) if g.attitude_ned is None else \
                frames.euler_paper_from_ned(*g.attitude_ned)
            rates = None if g.body_rates_frd is None else frames.body_flu_from_frd(
                g.body_rates_frd)
            thrust, torque = attitude_command(
                c.plant.measurement_array(), self.airframe, g.thrust * c.scales().max_thrust_n,
                None if phi is None else (phi, theta, psi), rates)
            c.pilot(thrust, torque)
            return
        if isinstance(g, Idle) or not self.autopilot.engaged:
            c.pilot(0.0, (0.0, 0.0, 0.0))
            return
        w = self.autopilot.step(c.telemetry())
        if w is not None:
            c.pilot(w[0], w[1:4])

    def actuator_setpoint(self) -> tuple[bool, list]:
        """A SET_ACTUATOR_CONTROL_TARGET arrived: (obeyed, STATUSTEXT events of what the modes
        decided). The per-step case (FlightModes.actuator_as_is) builds no Sample."""
        c = self.core
        if self.modes.actuator_as_is(c.time_us / 1e6, c.armed):
            return True, []
        obey, decision = self.modes.actuator_setpoint(self.sample())
        return obey, self.apply(decision)

    def after_step(self) -> list:
        """Mode logic after a physics step (offboard loss, takeoff done, landing, RTL phases)."""
        if self.core.loss_action is None and self.modes.quiet(self.core.armed):
            return []  # what step() and apply() would give, without the Sample and Decision
        texts = []
        s = self.sample()
        if self.core.loss_action is not None:
            action, self.core.loss_action = self.core.loss_action, None
            texts += self.apply(self.modes.offboard_lost(s, action))
            s = self.sample()
        reached = self.autopilot.engaged and self.autopilot.reached(
            self.core.telemetry(), self.core.params["NAV_ACC_RAD"])
        texts += self.apply(self.modes.step(s, reached))
        return texts

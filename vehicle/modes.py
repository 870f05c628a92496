"""PX4 flight modes as a socket-free state machine: events in (commands, setpoints, steps), a
`Decision` out (command result, the autopilot's new goal, arm/disarm, STATUSTEXTs).

Encoding as PX4: HEARTBEAT custom_mode = main << 16 | sub << 24 with
MAV_MODE_FLAG_CUSTOM_MODE_ENABLED; DO_SET_MODE carries (base_mode, main, sub). Goals are NED
(m, rad) relative to the local origin; the autopilot (vehicle.autopilot) turns them into smooth
references. What each mode does:

* AUTO.LOITER (Hold; also POSCTL, which without RC sticks holds): in the air, brake and hold;
  on the ground, idle. The mode at boot and after an auto-disarm.
* AUTO.TAKEOFF: climb to MIS_TAKEOFF_ALT (or NAV_TAKEOFF's altitude) above home, then Hold.
* AUTO.LAND: descend at MPC_LAND_SPEED; landed -> idle; COM_DISARM_LAND s later, disarm.
* AUTO.RTL: climb to RTL_RETURN_ALT (if lower), fly home, land as AUTO.LAND.
* AUTO.MISSION: flown by the mission executor (vehicle.mission_exec) when one is attached.
* OFFBOARD: setpoints rule (SET_POSITION_TARGET_* via the autopilot, SET_ACTUATOR_CONTROL_TARGET
  directly). Entered only while setpoints stream (one within COM_OF_LOSS_T); their loss after
  COM_OF_LOSS_T -> COM_OBL_RC_ACT (hold, return, land, disarm).

PX4's answers: in-air disarm DENIED unless param2 = 21196; a mode that cannot be entered now
TEMPORARILY_REJECTED; unknown modes/commands DENIED/UNSUPPORTED. Compatibility with the
offboard daemon's flight from the ground: actuator setpoints to a vehicle armed and idle on the
ground enter OFFBOARD by themselves (announced).
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass, field
from typing import NamedTuple

from .params_table import FS_LAND, FS_RETURN, FS_TERMINATE, FS_DISARM, ParamTable

MAIN_POSCTL, MAIN_AUTO, MAIN_OFFBOARD = 3, 4, 6
FORCE_DISARM = 21196
ACCEPTED, TEMP_REJECTED, DENIED, UNSUPPORTED, IN_PROGRESS = 0, 1, 2, 3, 5
TAKEOFF_TOL_M = 0.1
LANDED_CONFIRM_S = 0.3


class Mode(enum.Enum):
    """PX4 (main, sub) modes the vehicle flies."""

    POSCTL = (MAIN_POSCTL, 0)
    READY = (MAIN_AUTO, 1)
    TAKEOFF = (MAIN_AUTO, 2)
    HOLD = (MAIN_AUTO, 3)
    MISSION = (MAIN_AUTO, 4)
    RTL = (MAIN_AUTO, 5)
    LAND = (MAIN_AUTO, 6)
    OFFBOARD = (MAIN_OFFBOARD, 0)

    @property
    def custom_mode(self) -> int:
        return (self.value[0] << 16) | (self.value[1] << 24)

    @property
    def label(self) -> str:
        return {"HOLD": "AUTO.LOITER", "READY": "AUTO.READY", "TAKEOFF": "AUTO.TAKEOFF",
                "MISSION": "AUTO.MISSION", "RTL": "AUTO.RTL", "LAND": "AUTO.LAND"}.get(
                    self.name, self.name)

    @classmethod
    def from_px4(cls, main: int, sub: int) -> Mode | None:
        if main == MAIN_AUTO and sub == 0:
            sub = 3  # AUTO without a sub mode: PX4 takes Hold
        for m in cls:
            if m.value == (main, sub if main == MAIN_AUTO else 0):
                return m
        return None


# ---------------------------------------------------------------------------- goals
@dataclass(frozen=True)
class GoTo:
    """Fly to position_ned (NaN keeps that axis) with yaw_ned (NaN keeps it); speed_mps NaN =
    MPC_XY_CRUISE."""

    position_ned: tuple
    yaw_ned: float = math.nan
    speed_mps: float = math.nan


@dataclass(frozen=True)
class Velocity:
    """Fly velocity_ned (m/s) with yaw_rate (rad/s), smoothly reached; (0, 0, 0) = brake."""

    velocity_ned: tuple
    yaw_rate: float = 0.0


@dataclass(frozen=True)
class Attitude:
    """SET_ATTITUDE_TARGET: attitude_ned (roll, pitch, yaw) or body_rates_frd, with a collective
    thrust (0..1 of QS_THR_MAX_N); the built-in stabiliser flies it, not the cascade."""

    thrust: float
    attitude_ned: tuple | None = None
    body_rates_frd: tuple | None = None


@dataclass(frozen=True)
class Idle:
    """Autopilot off, rotors at zero thrust (on the ground)."""


@dataclass(frozen=True)
class External:
    """Autopilot off: SET_ACTUATOR_CONTROL_TARGET drives the rotors."""


BRAKE = Velocity((0.0, 0.0, 0.0))


class Sample(NamedTuple):
    """What the machine sees of the vehicle: sim time, arming, ground contact, NED state
    (a NamedTuple: two are built every control step)."""

    time_s: float
    armed: bool
    on_ground: bool
    position_ned: tuple = (0.0, 0.0, 0.0)
    yaw_ned: float = 0.0
    failsafe: bool = False


@dataclass
class Decision:
    """What the process does after one event."""

    result: int | None = None       # MAV_RESULT for a command
    goal: object | None = None      # GoTo | Velocity | Idle | External: the autopilot's new goal
    arm: bool | None = None         # True arm, False disarm
    reason: str = ""
    texts: list = field(default_factory=list)

    def say(self, severity: str, text: str) -> Decision:
        self.texts.append((severity, text))
        return self


class FlightModes:
    """The mode, its phase and the offboard setpoint bookkeeping (see the module docstring)."""

    def __init__(self, params: ParamTable) -> None:
        self.params = params
        self.mode = Mode.HOLD
        self.home_ned = (0.0, 0.0, 0.0)
        self.phase = ""                    # RTL: climb | return | land; LAND: descend | landed
        self.goal: object = Idle()
        self.speed_mps = math.nan          # DO_CHANGE_SPEED for this flight
        self.setpoint_s = -math.inf        # sim time of the last offboard setpoint (any kind)
        self.setpoint_kind = ""            # actuator | local | global | attitude
        self.offboard_goal: object | None = None
        self.mission = None                # a mission executor (vehicle.mission_exec) if any
        self._landed_s: float | None = None

    # ---------------------------------------------------------------- queries
    def loss_s(self) -> float:
        return self.params["COM_OF_LOSS_T"]

    def streaming(self, now_s: float) -> bool:
        return now_s - self.setpoint_s <= self.loss_s()

    def _enter(self, mode: Mode, goal, d: Decision, phase: str = "") -> Decision:
        if mode is not self.mode:
            d.say("INFO", f"Mode: {mode.label}")
            if self.mode is Mode.MISSION and self.mission is not None:
                self.mission.pause()
        self.mode, self.phase, self.goal = mode, phase, goal
        self._landed_s = None
        d.goal = goal
        return d

    def _hold(self, s: Sample, d: Decision, mode: Mode = Mode.HOLD) -> Decision:
        return self._enter(mode, Idle() if s.on_ground else BRAKE, d)

    # ---------------------------------------------------------------- arming
    def arm(self, s: Sample) -> Decision:
        """Arming idles the rotors (as PX4 on the ground; a vehicle started in the air falls
        until a takeoff, a mode or setpoints); in OFFBOARD the setpoints keep ruling."""
        d = Decision(ACCEPTED, arm=True)
        if s.armed and not s.failsafe:  # already armed (e.g. a controller taking over): no-op
            return Decision(ACCEPTED)
        if self.mode is Mode.OFFBOARD:
            d.goal = self.goal
            return d
        return self._enter(Mode.HOLD, Idle(), d)

    def disarm(self, s: Sample, force: bool) -> Decision:
        if s.armed and not s.on_ground and not force:
            return Decision(DENIED).say("CRITICAL", "Disarming denied: not landed")
        d = Decision(ACCEPTED, arm=False, reason="forced" if not s.on_ground else "command")
        self.mode, self.phase, self.goal = Mode.HOLD, "", Idle()
        d.goal = self.goal
        return d

    # ---------------------------------------------------------------- commands
    def set_mode(self, mode: Mode | None, s: Sample) -> Decision:
        if mode is None:
            return Decision(DENIED).say("WARNING", "Mode change denied: unknown mode")
        if mode is Mode.OFFBOARD:
            return self.start_offboard(s)
        if mode is Mode.TAKEOFF:
            return self.takeoff(s, math.nan)
        if mode is Mode.LAND:
            return self.land(s)
        if mode is Mode.RTL:
            return self.rtl(s)
        if mode is Mode.MISSION:
            return self.start_mission(s, None)
        if mode is Mode.READY and not s.on_ground:
            return Decision(TEMP_REJECTED).say("CRITICAL", "AUTO.READY denied: not landed")
        return self._hold(s, Decision(ACCEPTED), mode)

    def start_offboard(self, s: Sample) -> Decision:
        if not self.streaming(s.time_s):
            return Decision(TEMP_REJECTED).say(
                "CRITICAL", "Switching to OFFBOARD is currently not available: no setpoints")
        goal = External() if self.setpoint_kind == "actuator" else (self.offboard_goal or BRAKE)
        return self._enter(Mode.OFFBOARD, goal, Decision(ACCEPTED))

    def takeoff(self, s: Sample, alt_rel_m: float) -> Decision:
        if not s.armed:
            return Decision(DENIED).say("CRITICAL", "Takeoff denied: disarmed")
        if not (math.isfinite(alt_rel_m) and alt_rel_m > 0):
            alt_rel_m = self.params["MIS_TAKEOFF_ALT"]
        down = self.home_ned[2] - alt_rel_m
        goal = GoTo((s.position_ned[0], s.position_ned[1], down), s.yaw_ned)
        return self._enter(Mode.TAKEOFF, goal, Decision(ACCEPTED))

    def land(self, s: Sample) -> Decision:
        if not s.armed:
            return Decision(DENIED).say("CRITICAL", "Land denied: disarmed")
        if s.on_ground:
            return self._enter(Mode.LAND, Idle(), Decision(ACCEPTED), "landed")
        goal = Velocity((0.0, 0.0, self.params["MPC_LAND_SPEED"]))
        return self._enter(Mode.LAND, goal, Decision(ACCEPTED), "descend")

    def rtl(self, s: Sample) -> Decision:
        if not s.armed or s.on_ground:
            return Decision(TEMP_REJECTED).say("CRITICAL", "Return denied: not flying")
        down = min(s.position_ned[2], self.home_ned[2] - self.params["RTL_RETURN_ALT"])
        goal = GoTo((s.position_ned[0], s.position_ned[1], down), math.nan)
        return self._enter(Mode.RTL, goal, Decision(ACCEPTED), "climb")

    def reposition(self, s: Sample, position_ned: tuple, yaw_ned: float,
                   speed_mps: float) -> Decision:
        if not s.armed or s.on_ground:
            return Decision(TEMP_REJECTED).say("CRITICAL", "Reposition denied: not flying")
        if not all(math.isfinite(v) or math.isnan(v) for v in position_ned):
            return Decision(DENIED)
        if math.isfinite(speed_mps) and speed_mps > 0:
            self.speed_mps = speed_mps
        return self._enter(Mode.HOLD, GoTo(tuple(position_ned), yaw_ned, self.speed_mps),
                           Decision(ACCEPTED))

    def change_speed(self, speed_type: int, speed_mps: float) -> Decision:
        if speed_type not in (0, 1) or not math.isfinite(speed_mps):
            return Decision(DENIED)
        if speed_mps == -2:
            self.speed_mps = math.nan
        elif speed_mps > 0:
            self.speed_mps = speed_mps
        elif speed_mps != -1:
            return Decision(DENIED)
        d = Decision(ACCEPTED)
        if isinstance(self.goal, GoTo):  # the segment under way is re-planned at the new speed
            g = self.goal
            self.goal = d.goal = GoTo(g.position_ned, g.yaw_ned, self.speed_mps)
        if self.mission is not None:
            self.mission.speed_mps = self.speed_mps
        return d

    def set_home(self, s: Sample, home_ned: tuple | None) -> Decision:
        """DO_SET_HOME: here (None) or the given NED point."""
        if home_ned is None:
            home_ned = tuple(s.position_ned)
        if not all(math.isfinite(v) for v in home_ned):
            return Decision(DENIED)
        self.home_ned = tuple(float(v) for v in home_ned)
        return Decision(ACCEPTED).say("INFO", "Home position set")

    def start_mission(self, s: Sample, first_item: int | None) -> Decision:
        if self.mission is None or not self.mission.ready():
            return Decision(TEMP_REJECTED).say("CRITICAL", "Mission denied: no valid mission")
        if not s.armed:
            return Decision(DENIED).say("CRITICAL", "Mission denied: disarmed")
        d = self._enter(Mode.MISSION, Idle(), Decision(ACCEPTED))
        return self._mission_result(s, d, *self.mission.start(s, first_item))

    def _mission_result(self, s: Sample, d: Decision, goal, texts, done) -> Decision:
        d.texts += texts
        if goal is not None:
            self.goal = d.goal = goal
        if done == "rtl":
            r = self.rtl(s)
            r.result, r.texts = d.result, d.texts + r.texts
            return r
        if done == "hold":
            return self._hold(s, d)
        return d

    # ---------------------------------------------------------------- setpoints
    def actuator_as_is(self, time_s: float, armed: bool) -> bool:
        """Note a SET_ACTUATOR_CONTROL_TARGET at `time_s`; True when it is obeyed with nothing
        to decide: disarmed (the core ignores it) or armed in OFFBOARD on actuator setpoints
        (the lockstep control step: no Sample, no Decision). Else actuator_setpoint decides."""
        self.setpoint_s, self.setpoint_kind = time_s, "actuator"
        return not armed or (self.mode is Mode.OFFBOARD and isinstance(self.goal, External))

    def actuator_setpoint(self, s: Sample) -> tuple[bool, Decision]:
        """Whether a SET_ACTUATOR_CONTROL_TARGET is obeyed now (the core checks arming)."""
        d = Decision()
        if self.actuator_as_is(s.time_s, s.armed):
            return True, d
        if self.mode is Mode.OFFBOARD:  # OFFBOARD on another setpoint kind: switch to actuators
            self._enter(Mode.OFFBOARD, External(), d)
            return True, d
        if self.mode in (Mode.HOLD, Mode.READY, Mode.POSCTL) and isinstance(self.goal, Idle):
            self._enter(Mode.OFFBOARD, External(), d)
            d.say("INFO", "Offboard: actuator setpoints to an idle vehicle")
            return True, d
        return False, d

    def offboard_setpoint(self, s: Sample, kind: str, goal) -> Decision:
        """A position/velocity setpoint (already validated); obeyed in OFFBOARD only."""
        self.setpoint_s, self.setpoint_kind = s.time_s, kind
        changed = goal != self.offboard_goal
        self.offboard_goal = goal
        d = Decision()
        if self.mode is Mode.OFFBOARD and (changed or isinstance(self.goal, External)):
            self.goal = d.goal = goal
        return d

    # ---------------------------------------------------------------- each step
    def offboard_lost(self, s: Sample, action: int) -> Decision:
        """The core's actuator-setpoint timer ran out with COM_OBL_RC_ACT hold or return."""
        if action == FS_RETURN:
            d = self.rtl(s)
            if d.result == ACCEPTED:
                return d
        return self._hold(s, Decision())

    def quiet(self, armed: bool) -> bool:
        """step() decides nothing now whatever the Sample: armed in OFFBOARD on actuator
        setpoints (External: no loss timer here, the core's runs; no phase to follow). The
        Onboard skips the Sample and the Decision of such a step (every lockstep step)."""
        return armed and self.mode is Mode.OFFBOARD and isinstance(self.goal, External) \
            and self.phase != "landed"

    def step(self, s: Sample, reached: bool) -> Decision:
        """After a physics step; `reached` = the autopilot's reference has arrived at its goal."""
        d = Decision()
        if not s.armed:
            if self.mode is not Mode.HOLD and self.mode is not Mode.READY:
                self._enter(Mode.HOLD, Idle(), d)
            return d
        m = self.mode
        if m is Mode.OFFBOARD and not isinstance(self.goal, External) \
                and not self.streaming(s.time_s):
            return self._loss(s, d)
        if m is Mode.TAKEOFF and reached and abs(s.position_ned[2] - self.goal.position_ned[2]) \
                < TAKEOFF_TOL_M:
            return self._enter(Mode.HOLD, BRAKE, d.say("INFO", "Takeoff complete"))
        if m is Mode.RTL and self.phase == "climb" and reached:
            self.phase = "return"
            home_at_alt = (self.home_ned[0], self.home_ned[1], self.goal.position_ned[2])
            self.goal = d.goal = GoTo(home_at_alt, math.nan, self.speed_mps)
        elif m is Mode.RTL and self.phase == "return" and reached:
            self.phase = "land"
            self.goal = d.goal = Velocity((0.0, 0.0, self.params["MPC_LAND_SPEED"]))
        if m is Mode.MISSION and self.mission is not None:
            d = self._mission_result(s, d, *self.mission.step(s, reached))
            if self.mode is not Mode.MISSION:
                return d
        if self.phase == "landed" or (isinstance(self.goal, Velocity) and s.on_ground
                                      and self.goal.velocity_ned[2] > 0):
            return self._landing(s, d)
        return d

    def _loss(self, s: Sample, d: Decision) -> Decision:
        action = int(self.params["COM_OBL_RC_ACT"])
        lost = s.time_s - self.setpoint_s
        if action in (FS_TERMINATE, FS_DISARM):
            d.say("CRITICAL", f"Offboard lost for {lost:.3f} s: disarming")
            d.arm, d.reason = False, "offboard lost"
            self.mode, self.goal = Mode.HOLD, Idle()
            d.goal = self.goal
            return d
        if action == FS_LAND:
            return self.land(s).say("CRITICAL", f"Offboard lost for {lost:.3f} s: landing")
        if action == FS_RETURN:
            r = self.rtl(s)
            if r.result == ACCEPTED:
                return r.say("CRITICAL", f"Offboard lost for {lost:.3f} s: returning")
        return self._hold(s, d).say("CRITICAL", f"Offboard lost for {lost:.3f} s: holding")

    def _landing(self, s: Sample, d: Decision) -> Decision:
        """On the ground while descending: idle, then disarm after COM_DISARM_LAND."""
        if not s.on_ground:
            self._landed_s = None
            return d
        if self._landed_s is None:
            self._landed_s = s.time_s
            return d
        if self.phase != "landed" and s.time_s - self._landed_s >= LANDED_CONFIRM_S:
            self.phase, self.goal, d.goal = "landed", Idle(), Idle()
            d.say("INFO", "Landing detected")
            self._landed_s = s.time_s
        delay = self.params["COM_DISARM_LAND"]
        if self.phase == "landed" and delay > 0 and s.time_s - self._landed_s >= delay:
            d.arm, d.reason = False, "landed"
            self.mode, self.phase, self.goal = Mode.HOLD, "", Idle()
            d.goal = self.goal
        return d

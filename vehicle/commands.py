"""Flight commands and offboard setpoints: handlers that feed vehicle.modes through Onboard.

Commands (COMMAND_LONG and COMMAND_INT alike; COMMAND_INT's x, y are degE7 in global frames):
COMPONENT_ARM_DISARM (400; disarm in the air DENIED unless param2 = 21196), NAV_TAKEOFF (22;
param7 AMSL, NaN = MIS_TAKEOFF_ALT; a value below home's altitude is taken as relative, as
MAVProxy sends it), NAV_LAND (21), NAV_RETURN_TO_LAUNCH (20), DO_SET_MODE (176; param2/3 = PX4
main/sub mode), DO_REPOSITION (192; MAVSDK goto_location: param1 speed, param4 yaw rad,
lat/lon/alt AMSL), DO_CHANGE_SPEED (178), MISSION_START (300), DO_SET_HOME (179). Their
fields are checked against vehicle.field_ranges.COMMANDS before a handler runs (out of
range: DENIED); a commanded speed above MPC_XY_VEL_MAX is clamped to it, one at or below
FLT_EPSILON means the default, as PX4 flies them.

Setpoints: SET_POSITION_TARGET_LOCAL_NED (frame LOCAL_NED) and SET_POSITION_TARGET_GLOBAL_INT
(GLOBAL_INT / GLOBAL_RELATIVE_ALT_INT) by type_mask: position (+ yaw) -> a GoTo, else
velocity (+ yaw rate) -> a Velocity; acceleration/force-only and other frames are ignored.
SET_ATTITUDE_TARGET: quaternion (NED), else all three body rates (FRD), with thrust 0..1
(clamped) -> an Attitude, flown by the built-in stabiliser (vehicle.failsafe).
A used field that is not finite (or a quaternion of norm outside 0.9-1.1) rejects it whole;
a position outside the flight envelope, a yaw or yaw rate out of range likewise
(vehicle.field_ranges: the one table); velocities and body rates beyond the airframe's limits
are clamped to them (MPC_XY_VEL_MAX, MPC_Z_VEL_MAX_UP/DN; PX4's MC_*RATE_MAX).
SET_ACTUATOR_CONTROL_TARGET (group 0) is the daemon's path: obeyed in OFFBOARD (or by an armed
idle vehicle, which enters OFFBOARD). Whatever is ignored is counted and announced by
STATUSTEXT at most once a second per kind and reason.
"""

from __future__ import annotations

import math

from quadsto_sitl.actuation import all_finite

from . import field_ranges as fr
from .core import SetpointStatus
from .handlers import DENIED, Handler, Result, Vehicle
from .link import Link
from .modes import FORCE_DISARM, Attitude, GoTo, Mode, Velocity
from .telemetry import command_ack, mavlink, ned_from_lat_lon

GLOBAL_FRAMES = {mavlink.MAV_FRAME_GLOBAL: False, mavlink.MAV_FRAME_GLOBAL_INT: False,
                 mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT: True,
                 mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT: True}  # frame -> relative altitude
POS_IGNORE, VEL_IGNORE, ACC_IGNORE = 0b111, 0b111000, 0b111000000
YAW_IGNORE, YAW_RATE_IGNORE = 1 << 10, 1 << 11
ATT_RATES_IGNORE, ATT_THRUST_IGNORE, ATT_IGNORE = 0b111, 1 << 6, 1 << 7


def _decided(v: Vehicle, msg, decision) -> Result:
    texts = v.onboard.apply(decision)
    return Result([command_ack(msg.command, decision.result, msg)]).say(texts)


def _ned(v: Vehicle, lat: float, lon: float, alt: float, relative: bool) -> tuple:
    home = v.cfg.home
    n, e = ned_from_lat_lon(home, lat, lon)
    d = -alt if relative else home.alt_m - alt
    return (n if math.isfinite(lat) else math.nan, e if math.isfinite(lon) else math.nan,
            d if math.isfinite(alt) else math.nan)


# ---------------------------------------------------------------------- commands
# Every field was checked against vehicle.field_ranges.COMMANDS before a handler runs.
def _arm_disarm(v: Vehicle, link: Link, msg, p: tuple) -> Result:
    s = v.onboard.sample()
    if fr.rounded(p[0]) == 1:
        return _decided(v, msg, v.onboard.modes.arm(s))
    return _decided(v, msg, v.onboard.modes.disarm(s, p[1] == FORCE_DISARM))  # NaN: not forced


def _takeoff(v: Vehicle, link: Link, msg, p: tuple) -> Result:
    alt_rel = fr.takeoff_position(fr.command_position(msg), v.cfg.home).alt_m
    return _decided(v, msg, v.onboard.modes.takeoff(v.onboard.sample(), alt_rel))


def _land(v: Vehicle, link: Link, msg, p: tuple) -> Result:
    return _decided(v, msg, v.onboard.modes.land(v.onboard.sample()))


def _rtl(v: Vehicle, link: Link, msg, p: tuple) -> Result:
    return _decided(v, msg, v.onboard.modes.rtl(v.onboard.sample()))


def _set_mode(v: Vehicle, link: Link, msg, p: tuple) -> Result:
    if not fr.rounded(p[0]) & 1:
        return Result([command_ack(msg.command, DENIED, msg)])  # custom mode flag required
    mode = Mode.from_px4(fr.rounded(p[1]), fr.rounded(p[2]))
    return _decided(v, msg, v.onboard.modes.set_mode(mode, v.onboard.sample()))


def _speed(v: Vehicle, msg, value: float) -> tuple[float, list]:
    """A commanded speed as flown (field_ranges.speed_mps: NaN = the default), and the
    STATUSTEXT saying it was clamped to MPC_XY_VEL_MAX (counted)."""
    vel_max = v.params["MPC_XY_VEL_MAX"]
    speed, clamped = fr.speed_mps(value, vel_max)
    if not clamped:
        return speed, []
    why = f"{fr.COMMANDS[msg.command].name}: speed {value:g} m/s clamped to MPC_XY_VEL_MAX " \
          f"{vel_max:g}"
    v.counters.note("command_clamped", why)
    return speed, v.announce(f"clamped:{msg.command}", why)


def _reposition(v: Vehicle, link: Link, msg, p: tuple) -> Result:
    if msg.get_type() == "COMMAND_INT" and msg.frame not in GLOBAL_FRAMES:
        return Result([command_ack(msg.command, DENIED, msg)])
    target = _ned(v, *fr.command_position(msg))
    speed, texts = _speed(v, msg, p[0])
    yaw = float(p[3])  # (NaN: keep the heading)
    d = v.onboard.modes.reposition(v.onboard.sample(), target, yaw, speed)
    return _decided(v, msg, d).say(texts)


def _change_speed(v: Vehicle, link: Link, msg, p: tuple) -> Result:
    speed, texts = (-1.0, []) if p[1] == -1.0 else _speed(v, msg, p[1])
    speed = -2.0 if math.isnan(speed) else speed  # (change_speed's "back to the default")
    return _decided(v, msg, v.onboard.modes.change_speed(fr.rounded(p[0]), speed)).say(texts)


def _mission_start(v: Vehicle, link: Link, msg, p: tuple) -> Result:
    first = fr.rounded(p[0]) if math.isfinite(p[0]) and p[0] >= 0 else None
    return _decided(v, msg, v.onboard.modes.start_mission(v.onboard.sample(), first))


def _set_home(v: Vehicle, link: Link, msg, p: tuple) -> Result:
    s = v.onboard.sample()
    if fr.rounded(p[0]) == 1:
        return _decided(v, msg, v.onboard.modes.set_home(s, None))
    return _decided(v, msg, v.onboard.modes.set_home(s, _ned(v, *fr.command_position(msg))))


COMMANDS = {
    mavlink.MAV_CMD_COMPONENT_ARM_DISARM: _arm_disarm,
    mavlink.MAV_CMD_NAV_TAKEOFF: _takeoff,
    mavlink.MAV_CMD_NAV_LAND: _land,
    mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH: _rtl,
    mavlink.MAV_CMD_DO_SET_MODE: _set_mode,
    mavlink.MAV_CMD_DO_REPOSITION: _reposition,
    mavlink.MAV_CMD_DO_CHANGE_SPEED: _change_speed,
    mavlink.MAV_CMD_MISSION_START: _mission_start,
    mavlink.MAV_CMD_DO_SET_HOME: _set_home,
}


# ---------------------------------------------------------------------- setpoints
def _ignored(v: Vehicle, kind: str, why: str, reason: str = "mode") -> Result:
    """Counted, and announced at most once a second per (kind, reason)."""
    v.counters.note(f"setpoint_ignored.{kind}", why)
    return Result().say(v.announce(f"{kind}:{reason}", f"Setpoint ignored: {kind} {why}"))


def _actuator(v: Vehicle, link: Link, msg) -> Result:
    c = v.counters
    if msg.group_mlx != 0:
        c.note("setpoint_wrong_group", f"group_mlx {msg.group_mlx} (only group 0)")
        return Result().say(v.announce("SET_ACTUATOR_CONTROL_TARGET:group", "Setpoint ignored: "
                                       f"SET_ACTUATOR_CONTROL_TARGET group {msg.group_mlx}"))
    core = v.core
    lockstep = v.cfg.clock == "lockstep"
    if lockstep and msg.time_usec != core.time_us:
        c.note("setpoint_stale", f"time_usec {msg.time_usec} while waiting for {core.time_us}")
        return Result()
    if not all_finite(msg.controls):  # rejected whole, before it decides anything:
        c.note("setpoint_nonfinite", f"rejected whole: {list(msg.controls)}")
        return Result(advance=lockstep)  # no mode switch (a lockstep tick), no stream noted
    obey, texts = v.onboard.actuator_setpoint()
    out = Result(advance=lockstep)
    if texts:
        out.say(texts)
    if not obey:  # the stamped reply still releases the lockstep step
        mode = v.onboard.modes.mode.label
        ign = _ignored(v, "SET_ACTUATOR_CONTROL_TARGET", f"in {mode}")
        return out.say(ign.statustexts)
    status, n_clamped = core.submit_setpoint(msg.controls, msg.time_usec)  # finite: above
    if n_clamped:
        c.note("setpoint_clamped", f"{n_clamped} value(s) clamped", n=1)
    if status is SetpointStatus.IGNORED_DISARMED or status is SetpointStatus.IGNORED_FAILSAFE:
        c.count(f"setpoint_{status.value}")
    else:
        c.count("setpoint_accepted")
    return out


def _target(v: Vehicle, kind: str, msg, position) -> Result:
    """A position/velocity setpoint by type_mask -> a goal for the mode machine; its fields
    checked against vehicle.field_ranges (the envelope, yaw, yaw rate; velocities clamped)."""
    m = int(msg.type_mask)
    if m & POS_IGNORE == 0:
        yaw = math.nan if m & YAW_IGNORE else float(msg.yaw)
        values, goal = position, GoTo(tuple(position), yaw)
        finite = all(math.isfinite(x) for x in position) and not math.isinf(yaw)
        why = fr.check_local(*position, kind) or fr.setpoint_problem(kind, kind, yaw=yaw)
    elif m & VEL_IGNORE == 0:
        rate = 0.0 if m & YAW_RATE_IGNORE else float(msg.yaw_rate)
        values = (float(msg.vx), float(msg.vy), float(msg.vz), rate)
        finite = all(math.isfinite(x) for x in values)
        why = fr.setpoint_problem(kind, kind, yaw_rate=rate)
        p = v.params
        vel, clamped = fr.clamp_velocity(values[0:3], p["MPC_XY_VEL_MAX"],
                                         p["MPC_Z_VEL_MAX_UP"], p["MPC_Z_VEL_MAX_DN"]) \
            if finite else (values[0:3], False)
        if clamped:
            v.counters.note("setpoint_clamped", f"{kind}: velocity {values[0:3]} -> {vel}")
        goal = Velocity(vel, rate)
    else:
        return _ignored(v, kind, f"type_mask {m:#x}: neither a whole position nor a velocity",
                        "type_mask")
    if not finite:
        v.counters.note("setpoint_nonfinite", f"{kind}: rejected whole: {values}")
        return Result()
    if why is not None:
        return _out_of_range(v, kind, why)
    return _offboard_goal(v, kind, goal)


def _out_of_range(v: Vehicle, kind: str, why: str) -> Result:
    """A setpoint with a field outside vehicle.field_ranges: ignored whole, counted, said."""
    v.counters.note("setpoint_out_of_range", why)
    return Result().say(v.announce(f"{kind}:range", f"Setpoint ignored: {why}"))


def _offboard_goal(v: Vehicle, kind: str, goal) -> Result:
    """A valid setpoint: recorded (the stream OFFBOARD needs), flown only in OFFBOARD."""
    v.counters.count(f"setpoint_{kind}")
    d = v.onboard.modes.offboard_setpoint(v.onboard.sample(), kind, goal)
    out = Result().say(v.onboard.apply(d))
    if v.onboard.modes.mode is not Mode.OFFBOARD:
        out.say(_ignored(v, kind, f"in {v.onboard.modes.mode.label} (not OFFBOARD)").statustexts)
    return out


def _local(v: Vehicle, link: Link, msg) -> Result:
    if msg.coordinate_frame != mavlink.MAV_FRAME_LOCAL_NED:
        return _ignored(v, "SET_POSITION_TARGET_LOCAL_NED", f"frame {msg.coordinate_frame}",
                        "frame")
    return _target(v, "SET_POSITION_TARGET_LOCAL_NED", msg,
                   (float(msg.x), float(msg.y), float(msg.z)))


def _global(v: Vehicle, link: Link, msg) -> Result:
    kind = "SET_POSITION_TARGET_GLOBAL_INT"
    if msg.coordinate_frame not in (mavlink.MAV_FRAME_GLOBAL_INT,
                                    mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT):
        return _ignored(v, kind, f"frame {msg.coordinate_frame}", "frame")
    rel = GLOBAL_FRAMES[msg.coordinate_frame]
    return _target(v, kind, msg, _ned(v, msg.lat_int * 1e-7, msg.lon_int * 1e-7,
                                      float(msg.alt), rel))


def _euler_from_quaternion(w: float, x: float, y: float, z: float) -> tuple:
    roll = math.atan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    pitch = math.asin(max(-1.0, min(1.0, 2 * (w * y - z * x))))
    yaw = math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    return roll, pitch, yaw


def _attitude(v: Vehicle, link: Link, msg) -> Result:
    """Quaternion (NED) or body rates (FRD) + thrust 0..1, by type_mask (PX4's bits)."""
    kind = "SET_ATTITUDE_TARGET"
    m = int(msg.type_mask)
    if m & ATT_THRUST_IGNORE:
        return _ignored(v, kind, f"type_mask {m:#x}: no thrust", "type_mask")
    thrust = float(msg.thrust)
    if not m & ATT_IGNORE:
        q = [float(c) for c in msg.q]
        norm = math.sqrt(sum(c * c for c in q)) if all(math.isfinite(c) for c in q) else math.nan
        if not (math.isfinite(thrust) and 0.9 <= norm <= 1.1):
            v.counters.note("setpoint_nonfinite", f"{kind}: q {q} thrust {thrust}")
            return Result()
        goal = Attitude(thrust, attitude_ned=_euler_from_quaternion(*(c / norm for c in q)))
    elif m & ATT_RATES_IGNORE == 0:
        rates = (float(msg.body_roll_rate), float(msg.body_pitch_rate), float(msg.body_yaw_rate))
        if not all(math.isfinite(x) for x in (*rates, thrust)):
            v.counters.note("setpoint_nonfinite", f"{kind}: rates {rates} thrust {thrust}")
            return Result()
        limited, clamped = fr.clamp_body_rates(rates)
        if clamped:
            v.counters.note("setpoint_clamped", f"{kind}: body rates {rates} -> {limited}")
        goal = Attitude(thrust, body_rates_frd=limited)
    else:
        return _ignored(v, kind, f"type_mask {m:#x}: neither attitude nor all rates", "type_mask")
    if not 0.0 <= thrust <= 1.0:
        v.counters.note("setpoint_clamped", f"{kind}: thrust {thrust:g} outside [0, 1]")
        goal = Attitude(min(max(thrust, 0.0), 1.0), goal.attitude_ned, goal.body_rates_frd)
    return _offboard_goal(v, kind, goal)


TABLE: dict[str, Handler] = {
    "SET_ACTUATOR_CONTROL_TARGET": _actuator,
    "SET_POSITION_TARGET_LOCAL_NED": _local,
    "SET_POSITION_TARGET_GLOBAL_INT": _global,
    "SET_ATTITUDE_TARGET": _attitude,
}
"""Setpoint handlers (they replace handlers.TABLE's SET_ACTUATOR_CONTROL_TARGET)."""

"""The one table of ranges for every field the vehicle takes from outside (no I/O here).

Every COMMAND_LONG/COMMAND_INT the vehicle handles, every offboard setpoint, every PARAM_SET
and every mission item is checked here, where it enters, against what the field means; a
handler never restates a range. A value outside its range is answered as PX4 answers it:
the command MAV_RESULT_DENIED with a STATUSTEXT naming the field (vehicle.handlers), the
setpoint ignored whole and counted, the parameter refused, the mission item rejected with
its MAV_MISSION_INVALID_PARAMn. A few fields are clamped instead, as PX4 clamps them (a
speed above MPC_XY_VEL_MAX flies at MPC_XY_VEL_MAX; body rates above PX4's MC_*RATE_MAX).

The flight envelope, and why (positions are in the local NED frame around home, the
flat-earth origin of GLOBAL_POSITION_INT):

* ``MAX_DISTANCE_M`` = 10 km north and east of home: farther than one battery of the modelled
  airframe flies out and back (quadsto_sitl.battery: about 15 min at MPC_XY_CRUISE 5 m/s),
  and where the flat-earth projection still agrees with the sphere to a few metres. A target
  farther than that is a typo or an attack (latitude 91 would be 4,853 km away).
* ``MAX_ALTITUDE_M`` = 1 km above home (the ceiling MIS_TAKEOFF_ALT and RTL_RETURN_ALT
  already had); ``MAX_BELOW_HOME_M`` = 100 m below it: real terrain falls away from a takeoff
  point on a hill; the model's ground is flat at home, so such a target lands the vehicle.
* Speeds: at most MPC_XY_VEL_MAX horizontally (clamped, PX4's FlightTaskAuto) and a speed at
  or below FLT_EPSILON means "the default" (PX4's navigator, DO_CHANGE_SPEED).
* Periods and counts are positive and bounded: message intervals 1 ms .. 1 h, mission
  items 0 .. MAX_MISSION_ITEMS - 1, message ids 0 .. 2^24 - 1 (MAVLink 2).

``Field`` is one range and its one check (``Field.problem``). The tables: ``COMMANDS``
(command id -> the fields of params 1-4 and the kind of position params 5-7 / x, y, z carry;
``check_command`` applies it, the dispatcher calls it for every command), ``SETPOINT_FIELDS``
with ``check_local`` / ``check_position`` and the clamps (vehicle.commands), ``param_field``
(PARAM_SET: the parameter's ParamSpec bounds; vehicle.params_table) and ``mission_fields``
(vehicle.mission_items).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

from .telemetry import Home, mavlink, ned_from_lat_lon

MAX_DISTANCE_M = 10_000.0
MAX_ALTITUDE_M = 1_000.0
MAX_BELOW_HOME_M = 100.0
FLT_EPSILON = 1.1920929e-07         # PX4 compares speeds with it
MAX_SPEED_PARAM_MPS = 20.0          # MPC_XY_VEL_MAX's own ceiling (PX4: 20 m/s)
MIN_INTERVAL_US, MAX_INTERVAL_US = 1_000.0, 3.6e9   # 1 kHz .. once an hour
MAX_MESSAGE_ID = 2 ** 24 - 1
MAX_MISSION_ITEMS = 500
MAX_HOLD_S = 3_600.0
MAX_ROLL_PITCH_RATE_RADPS = math.radians(220.0)     # PX4 MC_ROLLRATE_MAX / MC_PITCHRATE_MAX
MAX_YAW_RATE_RADPS = math.radians(200.0)            # PX4 MC_YAWRATE_MAX
MAX_YAW_RAD = 2 * math.pi                           # both conventions: -pi..pi and 0..2 pi


@dataclass(frozen=True)
class Field:
    """One field: its name as said in a STATUSTEXT, its inclusive range, and what else it may
    be: ``specials`` (e.g. -1 "no change"), NaN when ``nan_ok`` ("not given"), rounded to a
    whole number first when ``integer`` (as PX4's lroundf). ``ignored``: the vehicle never
    reads it, so any value is harmless."""

    name: str
    lo: float = -math.inf
    hi: float = math.inf
    unit: str = ""
    specials: tuple = ()
    nan_ok: bool = False
    integer: bool = False
    ignored: bool = False

    def problem(self, value: float) -> str | None:
        """None when `value` is in range, else "name value outside [lo, hi] unit"."""
        if self.ignored:
            return None
        v = float(value)
        if math.isnan(v):
            return None if self.nan_ok else f"{self.name} NaN (a number is needed)"
        if v in self.specials:
            return None
        if not math.isfinite(v):
            return f"{self.name} {value:g} (a finite number is needed)"
        if self.integer:
            v = float(math.floor(v + 0.5))
        if self.lo <= v <= self.hi:
            return None
        extra = f" or {', '.join(f'{s:g}' for s in self.specials)}" if self.specials else ""
        return f"{self.name} {value:g} outside [{self.lo:g}, {self.hi:g}]{self.unit}{extra}"


IGNORED = Field("unused", ignored=True)


def rounded(value: float) -> int:
    """An integer field's value (PX4's lroundf); call only on a value Field.problem passed."""
    return int(math.floor(float(value) + 0.5))


# ---------------------------------------------------------------------- positions
class Position(NamedTuple):
    """A global position as a command or setpoint carries it (degrees, m)."""

    lat_deg: float
    lon_deg: float
    alt_m: float
    relative: bool  # alt above home (else AMSL)


def check_position(home: Home, pos: Position, what: str, nan_keeps: bool = False,
                   alt_only: bool = False) -> tuple[str, str] | None:
    """(slot, reason) of the first field of `pos` outside the envelope, or None. `slot`:
    "lat" | "lon" | "alt" (for a mission item's INVALID_PARAM5_X / 6_Y / 7). NaN keeps that
    axis when `nan_keeps` (DO_REPOSITION); `alt_only`: latitude and longitude are unused."""
    lat, lon, alt = pos.lat_deg, pos.lon_deg, pos.alt_m
    if not alt_only:
        for slot, v, lim in (("lat", lat, 90.0), ("lon", lon, 180.0)):
            if math.isnan(v) and nan_keeps:
                continue
            if not -lim <= v <= lim:
                return slot, f"{what}: {'latitude' if slot == 'lat' else 'longitude'} {v:g} " \
                             f"outside [{-lim:g}, {lim:g}] deg"
        n, e = ned_from_lat_lon(home, home.lat_deg if math.isnan(lat) else lat,
                                home.lon_deg if math.isnan(lon) else lon)
        for slot, d, word in (("lat", n, "north"), ("lon", e, "east")):
            if abs(d) > MAX_DISTANCE_M:
                return slot, f"{what}: {abs(d) / 1000:.1f} km {word if d > 0 else _opp(word)} " \
                             f"of home (max {MAX_DISTANCE_M / 1000:g} km)"
    if math.isnan(alt) and nan_keeps:
        return None
    if not math.isfinite(alt):
        return "alt", f"{what}: altitude {alt:g} (a finite number is needed)"
    above = alt if pos.relative else alt - home.alt_m
    if not -MAX_BELOW_HOME_M <= above <= MAX_ALTITUDE_M:
        return "alt", f"{what}: altitude {above:g} m above home outside " \
                      f"[{-MAX_BELOW_HOME_M:g}, {MAX_ALTITUDE_M:g}]"
    return None


def _opp(word: str) -> str:
    return {"north": "south", "east": "west"}[word]


def check_local(x: float, y: float, z: float, what: str) -> str | None:
    """A local NED position (m from home): the same envelope as check_position."""
    for v, word in ((x, "x (north)"), (y, "y (east)")):
        if not -MAX_DISTANCE_M <= v <= MAX_DISTANCE_M:
            return f"{what}: {word} {v:g} m outside [{-MAX_DISTANCE_M:g}, {MAX_DISTANCE_M:g}]"
    if not -MAX_ALTITUDE_M <= z <= MAX_BELOW_HOME_M:
        return f"{what}: z (down) {z:g} m outside [{-MAX_ALTITUDE_M:g}, {MAX_BELOW_HOME_M:g}]"
    return None


# ---------------------------------------------------------------------- commands
@dataclass(frozen=True)
class CommandSpec:
    """Params 1-4 and what params 5-7 (COMMAND_INT x, y: degE7) carry: "none", "goto" (a
    position, NaN keeps an axis), "home" (a position, needed unless param1 = 1), "takeoff"
    (an altitude only, NaN = MIS_TAKEOFF_ALT)."""

    name: str
    params: tuple = (IGNORED, IGNORED, IGNORED, IGNORED)
    position: str = "none"


_MSGID = Field("message id", 0, MAX_MESSAGE_ID, integer=True)
# DO_CHANGE_SPEED's speed: -1 no change, -2 .. FLT_EPSILON the default, above it the speed,
# clamped to MPC_XY_VEL_MAX (speed_mps); below -2 or not finite: DENIED.
_SPEED = Field("speed", -2.0, math.inf, " m/s")
_C = mavlink
COMMANDS: dict[int, CommandSpec] = {
    _C.MAV_CMD_COMPONENT_ARM_DISARM: CommandSpec("ARM_DISARM", (
        Field("arm", 0, 1, integer=True), Field("force", nan_ok=True), IGNORED, IGNORED)),
    _C.MAV_CMD_NAV_TAKEOFF: CommandSpec("NAV_TAKEOFF", position="takeoff"),
    _C.MAV_CMD_NAV_LAND: CommandSpec("NAV_LAND"),
    _C.MAV_CMD_NAV_RETURN_TO_LAUNCH: CommandSpec("NAV_RETURN_TO_LAUNCH"),
    _C.MAV_CMD_DO_SET_MODE: CommandSpec("DO_SET_MODE", (
        Field("base mode", 0, 255, integer=True), Field("main mode", 0, 255, integer=True),
        Field("sub mode", 0, 255, integer=True), IGNORED)),
    _C.MAV_CMD_DO_REPOSITION: CommandSpec("DO_REPOSITION", (
        Field("ground speed", -math.inf, math.inf, " m/s", nan_ok=True), IGNORED, IGNORED,
        Field("yaw", -MAX_YAW_RAD, MAX_YAW_RAD, " rad", nan_ok=True)), position="goto"),
    _C.MAV_CMD_DO_CHANGE_SPEED: CommandSpec("DO_CHANGE_SPEED", (
        Field("speed type", 0, 3, integer=True), _SPEED, IGNORED, IGNORED)),
    _C.MAV_CMD_MISSION_START: CommandSpec("MISSION_START", (
        Field("first item", 0, MAX_MISSION_ITEMS - 1, integer=True, nan_ok=True,
              specials=(-1.0,)), IGNORED, IGNORED, IGNORED)),
    _C.MAV_CMD_DO_SET_HOME: CommandSpec("DO_SET_HOME", (
        Field("use current", 0, 1, integer=True), IGNORED, IGNORED, IGNORED),
        position="home"),
    _C.MAV_CMD_DO_SET_MISSION_CURRENT: CommandSpec("DO_SET_MISSION_CURRENT", (
        Field("item", -1, MAX_MISSION_ITEMS - 1, integer=True),
        Field("reset", 0, 1, integer=True), IGNORED, IGNORED)),
    _C.MAV_CMD_SET_MESSAGE_INTERVAL: CommandSpec("SET_MESSAGE_INTERVAL", (
        _MSGID, Field("interval", MIN_INTERVAL_US, MAX_INTERVAL_US, " us",
                      specials=(-1.0, 0.0)), IGNORED, IGNORED)),
    _C.MAV_CMD_GET_MESSAGE_INTERVAL: CommandSpec("GET_MESSAGE_INTERVAL",
                                                 (_MSGID, IGNORED, IGNORED, IGNORED)),
    _C.MAV_CMD_REQUEST_MESSAGE: CommandSpec("REQUEST_MESSAGE", (_MSGID, IGNORED, IGNORED,
                                                                IGNORED)),
    _C.MAV_CMD_GET_HOME_POSITION: CommandSpec("GET_HOME_POSITION"),
    _C.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES: CommandSpec("REQUEST_AUTOPILOT_CAPABILITIES"),
}
"""Command id -> its fields. Every command a handler table claims has an entry here (the
runner refuses to start otherwise: vehicle.runner merges the tables and checks)."""

RELATIVE_FRAMES = (_C.MAV_FRAME_GLOBAL_RELATIVE_ALT, _C.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT)


def command_position(msg) -> Position:
    """Params 5-7 of a COMMAND_LONG (AMSL) or x, y (degE7), z of a COMMAND_INT (by frame)."""
    if msg.get_type() == "COMMAND_INT":
        return Position(msg.x * 1e-7, msg.y * 1e-7, float(msg.z), msg.frame in RELATIVE_FRAMES)
    return Position(float(msg.param5), float(msg.param6), float(msg.param7), False)


def check_command(msg, home: Home) -> tuple[str, str] | None:
    """None when every field of the command is in range, else (slot, STATUSTEXT naming the
    first one that is not); slot: "param1".."param4", "lat", "lon" or "alt". A command with
    no entry is not checked here (the dispatcher answers it UNSUPPORTED)."""
    spec = COMMANDS.get(msg.command)
    if spec is None:
        return None
    p = (msg.param1, msg.param2, msg.param3, msg.param4)
    for i, (field, value) in enumerate(zip(spec.params, p)):
        why = field.problem(value)
        if why is not None:
            return f"param{i + 1}", f"{spec.name}: param{i + 1} {why}"
    kind = spec.position
    if kind == "none" or (kind == "home" and rounded(p[0]) == 1):
        return None
    pos = command_position(msg)
    if kind == "takeoff":
        if math.isnan(pos.alt_m):
            return None
        pos = takeoff_position(pos, home)
    return check_position(home, pos, spec.name, nan_keeps=kind == "goto",
                          alt_only=kind == "takeoff")


def takeoff_position(pos: Position, home: Home) -> Position:
    """NAV_TAKEOFF's altitude as relative to home: param7 is AMSL, but a value below home's
    altitude is taken as relative (as MAVProxy sends it)."""
    alt = pos.alt_m
    if pos.relative or (math.isfinite(alt) and alt <= home.alt_m):
        return pos._replace(relative=True)
    return pos._replace(alt_m=alt - home.alt_m, relative=True)


def speed_mps(value: float, vel_max_mps: float) -> tuple[float, bool]:
    """A commanded horizontal speed (DO_CHANGE_SPEED, DO_REPOSITION, a mission item) as PX4
    flies it: (speed, clamped). At or below FLT_EPSILON (and -2): NaN, the default
    (MPC_XY_CRUISE); above MPC_XY_VEL_MAX: MPC_XY_VEL_MAX. -1 ("no change") is the caller's."""
    if not value > FLT_EPSILON:
        return math.nan, False
    if value > vel_max_mps:
        return vel_max_mps, True
    return float(value), False


# ---------------------------------------------------------------------- setpoints
SETPOINT_FIELDS: dict[str, Field] = {
    "yaw": Field("yaw", -MAX_YAW_RAD, MAX_YAW_RAD, " rad", nan_ok=True),
    "yaw_rate": Field("yaw_rate", -MAX_YAW_RATE_RADPS, MAX_YAW_RATE_RADPS, " rad/s"),
    "velocity": Field("velocity"),        # finite; clamped by clamp_velocity
    "thrust": Field("thrust"),            # finite; clamped to [0, 1] (SET_ATTITUDE_TARGET)
    "body_rate": Field("body rate"),      # finite; clamped by clamp_body_rates
    "q": Field("q"),                      # finite, norm 0.9 .. 1.1 (normalised)
    "acceleration": IGNORED,              # acceleration/force setpoints are not flown
}
"""SET_POSITION_TARGET_* and SET_ATTITUDE_TARGET fields; positions: check_local /
check_position. SET_ACTUATOR_CONTROL_TARGET's controls are decoded by quadsto_sitl.actuation
(the compiled lockstep lane): non-finite rejects the setpoint whole, controls[0..2] are
clamped to [-1, 1] and controls[3] (thrust) to [0, 1], controls[4..7] are unused."""


def setpoint_problem(kind: str, what: str, **values: float) -> str | None:
    """The first of `values` (SETPOINT_FIELDS names) out of range, as a reason, or None."""
    for name, v in values.items():
        why = SETPOINT_FIELDS[name].problem(v)
        if why is not None:
            return f"{what}: {why}"
    return None


def clamp_velocity(v: tuple, xy_max_mps: float, up_max_mps: float, down_max_mps: float
                   ) -> tuple[tuple, bool]:
    """A finite NED velocity within the airframe's limits (PX4: MPC_XY_VEL_MAX on the
    horizontal norm, MPC_Z_VEL_MAX_UP/DN): (velocity, clamped)."""
    vx, vy, vz = (float(c) for c in v)
    h = math.hypot(vx, vy)
    clamped = False
    if h > xy_max_mps:
        vx, vy, clamped = vx * (xy_max_mps / h), vy * (xy_max_mps / h), True
    if not -up_max_mps <= vz <= down_max_mps:
        vz, clamped = min(max(vz, -up_max_mps), down_max_mps), True
    return (vx, vy, vz), clamped


def clamp_body_rates(rates: tuple) -> tuple[tuple, bool]:
    """Finite FRD body rates within PX4's MC_ROLLRATE_MAX, MC_PITCHRATE_MAX, MC_YAWRATE_MAX."""
    lims = (MAX_ROLL_PITCH_RATE_RADPS, MAX_ROLL_PITCH_RATE_RADPS, MAX_YAW_RATE_RADPS)
    out = tuple(min(max(float(r), -m), m) for r, m in zip(rates, lims))
    return out, out != tuple(float(r) for r in rates)


# ---------------------------------------------------------------------- parameters
def param_field(name: str, minimum: float, maximum: float) -> Field:
    """PARAM_SET's value for one parameter: finite, within its ParamSpec bounds."""
    return Field(name, minimum, maximum)


# ---------------------------------------------------------------------- mission items
def mission_fields(max_distance_m: float = MAX_DISTANCE_M, max_hold_s: float = MAX_HOLD_S,
                   max_speed_mps: float = MAX_SPEED_PARAM_MPS) -> dict[str, Field]:
    """The fields of a mission item (vehicle.mission_items, with its MissionLimits' bounds;
    positions: latitude/longitude +-90/+-180, within max_distance_m of home, 0 ..
    max_altitude_m above home)."""
    return {
        "speed_type": Field("speed type", 0, 3, integer=True),
        "speed": Field("speed", FLT_EPSILON, max_speed_mps, " m/s", specials=(-1.0, -2.0)),
        "hold": Field("hold time", 0.0, max_hold_s, " s"),
        "radius": Field("acceptance radius", 0.0, max_distance_m, " m", nan_ok=True),
        "yaw": Field("yaw", -360.0, 360.0, " deg", nan_ok=True),
    }

"""Mission items: what the vehicle accepts at upload, validated whole, and where it flies them.

``parse_item(raw, home, limits)`` turns the fields of one MISSION_ITEM_INT (or legacy
MISSION_ITEM, converted by ``raw_from_message``) into a frozen ``MissionItem`` or returns the
MAV_MISSION_* result that rejects it, with a one-line reason. Nothing here does I/O.

Supported commands (PX4's multicopter meaning):

| command | params used |
|---|---|
| NAV_WAYPOINT (16) | p1 hold s (>= 0), p2 acceptance radius m (> 0, else NAV_ACC_RAD), p4 yaw deg (NaN: keep) |
| NAV_LOITER_TIME (19) | p1 loiter s (>= 0); lat/lon/alt |
| NAV_RETURN_TO_LAUNCH (20) | none |
| NAV_LAND (21) | p4 yaw deg; lat/lon (both 0: where the vehicle is); altitude ignored |
| NAV_TAKEOFF (22) | p4 yaw deg; lat/lon (both 0: where the vehicle is); alt |
| DO_CHANGE_SPEED (178) | p1 speed type 0-3, p2 speed m/s (-1 no change, -2 default, else (0, max]) |

The bounds are vehicle.field_ranges' flight envelope (``MissionLimits``' defaults), so an
item, a command and a setpoint are held to the same distance, altitude, hold and speed.

Position items take MAV_FRAME_GLOBAL (0), GLOBAL_RELATIVE_ALT (3), GLOBAL_INT (5) or
GLOBAL_RELATIVE_ALT_INT (6); other frames get MAV_MISSION_UNSUPPORTED_FRAME. Latitude/longitude
travel as degrees * 1e7 integers. Positions become local NED with the vehicle's flat-earth
projection around home (``vehicle.telemetry.ned_from_lat_lon``, the inverse of what
GLOBAL_POSITION_INT sends), evaluated when flown (``MissionItem.ned(home)``), so a moved home
moves the mission as PX4's global items do.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

from . import field_ranges as fr
from .telemetry import Home, mavlink, ned_from_lat_lon

NAV_WAYPOINT = mavlink.MAV_CMD_NAV_WAYPOINT
NAV_LOITER_TIME = mavlink.MAV_CMD_NAV_LOITER_TIME
NAV_RETURN_TO_LAUNCH = mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH
NAV_LAND = mavlink.MAV_CMD_NAV_LAND
NAV_TAKEOFF = mavlink.MAV_CMD_NAV_TAKEOFF
DO_CHANGE_SPEED = mavlink.MAV_CMD_DO_CHANGE_SPEED
SUPPORTED = (NAV_WAYPOINT, NAV_LOITER_TIME, NAV_RETURN_TO_LAUNCH, NAV_LAND, NAV_TAKEOFF,
             DO_CHANGE_SPEED)
POSITIONAL = (NAV_WAYPOINT, NAV_LOITER_TIME, NAV_LAND, NAV_TAKEOFF)
RELATIVE_FRAMES = (mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT)
ABSOLUTE_FRAMES = (mavlink.MAV_FRAME_GLOBAL, mavlink.MAV_FRAME_GLOBAL_INT)

ACCEPTED = mavlink.MAV_MISSION_ACCEPTED
UNSUPPORTED = mavlink.MAV_MISSION_UNSUPPORTED
UNSUPPORTED_FRAME = mavlink.MAV_MISSION_UNSUPPORTED_FRAME
INVALID_PARAM1 = mavlink.MAV_MISSION_INVALID_PARAM1
INVALID_PARAM2 = mavlink.MAV_MISSION_INVALID_PARAM2
INVALID_PARAM4 = mavlink.MAV_MISSION_INVALID_PARAM4
INVALID_X = mavlink.MAV_MISSION_INVALID_PARAM5_X
INVALID_Y = mavlink.MAV_MISSION_INVALID_PARAM6_Y
INVALID_Z = mavlink.MAV_MISSION_INVALID_PARAM7


@dataclass(frozen=True)
class MissionLimits:
    """What an upload may ask for; beyond it an item is rejected (never clamped)."""

    max_items: int = fr.MAX_MISSION_ITEMS
    max_distance_m: float = fr.MAX_DISTANCE_M   # |north| and |east| from home
    max_altitude_m: float = fr.MAX_ALTITUDE_M   # above home
    max_hold_s: float = fr.MAX_HOLD_S
    max_speed_mps: float = fr.MAX_SPEED_PARAM_MPS  # (flown at most MPC_XY_VEL_MAX)

    def __post_init__(self) -> None:
        if not isinstance(self.max_items, int) or self.max_items < 1:
            raise ValueError("max_items must be an int >= 1")
        for name in ("max_distance_m", "max_altitude_m", "max_hold_s", "max_speed_mps"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"{name} must be finite and > 0")


class RawItem(NamedTuple):
    """One item as MISSION_ITEM_INT carries it (x, y: degrees * 1e7), kept for download."""

    frame: int
    command: int
    autocontinue: int
    param1: float
    param2: float
    param3: float
    param4: float
    x: int
    y: int
    z: float


@dataclass(frozen=True)
class MissionItem:
    """A validated item. Angles in radians (NED yaw, clockwise from north), NaN = not given.

    ``lat_deg``/``lon_deg`` NaN: "where the vehicle is" (takeoff, land) or no position (RTL,
    DO_CHANGE_SPEED). ``alt_m`` is above home if ``alt_relative`` else AMSL.
    ``acceptance_radius_m`` NaN: use NAV_ACC_RAD. ``speed_mps``: DO_CHANGE_SPEED's target,
    NaN = no change, -2.0 = back to the default (MPC_XY_CRUISE); ``speed_type`` 0 air,
    1 ground, 2 climb, 3 descent.
    """

    seq: int
    command: int
    lat_deg: float = math.nan
    lon_deg: float = math.nan
    alt_m: float = math.nan
    alt_relative: bool = True
    hold_s: float = 0.0
    acceptance_radius_m: float = math.nan
    yaw_rad: float = math.nan
    speed_mps: float = math.nan
    speed_type: int = 1
    autocontinue: bool = True

    @property
    def is_nav(self) -> bool:
        return self.command != DO_CHANGE_SPEED

    @property
    def has_position(self) -> bool:
        return math.isfinite(self.lat_deg) and math.isfinite(self.lon_deg)

    def ned(self, home: Home, home_down_m: float = 0.0) -> tuple[float, float, float]:
        """Target (north, east, down) in m in the local frame whose origin is ``home`` (the
        flat-earth origin); NaN where the item gives none (a takeoff or land 'here' has NaN
        north/east; a land's down is 0, the ground). Relative altitudes are above the home
        point, which DO_SET_HOME may have put at ``home_down_m`` in that frame."""
        n = e = math.nan
        if self.has_position:
            n, e = ned_from_lat_lon(home, self.lat_deg, self.lon_deg)
        if self.command == NAV_LAND:
            return n, e, 0.0
        if not math.isfinite(self.alt_m):
            return n, e, math.nan
        if self.alt_relative:
            return n, e, home_down_m - self.alt_m
        return n, e, home.alt_m - self.alt_m


def raw_from_message(msg) -> RawItem:
    """RawItem from a MISSION_ITEM_INT, or from a legacy MISSION_ITEM (x, y in degrees)."""
    x, y = msg.x, msg.y
    if msg.get_type() == "MISSION_ITEM":
        if msg.command in POSITIONAL:
            x = _deg_e7(x)
            y = _deg_e7(y)
        else:
            x, y = _int_or_zero(x), _int_or_zero(y)
    return RawItem(int(msg.frame), int(msg.command), int(msg.autocontinue), float(msg.param1),
                   float(msg.param2), float(msg.param3), float(msg.param4), int(x), int(y),
                   float(msg.z))


def _deg_e7(v: float) -> int:
    if not math.isfinite(v) or abs(v) > 214.0:  # beyond int32 / 1e7: certainly invalid
        return 2**31 - 1
    return int(round(v * 1e7))


def _int_or_zero(v: float) -> int:
    return int(v) if math.isfinite(v) and abs(v) < 2**31 else 0


Rejection = tuple[int, str]  # (MAV_MISSION_* result, reason)


def parse_item(seq: int, raw: RawItem, home: Home, limits: MissionLimits
               ) -> MissionItem | Rejection:
    """The validated item, or (result, reason) rejecting it."""
    cmd = raw.command
    if cmd not in SUPPORTED:
        return UNSUPPORTED, f"item {seq}: command {cmd} not supported"
    p1, p2, p4 = raw.param1, raw.param2, raw.param4
    f = fr.mission_fields(limits.max_distance_m, limits.max_hold_s, limits.max_speed_mps)
    if cmd == DO_CHANGE_SPEED:
        for code, field, v in ((INVALID_PARAM1, f["speed_type"], p1),
                               (INVALID_PARAM2, f["speed"], p2)):
            if (why := field.problem(v)) is not None:
                return code, f"item {seq}: {why}"
        speed = math.nan if p2 == -1.0 else p2
        return MissionItem(seq, cmd, speed_mps=speed, speed_type=fr.rounded(p1),
                           autocontinue=bool(raw.autocontinue))
    if cmd == NAV_RETURN_TO_LAUNCH:
        return MissionItem(seq, cmd, autocontinue=bool(raw.autocontinue))
    if raw.frame in RELATIVE_FRAMES:
        relative = True
    elif raw.frame in ABSOLUTE_FRAMES:
        relative = False
    else:
        return UNSUPPORTED_FRAME, f"item {seq}: frame {raw.frame} (global frames only)"
    checks = []
    if cmd in (NAV_WAYPOINT, NAV_LOITER_TIME):
        checks.append((INVALID_PARAM1, f["hold"], p1))
    if cmd == NAV_WAYPOINT:
        checks.append((INVALID_PARAM2, f["radius"], p2))
    if cmd in (NAV_WAYPOINT, NAV_LAND, NAV_TAKEOFF):
        checks.append((INVALID_PARAM4, f["yaw"], p4))
    for code, field, v in checks:
        if (why := field.problem(v)) is not None:
            return code, f"item {seq}: {why}"
    hold_s = p1 if cmd in (NAV_WAYPOINT, NAV_LOITER_TIME) else 0.0
    radius = p2 if cmd == NAV_WAYPOINT and p2 > 0.0 else math.nan  # (0, NaN: NAV_ACC_RAD)
    yaw = math.nan
    if cmd in (NAV_WAYPOINT, NAV_LAND, NAV_TAKEOFF) and not math.isnan(p4):
        yaw = math.remainder(math.radians(p4), 2 * math.pi)
    here = cmd in (NAV_LAND, NAV_TAKEOFF) and raw.x == 0 and raw.y == 0
    lat = lon = math.nan
    if not here:
        lat, lon = raw.x / 1e7, raw.y / 1e7
        if not -90.0 <= lat <= 90.0:
            return INVALID_X, f"item {seq}: latitude {lat:g}"
        if not -180.0 <= lon <= 180.0:
            return INVALID_Y, f"item {seq}: longitude {lon:g}"
        north, east = ned_from_lat_lon(home, lat, lon)
        if abs(north) > limits.max_distance_m:
            return INVALID_X, (f"item {seq}: {north:.0f} m north of home (max "
                               f"{limits.max_distance_m:g})")
        if abs(east) > limits.max_distance_m:
            return INVALID_Y, (f"item {seq}: {east:.0f} m east of home (max "
                               f"{limits.max_distance_m:g})")
    alt = raw.z
    if cmd != NAV_LAND:
        above_home = alt if relative else alt - home.alt_m
        if not (math.isfinite(alt) and 0.0 <= above_home <= limits.max_altitude_m):
            return INVALID_Z, (f"item {seq}: altitude {above_home:g} m above home "
                               f"(0-{limits.max_altitude_m:g})")
    return MissionItem(seq, cmd, lat, lon, alt if cmd != NAV_LAND else math.nan, relative,
                       hold_s, radius, yaw, autocontinue=bool(raw.autocontinue))

"""The vehicle's MAVLink parameter table: fixed order, fixed count, validated writes.

All parameters travel as MAV_PARAM_TYPE_REAL32. The index of a parameter never changes while
the vehicle runs, so PARAM_VALUE's param_count/param_index are stable (QGroundControl needs it).
"""

from __future__ import annotations

from dataclasses import dataclass

from quadsto_sitl.params import Airframe

from .field_ranges import MAX_ALTITUDE_M, MAX_SPEED_PARAM_MPS, param_field

from .streams import (ACTUATOR_CONTROL_TARGET, ATTITUDE, ATTITUDE_QUATERNION, BATTERY_STATUS,
                      EXTENDED_SYS_STATE, GLOBAL_POSITION_INT, GPS_RAW_INT, HOME_POSITION,
                      LOCAL_POSITION_NED, SYS_STATUS, VFR_HUD)


@dataclass(frozen=True)
class ParamSpec:
    """One parameter: name (<= 16 chars), default, inclusive bounds, writable, description."""

    name: str
    default: float
    minimum: float
    maximum: float
    writable: bool
    description: str


# GCS-link stream rate parameters: name -> MAVLink message id.
STREAM_PARAMS = {
    "QS_SR_ATT": ATTITUDE,
    "QS_SR_LPOS": LOCAL_POSITION_NED,
    "QS_SR_ATTQ": ATTITUDE_QUATERNION,
    "QS_SR_GPOS": GLOBAL_POSITION_INT,
    "QS_SR_SYS": SYS_STATUS,
    "QS_SR_EXT": EXTENDED_SYS_STATE,
    "QS_SR_HOME": HOME_POSITION,
    "QS_SR_ACT": ACTUATOR_CONTROL_TARGET,
    "QS_SR_GPS": GPS_RAW_INT,
    "QS_SR_VFR": VFR_HUD,
    "QS_SR_BAT": BATTERY_STATUS,
}
DEFAULT_GCS_RATES_HZ = {"QS_SR_ATT": 50.0, "QS_SR_LPOS": 30.0, "QS_SR_ATTQ": 10.0,
                        "QS_SR_GPOS": 5.0, "QS_SR_SYS": 1.0, "QS_SR_EXT": 1.0,
                        "QS_SR_HOME": 0.5, "QS_SR_ACT": 10.0, "QS_SR_GPS": 1.0,
                        "QS_SR_VFR": 4.0, "QS_SR_BAT": 0.5}

# COM_OBL_RC_ACT values (PX4's enum). Without RC, position/altitude/manual mean hold.
FS_POSITION, FS_ALTITUDE, FS_MANUAL, FS_RETURN, FS_LAND, FS_HOLD, FS_TERMINATE, FS_DISARM = \
    range(8)
FS_BY_NAME = {"hold": FS_HOLD, "land": FS_LAND, "return": FS_RETURN, "disarm": FS_DISARM}


def default_specs(airframe: Airframe, sysid: int, control_ms: int, physics_hz: int,
                  setpoint_timeout_s: float = 1.0, failsafe_action: int = FS_LAND
                  ) -> list[ParamSpec]:
    """The parameter list, in its fixed order."""
    big = 1e9
    tr, tp, ty = airframe.max_torque_nm
    specs = [
        ParamSpec("MAV_SYS_ID", float(sysid), 1, 255, False, "MAVLink system id"),
        ParamSpec("QS_CTRL_MS", float(control_ms), 1, 1000, False, "control step (ms)"),
        ParamSpec("QS_PHYS_HZ", float(physics_hz), 1, 100_000, False, "physics rate (Hz)"),
        ParamSpec("QS_THR_MAX_N", airframe.max_thrust_n, 1e-6, big, True,
                  "thrust for controls[3] = 1 (N)"),
        ParamSpec("QS_TRQ_R_MAX", tr, 1e-9, big, True, "roll torque for controls[0] = 1 (N m)"),
        ParamSpec("QS_TRQ_P_MAX", tp, 1e-9, big, True, "pitch torque for controls[1] = 1 (N m)"),
        ParamSpec("QS_TRQ_Y_MAX", ty, 1e-9, big, True, "yaw torque for controls[2] = 1 (N m)"),
        ParamSpec("COM_OF_LOSS_T", setpoint_timeout_s, 0.001, 3600, True,
                  "setpoint loss timeout, simulated time (s)"),
        ParamSpec("COM_OBL_RC_ACT", float(failsafe_action), 0, 7, True,
                  "offboard loss: 0-2,5 hold, 3 return, 4 land, 6-7 disarm"),
        ParamSpec("QS_LAND_SPEED", 0.7, 0.05, 10, True, "failsafe landing descent rate (m/s)"),
        # PX4's names for the flight modes' references (vehicle.modes, quadsto_sitl.reference).
        ParamSpec("MIS_TAKEOFF_ALT", 2.5, 0.5, MAX_ALTITUDE_M, True, "takeoff altitude above home (m)"),
        ParamSpec("MPC_XY_CRUISE", 5.0, 0.1, MAX_SPEED_PARAM_MPS, True,
                  "horizontal cruise speed (m/s)"),
        ParamSpec("MPC_XY_VEL_MAX", 12.0, 0.1, MAX_SPEED_PARAM_MPS, True,
                  "horizontal speed limit: commanded speeds are clamped to it (m/s)"),
        ParamSpec("MPC_Z_VEL_MAX_UP", 3.0, 0.1, 8, True, "climb speed limit (m/s)"),
        ParamSpec("MPC_Z_VEL_MAX_DN", 1.5, 0.1, 4, True, "descent speed limit (m/s)"),
        ParamSpec("MPC_ACC_HOR", 3.0, 0.2, 15, True, "horizontal acceleration limit (m/s^2)"),
        ParamSpec("MPC_ACC_UP_MAX", 4.0, 0.2, 15, True, "vertical acceleration limit (m/s^2)"),
        ParamSpec("MPC_TKO_SPEED", 1.5, 0.1, 5, True, "takeoff climb speed (m/s)"),
        ParamSpec("MPC_LAND_SPEED", 0.7, 0.1, 3, True, "landing descent speed (m/s)"),
        ParamSpec("MPC_YAWRAUTO_MAX", 45.0, 1, 360, True, "yaw rate limit in auto modes (deg/s)"),
        ParamSpec("NAV_ACC_RAD", 2.0, 0.05, 200, True, "waypoint acceptance radius (m)"),
        ParamSpec("RTL_RETURN_ALT", 60.0, 0.5, MAX_ALTITUDE_M, True, "return altitude above home (m)"),
        ParamSpec("COM_DISARM_LAND", 2.0, -1, 20, True, "auto-disarm after landing (s, <= 0 off)"),
        ParamSpec("QS_MASS_KG", airframe.mass_kg, 0, big, False, "airframe mass (kg)"),
        ParamSpec("QS_IXX", airframe.ixx_kgm2, 0, big, False, "inertia x (kg m^2)"),
        ParamSpec("QS_IYY", airframe.iyy_kgm2, 0, big, False, "inertia y (kg m^2)"),
        ParamSpec("QS_IZZ", airframe.izz_kgm2, 0, big, False, "inertia z (kg m^2)"),
        ParamSpec("QS_GRAVITY", airframe.gravity_mps2, 0, big, False, "gravity (m/s^2)"),
    ]
    for name, rate in DEFAULT_GCS_RATES_HZ.items():
        specs.append(ParamSpec(name, rate, 0, 1000, True, f"GCS-link rate of message "
                               f"{STREAM_PARAMS[name]} (Hz, 0 off)"))
    return specs


class ParamTable:
    """Values by name, in a fixed order. Only writable, finite, in-bounds values are set."""

    def __init__(self, specs: list[ParamSpec]) -> None:
        names = [s.name for s in specs]
        if len(set(names)) != len(names) or any(len(n) > 16 for n in names):
            raise ValueError("parameter names must be unique and at most 16 characters")
        self.specs = list(specs)
        self._index = {s.name: i for i, s in enumerate(specs)}
        self._values = [float(s.default) for s in specs]
        self.version = 0  # + 1 at every change: readers cache what they derive from the values

    def __len__(self) -> int:
        return len(self.specs)

    def __contains__(self, name: str) -> bool:
        return name in self._index

    def index(self, name: str) -> int:
        return self._index[name]

    def __getitem__(self, name: str) -> float:
        return self._values[self._index[name]]

    def value_at(self, index: int) -> float:
        return self._values[index]

    def set(self, name: str, value: float) -> str | None:
        """Set a parameter; returns None on success or the reason it was refused."""
        i = self._index.get(name)
        if i is None:
            return f"no parameter {name!r}"
        s = self.specs[i]
        if not s.writable:
            return f"{name} is read-only"
        why = param_field(name, s.minimum, s.maximum).problem(value)  # the one range check
        if why is not None:
            return why
        self._values[i] = float(value)
        self.version += 1
        return None

    def force(self, name: str, value: float) -> None:
        """Set without the writable check (the vehicle's own bookkeeping, e.g. stream rates)."""
        self._values[self._index[name]] = float(value)
        self.version += 1

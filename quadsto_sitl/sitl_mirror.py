"""Offline twin of a lockstep SITL flight: the vehicle's own per-step class driven by OffboardCore.

"Configured alike" means the very code on both sides of the link, minus the sockets: the
vehicle's `vehicle.core.VehicleCore` (rigid-body plant, physics sub-steps, control held over
the step, decoding and clamping of the controls, telemetry rounded to float32 as MAVLink carries
it, the disturbance table evaluated per sub-step) and the daemon's `OffboardCore`, with the
controls rounded to float32 as SET_ACTUATOR_CONTROL_TARGET carries them and the scales as
PARAM_VALUE carries them (float32). A lockstep SITL flight and its mirror must then give the
same metrics; any difference would be error added by the bridge.

The daemon starts its trajectory clock at the first sample after the vehicle acknowledged the
arm command (`start_ms`, in its JSON summary). Before that the vehicle rests on the ground with
zero thrust, armed or not, so the mirror steps it disarmed until then and arms it there.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np

from .actuation import ActuationScales
from .cascade import CascadeConfig
from .model import STATE_NAMES
from .offboard_core import OffboardCore
from .params import Airframe, ConfigError
from .trajectories import Trajectory
from vehicle.core import CoreConfig, VehicleCore
from vehicle.params_table import ParamTable, default_specs

SENSORS = ("full", "partial")


@dataclass(frozen=True)
class MirrorSetup:
    """The vehicle-side configuration a mirror must share with the SITL run."""

    control_ms: int = 1
    physics_hz: int = 4000
    sensors: str = "partial"
    start_ms: int = 0          # time_boot_ms of the first armed step (the daemon reports it)

    def __post_init__(self) -> None:
        if self.control_ms < 1 or self.physics_hz < 1 or self.start_ms < 0:
            raise ConfigError("control_ms and physics_hz must be >= 1, start_ms >= 0")
        if self.start_ms % self.control_ms:
            raise ConfigError("start_ms must be a whole number of control steps")
        if self.sensors not in SENSORS:
            raise ConfigError(f"sensors must be one of {', '.join(SENSORS)}")


def float32_scales(scales: ActuationScales) -> ActuationScales:
    """The scales as the daemon receives them: PARAM_VALUE carries float32."""
    f = lambda v: float(np.float32(v))  # noqa: E731
    return ActuationScales(f(scales.max_thrust_n), tuple(f(v) for v in scales.max_torque_nm))


def make_vehicle(airframe: Airframe, setup: MirrorSetup):
    """The vehicle's per-step core configured as `quadsto-vehicle` configures it."""
    cfg = CoreConfig(control_ms=setup.control_ms, physics_hz=setup.physics_hz,
                     sensors=setup.sensors)
    params = ParamTable(default_specs(airframe, 1, cfg.control_ms, cfg.physics_hz))
    return VehicleCore(airframe, cfg, params)


def run_mirror(airframe: Airframe, trajectory: Trajectory, config: CascadeConfig,
               duration_s: float, setup: MirrorSetup = MirrorSetup(),
               disturbance_table: np.ndarray | None = None) -> dict:
    """Fly `duration_s` of `trajectory` offline exactly as the lockstep SITL does.

    Returns OffboardCore.metrics() plus the velocity-estimate RMS error against the plant's
    true rates (whole flight and t >= config.late_start_s), the loop wall time and step count.
    """
    veh = make_vehicle(airframe, setup)
    table = disturbance_table if disturbance_table is not None and len(disturbance_table) else None
    dt_s = setup.control_ms * 1e-3
    core = OffboardCore(airframe, trajectory, config, float32_scales(veh.scales()), duration_s, dt_s)
    while veh.time_boot_ms < setup.start_ms:  # on the ground, zero thrust
        veh.step(table)
    veh.arm()
    core.start()
    n = int(round(duration_s * 1000.0)) // setup.control_ms
    k_late = int(math.ceil(config.late_start_s * 1000.0 / setup.control_ms))
    sse = np.zeros((2, 6))
    t0 = time.perf_counter()
    for k in range(n):
        tel = veh.telemetry()
        controls = core.process(tel.time_boot_ms, tel.attitude, tel.local_ned)
        if controls is None:
            raise RuntimeError(f"mirror telemetry rejected at step {k}: {core.counters}")
        _velocity_error(veh.plant, core, sse[0 if k < k_late else 1])
        veh.submit_setpoint(np.asarray(controls, dtype=np.float32).astype(np.float64), tel.time_usec)
        veh.step(table)
    out = core.metrics()
    out["loop_wall_s"] = time.perf_counter() - t0
    out["mirror_steps"] = n
    out["velocity_estimate_rms"] = dict(zip(STATE_NAMES, np.sqrt(sse.sum(0) / max(n, 1)).tolist()))
    out["velocity_estimate_rms_late"] = dict(zip(STATE_NAMES,
                                                 np.sqrt(sse[1] / max(n - k_late, 1)).tolist()))
    return out


def _velocity_error(plant, core: OffboardCore, sse: np.ndarray) -> None:
    """Accumulate (v_hat - v_true)^2, v = [Euler rates, world velocity] in the paper frame."""
    m = plant.measurement_array()
    v = core.velocity_estimate
    for i in range(3):
        sse[i] += (v[i] - m[3 + i]) ** 2
        sse[3 + i] += (v[3 + i] - m[12 + i]) ** 2

"""Offline twin of a lockstep SITL flight: the vehicle's plant stepping driven by OffboardCore.

"Configured alike" means: the same rigid-body plant (quadsto_sitl.rigidbody) with the same
physics sub-steps per control step, the control held over the step (zero-order hold), the
same decoding and clamping of the controls (quadsto_sitl.actuation), telemetry rounded to
float32 exactly as ATTITUDE / LOCAL_POSITION_NED carry it, controls rounded to float32 as
SET_ACTUATOR_CONTROL_TARGET carries them, the same disturbance table evaluated per sub-step,
and the very same OffboardCore the daemon runs. A SITL flight and its mirror must then give
the same metrics; any difference is error added by the bridge.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np

from .actuation import ActuationScales, wrench_from_controls
from .cascade import CascadeConfig
from .model import STATE_NAMES
from .frames import body_frd_from_flu, euler_ned_from_paper, vec_ned_from_paper
from .offboard_core import OffboardCore
from .params import Airframe, ConfigError
from .rigidbody import RigidBodyPlant
from .trajectories import Trajectory

SENSORS = ("full", "partial")


@dataclass(frozen=True)
class MirrorSetup:
    """The vehicle-side configuration a mirror must share with the SITL run."""

    control_ms: int = 1
    physics_substeps: int = 4
    sensors: str = "partial"
    start_ms: int = 0          # time_boot_ms of the first armed step (the daemon reports it)

    def __post_init__(self) -> None:
        if self.control_ms < 1 or self.physics_substeps < 1 or self.start_ms < 0:
            raise ConfigError("control_ms and physics_substeps must be >= 1, start_ms >= 0")
        if self.sensors not in SENSORS:
            raise ConfigError(f"sensors must be one of {', '.join(SENSORS)}")


def float32_scales(scales: ActuationScales) -> ActuationScales:
    """The scales as the daemon receives them: PARAM_VALUE carries float32."""
    f = lambda v: float(np.float32(v))  # noqa: E731
    return ActuationScales(f(scales.max_thrust_n), tuple(f(v) for v in scales.max_torque_nm))


def telemetry_from_plant(plant: RigidBodyPlant, sensors: str) -> tuple[tuple, tuple]:
    """ATTITUDE (roll..yawspeed) and LOCAL_POSITION_NED (x..vz) values, float32-rounded."""
    m = plant.measurement_array()
    roll, pitch, yaw = euler_ned_from_paper(m[0], m[1], m[2])
    rates = body_frd_from_flu(m[6:9])
    pos = vec_ned_from_paper(m[9:12])
    vel = vec_ned_from_paper(m[12:15])
    f = np.float32
    if sensors == "partial":
        att = (float(f(roll)), float(f(pitch)), float(f(yaw)), math.nan, math.nan, math.nan)
        lpos = (float(f(pos[0])), float(f(pos[1])), float(f(pos[2])), math.nan, math.nan, math.nan)
    else:
        att = (float(f(roll)), float(f(pitch)), float(f(yaw)),
               float(f(rates[0])), float(f(rates[1])), float(f(rates[2])))
        lpos = tuple(float(f(v)) for v in (*pos, *vel))
    return att, lpos


def run_mirror(airframe: Airframe, trajectory: Trajectory, config: CascadeConfig,
               duration_s: float, setup: MirrorSetup = MirrorSetup(),
               disturbance_table: np.ndarray | None = None,
               vehicle_scales: ActuationScales | None = None) -> dict:
    """Fly `duration_s` of `trajectory` offline exactly as the lockstep SITL does.

    Returns OffboardCore.metrics() plus the wall time of the loop and the step count.
    """
    vs = vehicle_scales or ActuationScales.from_airframe(airframe)
    dt_s = setup.control_ms * 1e-3
    core = OffboardCore(airframe, trajectory, config, float32_scales(vs), duration_s, dt_s)
    plant = RigidBodyPlant(airframe)
    core.start()
    n = int(round(duration_s * 1000.0)) // setup.control_ms
    table = disturbance_table if disturbance_table is not None and len(disturbance_table) else None
    vel_sse = np.zeros(6)
    vel_sse_late = np.zeros(6)
    k_late = int(math.ceil(config.late_start_s * 1000.0 / setup.control_ms))
    t0 = time.perf_counter()
    for k in range(n):
        ms = setup.start_ms + k * setup.control_ms
        att, lpos = telemetry_from_plant(plant, setup.sensors)
        controls = core.process(ms, att, lpos)
        if controls is None:
            raise RuntimeError(f"mirror telemetry rejected at step {k}: {core.counters}")
        _velocity_error(plant, core, vel_sse if k < k_late else vel_sse_late)
        wire = np.asarray(controls, dtype=np.float32)[:4]
        w = wrench_from_controls(wire, vs)
        plant.set_command(w.thrust_n, w.torque_flu_nm)
        plant.advance(dt_s, setup.physics_substeps, t0_s=ms * 1e-3, table=table)
    out = core.metrics()
    out["loop_wall_s"] = time.perf_counter() - t0
    out["mirror_steps"] = n
    rms = np.sqrt((vel_sse + vel_sse_late) / max(n, 1))
    rms_late = np.sqrt(vel_sse_late / max(n - k_late, 1))
    out["velocity_estimate_rms"] = dict(zip(STATE_NAMES, rms.tolist()))
    out["velocity_estimate_rms_late"] = dict(zip(STATE_NAMES, rms_late.tolist()))
    return out


def _velocity_error(plant: RigidBodyPlant, core: OffboardCore, sse: np.ndarray) -> None:
    """Accumulate (v_hat - v_true)^2, v = [Euler rates, world velocity] in the paper frame."""
    m = plant.measurement_array()
    v = core.velocity_estimate
    for i in range(3):
        sse[i] += (v[i] - m[3 + i]) ** 2
        sse[3 + i] += (v[3 + i] - m[12 + i]) ** 2

"""The offboard controller's per-sample logic, free of sockets: telemetry in, group-0 controls out.

One telemetry sample is what ATTITUDE and LOCAL_POSITION_NED carry for one time_boot_ms (NED
world, FRD body, float32 values as received). `OffboardCore.process` validates it, converts it
to the paper frame (quadsto_sitl.frames), runs one cascade step (quadsto_sitl.cascade) and
normalises the wrench into SET_ACTUATOR_CONTROL_TARGET controls (quadsto_sitl.actuation).
The daemon (quadsto_sitl.offboard) and the offline mirror (sitl_mirror.py) both drive this class,
so a flight over MAVLink and its offline twin execute the same code on the same numbers.

Phases: before `start()` (disarmed, PX4-style pre-arm stream) it answers idle controls; from the
first valid sample after `start()` the trajectory clock runs (t = 0 there); after `duration_s`
the metrics are frozen and it holds the last reference position (or descends, `end="land"`).
Invalid samples (NaN/inf, absurd magnitudes, time going backwards) are skipped and counted.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .actuation import ActuationScales, controls_from_wrench, N_CONTROLS
from .cascade import CascadeConfig, CascadeController
from .frames import euler_paper_from_ned, euler_rates_from_body_rates, unwrap_near
from .params import Airframe, ConfigError
from .trajectories import Trajectory

END_MODES = ("hold", "land")
PI_TOL, HALF_PI_TOL = math.pi + 1e-3, 0.5 * math.pi + 1e-3  # |roll|, |yaw|; |pitch| (lane.py too)
IDLE = np.zeros(N_CONTROLS)


@dataclass(frozen=True)
class TelemetryBounds:
    """Magnitudes beyond which a sample is absurd and skipped."""

    max_abs_position_m: float = 1.0e4
    max_abs_velocity_mps: float = 1.0e3
    max_abs_rate_radps: float = 1.0e3
    max_gap_s: float = 0.5  # a jump in time_boot_ms larger than this restarts observer and filters


@dataclass
class Counters:
    received: int = 0
    accepted: int = 0
    rejected_nonfinite: int = 0
    rejected_absurd: int = 0
    rejected_stale: int = 0
    rejected_no_velocity: int = 0
    lost: int = 0           # samples missing from the time_boot_ms sequence while flying
    resyncs: int = 0        # observer/filter restarts after a gap
    duplicates: int = 0     # the same time_boot_ms again (lockstep re-send): not rejected

    @property
    def rejected(self) -> int:
        return (self.rejected_nonfinite + self.rejected_absurd + self.rejected_stale
                + self.rejected_no_velocity)


class OffboardCore:
    """Telemetry sample -> normalised controls, with the observer estimates and metrics.

    Parameters
    ----------
    airframe : Airframe
        Model parameters the controller uses.
    trajectory : Trajectory
        Reference flown from the first sample after `start()`.
    config : CascadeConfig
        Controller, estimator, observer and gains.
    scales : ActuationScales
        The vehicle's normalisation (read over the parameter protocol by the daemon).
    duration_s : float
        Length of the trajectory phase; metrics cover [0, duration_s).
    period_s : float
        Nominal control period, used as the metric weight of the first sample.
    end : "hold" | "land"
        What to fly after the trajectory.
    """

    def __init__(self, airframe: Airframe, trajectory: Trajectory, config: CascadeConfig,
                 scales: ActuationScales, duration_s: float, period_s: float = 0.001,
                 end: str = "hold", bounds: TelemetryBounds = TelemetryBounds(),
                 land_speed_mps: float = 0.5) -> None:
        if end not in END_MODES:
            raise ConfigError(f"end must be one of {', '.join(END_MODES)}, got {end!r}")
        if not (duration_s > 0 and period_s > 0):
            raise ConfigError("duration_s and period_s must be > 0")
        self.scales = scales
        self.ctrl = CascadeController(airframe, trajectory, config, scales.max_thrust_n,
                                      scales.max_torque_nm)
        self.trajectory = trajectory
        self.duration_s = float(duration_s)
        self.period_s = float(period_s)
        self.end = end
        self.land_speed_mps = float(land_speed_mps)
        self.bounds = bounds
        self.measured = config.estimator == "measured"
        self.counters = Counters()
        self.y = self.ctrl.y          # the cascade's input slots (views of its packed buffer)
        self.vmeas = self.ctrl.vmeas
        self._vmeas_nan = False  # vmeas holds NaN (a sample without rates), so no refill
        self.controls = IDLE.copy()
        self.t_s = float("nan")
        self.start_ms: int | None = None
        self.final_metrics: dict | None = None
        self.landed = False
        self._start_pending = False
        self._last_ms: int | None = None
        self._yaw: float | None = None
        self._in_end = False

    # -- phases -----------------------------------------------------------------------------
    def start(self) -> None:
        """Start the trajectory clock at the next valid sample (call when the vehicle armed)."""
        self._start_pending = True

    @property
    def flying(self) -> bool:
        return self.start_ms is not None

    @property
    def last_accepted_ms(self) -> int | None:
        """time_boot_ms of the last sample used (None before the first)."""
        return self._last_ms

    @property
    def finished(self) -> bool:
        """The trajectory phase is over (metrics frozen)."""
        return self.final_metrics is not None

    # -- the per-sample path ----------------------------------------------------------------
    def process(self, time_boot_ms: int, attitude, position) -> np.ndarray | None:
        """One telemetry sample -> 8 controls, or None when the sample is skipped.

        attitude: (roll, pitch, yaw, rollspeed, pitchspeed, yawspeed), ATTITUDE, NED/FRD.
        position: (x, y, z, vx, vy, vz), LOCAL_POSITION_NED.
        """
        c = self.counters
        c.received += 1
        if not self._valid(attitude, position):
            return None
        if self._last_ms is not None and time_boot_ms <= self._last_ms:
            if time_boot_ms == self._last_ms:
                c.duplicates += 1  # a re-sent sample: the caller repeats its last answer
            else:
                c.rejected_stale += 1
            return None
        isfinite = math.isfinite
        vel_ok = isfinite(position[3]) and isfinite(position[4]) and isfinite(position[5]) \
            and isfinite(attitude[3]) and isfinite(attitude[4]) and isfinite(attitude[5])
        if self.measured and not vel_ok:
            c.rejected_no_velocity += 1
            return None
        c.accepted += 1
        prev_ms, self._last_ms = self._last_ms, time_boot_ms
        phi, theta, psi = euler_paper_from_ned(attitude[0], attitude[1], attitude[2])
        self._yaw = psi if self._yaw is None else unwrap_near(psi, self._yaw)
        y = self.y
        # NED -> paper (frames.vec_paper_from_ned, body_flu_from_frd: x, -y, -z) on the finite
        # values _valid let through, element by element: the same bits without NumPy temporaries
        y[0], y[1], y[2] = phi, theta, self._yaw
        y[3], y[4], y[5] = float(position[0]), -float(position[1]), -float(position[2])
        if vel_ok:
            vm = self.vmeas
            vm[0], vm[1], vm[2] = euler_rates_from_body_rates(
                phi, theta, float(attitude[3]), -float(attitude[4]), -float(attitude[5]))
            vm[3], vm[4], vm[5] = float(position[3]), -float(position[4]), -float(position[5])
            self._vmeas_nan = False
        elif not self._vmeas_nan:  # (the kernel only reads vmeas: NaN stays NaN)
            self.vmeas[:] = np.nan
            self._vmeas_nan = True
        if self._start_pending:
            self._start_pending = False
            self.start_ms = time_boot_ms
            self.ctrl.reset(metrics=True)
            prev_ms = None
        if self.start_ms is None:
            self.controls = IDLE.copy()
            return self.controls
        h = self.period_s
        if prev_ms is not None:
            gap = (time_boot_ms - prev_ms) * 1e-3
            if gap > self.bounds.max_gap_s:
                c.resyncs += 1
                self.ctrl.reset(metrics=False)
            else:
                h = gap
            c.lost += max(0, int(round(gap / self.period_s)) - 1)
        t = (time_boot_ms - self.start_ms) * 1e-3
        self.t_s = t
        if t >= self.duration_s and not self._in_end:
            self._enter_end()
        if self._in_end:
            t = t - self.duration_s
            if self.end == "land" and y[5] <= 0.02 and t > 0.5:
                self.landed = True
        thrust, t0, t1, t2 = self.ctrl.step(y, self.vmeas, t, h).tolist()  # floats: same values
        self.controls, _ = controls_from_wrench(thrust, (t0, t1, t2), self.scales)
        return self.controls

    def _valid(self, attitude, position) -> bool:
        if len(attitude) == 6 and len(position) == 6:  # every sample: no generators
            r, p, w, dr, dp, dw = attitude
            x, y, z, vx, vy, vz = position
            isfinite, isinf = math.isfinite, math.isinf
            if not (isfinite(r) and isfinite(p) and isfinite(w) and isfinite(x) and isfinite(y)
                    and isfinite(z)) or isinf(dr) or isinf(dp) or isinf(dw) or isinf(vx) \
                    or isinf(vy) or isinf(vz):
                self.counters.rejected_nonfinite += 1
                return False
            b = self.bounds
            pos_m, rate, vel = b.max_abs_position_m, b.max_abs_rate_radps, b.max_abs_velocity_mps
            if (abs(r) > PI_TOL or abs(p) > HALF_PI_TOL or abs(w) > PI_TOL
                    or abs(x) > pos_m or abs(y) > pos_m or abs(z) > pos_m
                    or abs(dr) > rate or abs(dp) > rate or abs(dw) > rate
                    or abs(vx) > vel or abs(vy) > vel or abs(vz) > vel):
                self.counters.rejected_absurd += 1
                return False
            return True
        vals = (*attitude[0:3], *position[0:3])
        if not all(math.isfinite(v) for v in vals):
            self.counters.rejected_nonfinite += 1
            return False
        extra = (*attitude[3:6], *position[3:6])
        if any(math.isinf(v) for v in extra):
            self.counters.rejected_nonfinite += 1
            return False
        b = self.bounds
        if (abs(attitude[0]) > PI_TOL or abs(attitude[1]) > HALF_PI_TOL
                or abs(attitude[2]) > PI_TOL
                or any(abs(v) > b.max_abs_position_m for v in position[0:3])
                or any(abs(v) > b.max_abs_rate_radps for v in attitude[3:6])
                or any(abs(v) > b.max_abs_velocity_mps for v in position[3:6])):
            self.counters.rejected_absurd += 1
            return False
        return True

    def _enter_end(self) -> None:
        """Freeze the metrics, then hold (or descend from) the trajectory's last position."""
        self.final_metrics = self.ctrl.metrics()
        self._in_end = True
        r, _, _ = self.trajectory.evaluate(self.duration_s)
        climb = -self.land_speed_mps if self.end == "land" else 0.0
        self.ctrl.set_trajectory(Trajectory.hold((float(r[3]), float(r[4]), float(r[5])), climb))

    def set_trajectory(self, trajectory) -> None:
        """Fly `trajectory` (same clock: t = 0 at the start sample) from the next sample on."""
        self.trajectory = trajectory
        self.ctrl.set_trajectory(trajectory)

    # -- outputs ----------------------------------------------------------------------------
    @property
    def position_estimate(self) -> np.ndarray:
        """STO estimates of [phi theta psi x y z] (paper frame)."""
        return self.ctrl.position_estimate

    @property
    def velocity_estimate(self) -> np.ndarray:
        """Rates used by the controller: STO estimates or the measured ones (paper frame)."""
        return self.ctrl.vhat

    @property
    def reference(self) -> np.ndarray:
        """References tracked at the last step (roll/pitch: the filtered cascade commands)."""
        return self.ctrl.r

    def metrics(self) -> dict:
        """Tracking metrics of the trajectory phase (frozen at its end) plus counters."""
        m = self.final_metrics if self.final_metrics is not None else self.ctrl.metrics()
        c = self.counters
        return {**m, "telemetry_received": c.received, "telemetry_accepted": c.accepted,
                "telemetry_rejected": c.rejected, "telemetry_lost": c.lost,
                "rejected": {"nonfinite": c.rejected_nonfinite, "absurd": c.rejected_absurd,
                             "stale": c.rejected_stale, "no_velocity": c.rejected_no_velocity},
                "resyncs": c.resyncs, "duplicates": c.duplicates, "start_ms": self.start_ms}


def warm_up(airframe: Airframe, trajectory: Trajectory, cascade: CascadeConfig) -> None:
    """Load (or compile) the kernels an OffboardCore runs, on a scratch core: three samples,
    the last one entering the end phase (its trajectory evaluation loads `reference` on its
    own, ~80 ms that the flight's last step paid otherwise)."""
    core = OffboardCore(airframe, trajectory, cascade, ActuationScales.from_airframe(airframe),
                        0.002)
    core.start()
    for ms in range(3):
        core.process(ms, (0.0,) * 6, (0.0,) * 6)

"""The vehicle process's options (frozen), with PX4 SITL's per-instance defaults.

Instance i: sysid 1+i; GCS link binds 127.0.0.1:(18570+i) and sends to 127.0.0.1:14550;
offboard link binds 127.0.0.1:(14580+i) and sends to 127.0.0.1:(14540+i). Port 0 = any free
port (reported in the ready line). ``bind_host="0.0.0.0"`` (``--bind-all``) binds both default
local ports on every interface, so a ground station on another host can connect to them (the
link answers its latest sender); explicit ``--gcs-bind``/``--offboard-bind`` still win.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from quadsto_sitl.params import ConfigError

from .core import CoreConfig
from .params_table import FS_BY_NAME
from .telemetry import Home

Address = tuple[str, int]


@dataclass(frozen=True)
class VehicleConfig:
    instance: int = 0
    clock: str = "realtime"  # "realtime" | "lockstep" (asked for by the daemon, demo, tests)
    speed_factor: float = 1.0
    core: CoreConfig = field(default_factory=CoreConfig)
    airframe_path: str | None = None
    gcs_bind: Address | None = None
    gcs_target: Address | None = None
    offboard_bind: Address | None = None
    offboard_target: Address | None = None
    tlog_path: str | None = None
    tlog_max_mb: float | None = None  # rotate at this size (None: no cap)
    tlog_keep: int = 3                # rotated tlogs kept
    signing_key: bytes | None = None
    stats_file: str | None = None
    force_outputs: bool = False       # --force: replace an existing --tlog / --stats-file
    zenoh: bool = True
    zenoh_endpoint: str | None = None
    zenoh_config: str | None = None
    vehicle_name: str | None = None
    disturbance_bounds_path: str | None = None
    home: Home = field(default_factory=Home)
    setpoint_timeout_s: float = 1.0
    failsafe_action: str = "hold"  # "hold" | "land" | "return" | "disarm" (COM_OBL_RC_ACT)
    resend_s: float = 0.25
    max_steps: int | None = None
    max_wall_s: float | None = None
    bind_host: str = "127.0.0.1"
    cpu: int | None = None  # --cpu: the process is pinned to this CPU (by cli.main)

    def __post_init__(self) -> None:
        if not 0 <= self.instance <= 254:
            raise ConfigError(f"instance must be 0..254, got {self.instance}")
        if self.clock not in ("lockstep", "realtime"):
            raise ConfigError(f"clock must be lockstep or realtime, got {self.clock!r}")
        if not (math.isfinite(self.speed_factor) and self.speed_factor > 0):
            raise ConfigError("speed factor must be a finite number > 0")
        if self.failsafe_action not in FS_BY_NAME:
            raise ConfigError("failsafe action must be hold, land, return or disarm, got "
                              f"{self.failsafe_action!r}")
        if not (math.isfinite(self.setpoint_timeout_s) and self.setpoint_timeout_s > 0):
            raise ConfigError("setpoint timeout must be > 0 s")
        if self.tlog_max_mb is not None:
            if not (math.isfinite(self.tlog_max_mb) and self.tlog_max_mb >= 0.001):
                raise ConfigError(f"--tlog-max-mb must be >= 0.001 MB, got {self.tlog_max_mb}")
            if self.tlog_path is None:
                raise ConfigError("--tlog-max-mb needs --tlog PATH")
        if self.tlog_keep < 0:
            raise ConfigError(f"--tlog-keep must be >= 0, got {self.tlog_keep}")

    @property
    def sysid(self) -> int:
        return 1 + self.instance

    @property
    def zenoh_name(self) -> str:
        """The vehicle's Zenoh key chunk: --vehicle-name, else quad<sysid>."""
        return self.vehicle_name or f"quad{self.sysid}"

    def zenoh_listen_endpoint(self) -> str | None:
        """--zenoh-endpoint, else tcp/127.0.0.1:(7447 + instance) unless a config file rules."""
        if self.zenoh_endpoint is not None or self.zenoh_config is not None:
            return self.zenoh_endpoint
        return f"tcp/127.0.0.1:{7447 + self.instance}"

    def resolved(self) -> tuple[Address, Address, Address, Address]:
        """(gcs_bind, gcs_target, offboard_bind, offboard_target) with the defaults filled in."""
        i = self.instance
        return (self.gcs_bind or (self.bind_host, 18570 + i),
                self.gcs_target or ("127.0.0.1", 14550),
                self.offboard_bind or (self.bind_host, 14580 + i),
                self.offboard_target or ("127.0.0.1", 14540 + i))

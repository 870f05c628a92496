"""The daemon's configuration: the `quadsto-sitl offboard` options, parsed and checked once into
a frozen `DaemonConfig` (the argparse Namespace goes no further than `DaemonConfig.from_args`)."""

from __future__ import annotations

from dataclasses import dataclass

from ..cascade import (CONTROLLERS, DIFFERENTIATORS, ESTIMATORS, CascadeConfig,
                       config_from_mapping)
from ..cli_vocab import add_alias, check_instance
from ..compensation import COMPENSATIONS
from ..mavwire.address import parse_address, parse_endpoint
from ..mavwire.dialect import mavlink
from ..mavwire.signing import parse_signing_key
from ..observer import KINDS as OBSERVER_KINDS
from ..option_bounds import Bound, check
from ..params import Airframe, ConfigError, from_mapping, load_airframe, load_toml
from ..trajectories import KINDS as TRAJECTORY_KINDS
from ..offboard_core import END_MODES

ON_RESTART = ("rearm", "exit")
_S = " s"
BOUNDS: dict[str, Bound] = {
    "duration_s": Bound(0, 1e6, _S, lo_open=True),
    "hold_s": Bound(-1e6, 1e6, _S, why="<= 0: no hold"),
    "control_rate_hz": Bound(0, 10_000, " Hz", lo_open=True),
    "heartbeat_timeout_s": Bound(0, 3600, _S, lo_open=True),
    "param_timeout_s": Bound(0, 3600, _S, lo_open=True),
    "arm_timeout_s": Bound(0, 3600, _S, lo_open=True),
    "telemetry_timeout_s": Bound(0, 3600, _S, lo_open=True),
    "prearm_setpoints": Bound(0, 100_000, integer=True),
    "target_system": Bound(0, 255, integer=True, why="0: the first heard"),
    "source_system": Bound(1, 255, integer=True, why="a MAVLink system id"),
    "source_component": Bound(0, 255, integer=True, why="a MAVLink component id"),
    "estimates_rate_hz": Bound(0, 1000, " Hz", why="0: off"),
    "max_vehicle_restarts": Bound(0, 1000, integer=True),
}
"""Floors and ceilings of the daemon's numeric options (quadsto_sitl.option_bounds, the
vehicle's mechanism): checked when the DaemonConfig is made, before anything starts (--cpu:
quadsto_sitl.procs.pin_to_cpu knows the CPUs there are)."""
OPTION_OF = {"target_system": "--sysid"}


@dataclass(frozen=True)
class DaemonConfig:
    """Everything the daemon was told, checked (see `add_parser` for each option)."""

    connect: str = "udpin:0.0.0.0:14540"
    trajectory: str = "helix"
    duration_s: float = 15.0
    end: str = "hold"
    hold_s: float = 0.0
    disarm_at_exit: bool = False
    control_rate_hz: float | None = None
    heartbeat_timeout_s: float = 30.0
    param_timeout_s: float = 5.0
    arm_timeout_s: float = 5.0
    telemetry_timeout_s: float = 0.5
    prearm_setpoints: int = 20
    target_system: int = 0
    source_system: int = 245
    source_component: int = mavlink.MAV_COMP_ID_ONBOARD_COMPUTER
    signing_key: bytes | None = None
    estimates_rate_hz: float = 50.0
    estimates_to: tuple[str, int] | None = None
    on_vehicle_restart: str = "rearm"
    max_vehicle_restarts: int = 10
    log_path: str | None = None
    force: bool = False                  # --force: replace an existing --log
    json: bool = False
    config_path: str | None = None       # --config TOML ([airframe], [cascade])
    estimator: str | None = None         # command-line choices over the TOML's [cascade]
    controller: str | None = None
    observer: str | None = None
    compensation: str | None = None
    differentiator: str | None = None
    cpu: int | None = None               # --cpu: run_offboard pins the process there

    def __post_init__(self) -> None:
        check({d: getattr(self, d) for d in BOUNDS}, BOUNDS, OPTION_OF)
        if self.cpu is not None and self.cpu < 0:  # (the CPUs there are: procs.pin_to_cpu)
            raise ConfigError(f"--cpu must be a CPU number >= 0, got {self.cpu}")
        if self.on_vehicle_restart not in ON_RESTART:
            raise ConfigError(f"--on-vehicle-restart must be one of {', '.join(ON_RESTART)}")
        if self.end not in END_MODES:
            raise ConfigError(f"--end must be one of {', '.join(END_MODES)}")
        self.endpoint  # noqa: B018 - a bad --connect is a configuration error now, not later

    @property
    def endpoint(self) -> tuple[str, str, int]:
        """(mode, host, port) of --connect."""
        return parse_endpoint(self.connect)

    @property
    def end_s(self) -> float:
        """Simulated time at which the flight is over (trajectory plus the hold time)."""
        return self.duration_s + max(self.hold_s, 0.0)

    @classmethod
    def from_args(cls, ns) -> DaemonConfig:
        """The parsed command line -> a checked DaemonConfig (ConfigError with the reason)."""
        key = parse_signing_key(ns.signing_key) if ns.signing_key else None  # ConfigError if bad
        est_to = parse_address(ns.estimates_to, what="--estimates-to") if ns.estimates_to else None
        instance = getattr(ns, "instance", None)
        if instance is not None:
            try:
                check_instance(instance)
            except ValueError as exc:
                raise ConfigError(str(exc)) from None
        connect = ns.connect or f"udpin:0.0.0.0:{14540 + (instance or 0)}"
        target = ns.target_system if ns.target_system is not None else (
            0 if instance is None else 1 + instance)
        return cls(connect=connect, trajectory=ns.trajectory, duration_s=ns.duration_s,
                   end=ns.end, hold_s=ns.hold_s, disarm_at_exit=ns.disarm_at_exit,
                   control_rate_hz=ns.control_rate_hz, heartbeat_timeout_s=ns.heartbeat_timeout_s,
                   param_timeout_s=ns.param_timeout_s, arm_timeout_s=ns.arm_timeout_s,
                   telemetry_timeout_s=ns.telemetry_timeout_s,
                   prearm_setpoints=ns.prearm_setpoints, target_system=target,
                   source_system=ns.source_system, source_component=ns.source_component,
                   signing_key=key, estimates_rate_hz=ns.estimates_rate_hz, estimates_to=est_to,
                   on_vehicle_restart=ns.on_vehicle_restart,
                   max_vehicle_restarts=ns.max_vehicle_restarts, log_path=ns.log, force=ns.force,
                   json=ns.json,
                   config_path=ns.config, estimator=ns.estimator, controller=ns.controller,
                   observer=ns.observer, compensation=ns.compensation,
                   differentiator=ns.differentiator, cpu=ns.cpu)


def load_config(cfg: DaemonConfig) -> tuple[Airframe, CascadeConfig]:
    """Airframe and CascadeConfig from --config plus the command-line choices."""
    path = cfg.config_path
    data = load_toml(path) if path else {}
    unknown = sorted(set(data) - {"airframe", "cascade"})
    if unknown:
        raise ConfigError(f"{path}: unknown table(s) {', '.join(unknown)}; known: airframe, cascade")
    airframe = (from_mapping(Airframe, data["airframe"], f"{path} [airframe]")
                if "airframe" in data else load_airframe(None))
    cascade = config_from_mapping(data.get("cascade", {}), f"{path or 'defaults'} [cascade]",
                                  controller=cfg.controller, estimator=cfg.estimator,
                                  observer=cfg.observer, differentiator=cfg.differentiator,
                                  compensation=cfg.compensation)
    return airframe, cascade


def add_parser(subparsers, run) -> None:
    """Register `offboard` on the `quadsto-sitl` sub-command parser; `run(namespace)` runs it."""
    p = subparsers.add_parser("offboard", help="fly a vehicle over MAVLink with the STO + BSMC cascade")
    p.add_argument("--connect", default=None, metavar="ADDR",
                   help="udpin:HOST:PORT or udp:HOST:PORT (listen, PX4 offboard style, as "
                        "pymavlink spells them) or udpout:HOST:PORT (default "
                        "udpin:0.0.0.0:(14540 + --instance))")
    p.add_argument("--instance", type=int, default=None, metavar="N",
                   help="PX4 SITL instance N: listen on 14540+N and fly system 1+N")
    p.add_argument("--estimator", choices=ESTIMATORS, default=None, help="sto (default) or measured")
    p.add_argument("--controller", choices=tuple(CONTROLLERS), default=None, help="bsmc (default) or stc")
    p.add_argument("--observer", choices=tuple(OBSERVER_KINDS), default=None,
                   help="STO discretisation: implicit (default) or explicit (the paper's)")
    p.add_argument("--compensation", choices=tuple(COMPENSATIONS), default=None,
                   help="active disturbance compensation: none (default), sto (the STO's filtered "
                        "output injection) or eso (extended STO)")
    p.add_argument("--differentiator", choices=tuple(DIFFERENTIATORS), default=None,
                   help="attitude-command derivatives: filter (default) or std")
    p.add_argument("--trajectory", choices=tuple(TRAJECTORY_KINDS), default="helix")
    p.add_argument("--duration-s", type=float, default=15.0, help="trajectory length (s)")
    p.add_argument("--config", metavar="FILE", help="TOML with [airframe] and [cascade] tables")
    p.add_argument("--end", choices=END_MODES, default="hold", help="after the trajectory")
    p.add_argument("--land-at-end", dest="end", action="store_const", const="land")
    p.add_argument("--hold-s", type=float, default=0.0, help="hold time after the trajectory (s)")
    p.add_argument("--disarm-at-exit", action="store_true", help="disarm before exiting")
    p.add_argument("--control-rate-hz", type=float, default=None,
                   help="nominal control rate (default: from the vehicle's QS_CTRL_MS)")
    p.add_argument("--heartbeat-timeout-s", type=float, default=30.0,
                   help="give up when no vehicle HEARTBEAT comes within this (s, default 30)")
    p.add_argument("--param-timeout-s", type=float, default=5.0,
                   help="time to read the vehicle's thrust/torque scales (s, default 5)")
    p.add_argument("--arm-timeout-s", type=float, default=5.0,
                   help="time for the vehicle to acknowledge arming (s, default 5)")
    p.add_argument("--telemetry-timeout-s", type=float, default=0.5,
                   help="wall time without telemetry counted as a gap")
    p.add_argument("--prearm-setpoints", type=int, default=20,
                   help="setpoints streamed before arming")
    p.add_argument("--sysid", dest="target_system", type=int, default=None,
                   help="vehicle system id to fly (default 1+--instance, else the first heard)")
    add_alias(p, "--target-system", "--sysid", "target_system", type=int)
    p.add_argument("--source-system", type=int, default=245,
                   help="the daemon's own MAVLink system id (default 245)")
    p.add_argument("--source-component", type=int, default=mavlink.MAV_COMP_ID_ONBOARD_COMPUTER,
                   help="the daemon's own component id (default 191, onboard computer)")
    p.add_argument("--signing-key", metavar="KEY",
                   help="MAVLink 2 signing: 64 hex digits or a passphrase (SHA-256)")
    p.add_argument("--estimates-rate-hz", type=float, default=50.0,
                   help="DEBUG_FLOAT_ARRAY 'sto' rate in simulated time (0: off)")
    p.add_argument("--estimates-to", metavar="HOST:PORT",
                   help="also send the estimates to this UDP address (e.g. a GCS)")
    p.add_argument("--on-vehicle-restart", choices=ON_RESTART, default="rearm",
                   help="vehicle restarted or disarmed in flight: re-arm and fly again (default) "
                        "or exit with status 3")
    p.add_argument("--max-vehicle-restarts", type=int, default=10,
                   help="with rearm: give up (status 3) after this many")
    p.add_argument("--log", metavar="FILE.csv", help="write the run log (every control step)")
    p.add_argument("--force", action="store_true", help="replace an existing --log")
    p.add_argument("--json", action="store_true", help="print one JSON object on exit")
    p.add_argument("--cpu", type=int, default=None, metavar="N",
                   help="run on CPU N only (Linux); give a lockstep vehicle the same N (they "
                        "take turns: one core spares a cross-core wake-up per hand-over)")
    p.set_defaults(func=run)

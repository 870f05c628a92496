"""``quadsto-vehicle``: the simulated quadrotor as a PX4-SITL-like MAVLink process.

Prints one JSON line ``{"event": "ready", ...}`` on stdout once its sockets are bound (with the
ports really bound, so ``--gcs-bind 127.0.0.1:0`` works), logs rejected input on stderr
(rate-limited), and on exit (SIGTERM/SIGINT, --max-steps, --max-wall-s) prints one JSON line
``{"event": "stats", ...}`` with every counter. With ``--instances N`` it hosts N vehicles
(PX4 instances --instance .. --instance+N-1) in one process: a ready line and a stats line
per vehicle.
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import traceback

from quadsto_sitl.cli_vocab import NoAbbrevParser, check_zenoh_endpoint
from quadsto_sitl.errors import ConfigError, OutputError
from quadsto_sitl.option_bounds import Bound, check

from .instances import add_instance_options, check_addresses, split_instances

# The numerics, pymavlink and Zenoh are imported by config_from_args and main, not here,
# so that ``quadsto-vehicle --help`` is quick.

_S = " s"
BOUNDS: dict[str, Bound] = {
    "spacing_m": Bound(0, 1000, " m", lo_open=True),
    "speed_factor": Bound(0, 1000, lo_open=True, why="sim seconds per wall second"),
    "control_ms": Bound(1, 1000, " ms", integer=True, why="QS_CTRL_MS: beyond 1 s no control"),
    "physics_hz": Bound(1, 100_000, " Hz", integer=True,
                        why="RK4 has converged far below it; past it a step only costs "
                        "real time"),
    "seed": Bound(0, 2**63 - 1, integer=True, why="numpy's generator takes seeds >= 0"),
    "noise_attitude_rad": Bound(0, 3.1416, " rad"),
    "noise_rate_radps": Bound(0, 100, " rad/s"),
    "noise_position_m": Bound(0, 100, " m"),
    "noise_velocity_mps": Bound(0, 100, " m/s"),
    "initial_altitude_m": Bound(0, 1000, " m", why="the flight envelope (vehicle.field_ranges)"),
    "initial_yaw_deg": Bound(-360, 360, " deg"),
    "setpoint_timeout_s": Bound(0.001, 3600, _S, why="COM_OF_LOSS_T's bounds"),
    "tlog_max_mb": Bound(0.001, 1e6, " MB"),
    "tlog_keep": Bound(0, 1000, integer=True),
    "resend_s": Bound(0.01, 60, _S, why="a waiting step re-sent at most 100 times a second: "
                      "0 would flood the link"),
    "max_steps": Bound(1, 10**12, integer=True, why="a vehicle that stops before its first "
                       "step does nothing"),
    "max_wall_s": Bound(0, 1e7, _S, lo_open=True),
}
"""Floors and ceilings of every numeric option (quadsto_sitl.option_bounds): checked on the
flags and on a --config file's values before anything starts (--cpu: procs.pin_to_cpu knows
the CPUs there are; --instance/--instances: vehicle.instances, sysid 1..255)."""


def build_parser() -> argparse.ArgumentParser:
    p = NoAbbrevParser(prog="quadsto-vehicle", description=__doc__.split("\n\n")[0],
                       epilog="Every option can be given in a --config TOML file (keys as the "
                              "option names with underscores, e.g. control_ms = 1, grouped or "
                              "not in tables [clock] [vehicle] [sensors] [links] [failsafe] "
                              "[zenoh] [logs]); flags given as well override the file. "
                              "--dump-config prints the options in force as such a file.")
    a = p.add_argument
    a("--config", metavar="TOML", help="read options from this file (flags override it)")
    a("--dump-config", action="store_true",
      help="print the options in force (file + flags) as a --config file and exit")
    a("--instance", type=int, default=0, help="instance i: sysid 1+i, PX4 SITL ports (+i)")
    add_instance_options(a)
    a("--clock", choices=("lockstep", "realtime"), default="realtime",
      help="realtime (default): steps paced by the wall clock, as PX4 SITL appears to a ground "
      "station; lockstep: each step waits for the controller's stamped setpoint")
    a("--speed-factor", type=float, default=1.0, help="real-time mode: sim seconds per wall second")
    a("--control-ms", type=int, default=4, help="control step, whole milliseconds (default 4)")
    a("--physics-hz", type=int, default=1000,
      help="physics (RK4) rate, a multiple of the control rate")
    a("--airframe", metavar="TOML", help="airframe TOML (default: the paper's Table 1)")
    a("--sensors", choices=("full", "partial"), default="full",
      help="partial: velocity and rate fields are NaN (position and attitude only)")
    a("--seed", type=int, default=0, help="sensor-noise seed")
    a("--noise-attitude-rad", type=float, default=0.0, help="attitude noise, 1-sigma (rad), repeatable by --seed")
    a("--noise-rate-radps", type=float, default=0.0, help="body-rate noise, 1-sigma (rad/s), repeatable by --seed")
    a("--noise-position-m", type=float, default=0.0, help="position noise, 1-sigma (m), repeatable by --seed")
    a("--noise-velocity-mps", type=float, default=0.0, help="velocity noise, 1-sigma (m/s), repeatable by --seed")
    a("--initial-altitude-m", type=float, default=0.0, help="start this high above the ground")
    a("--initial-yaw-deg", type=float, default=0.0, help="initial heading (NED, clockwise)")
    a("--gcs-bind", metavar="HOST:PORT", help="GCS link local address (default 127.0.0.1:18570+i)")
    a("--gcs-target", metavar="HOST:PORT", help="GCS address (default 127.0.0.1:14550)")
    a("--offboard-bind", metavar="HOST:PORT",
      help="offboard link local address (default 127.0.0.1:14580+i)")
    a("--offboard-target", metavar="HOST:PORT", help="controller (default 127.0.0.1:14540+i)")
    a("--bind-all", action="store_true",
      help="bind the default local ports on all interfaces (0.0.0.0), for a GCS on another host")
    a("--home", metavar="LAT,LON,ALT", help="flat-earth home (deg, deg, m AMSL); with "
      "--instances N: the first vehicle's (the others' from --formation), or N separated by ';'")
    a("--setpoint-timeout-s", type=float, default=1.0, help="setpoint loss timeout (sim time)")
    a("--failsafe", choices=("hold", "land", "return", "disarm"), default="hold",
      help="action on offboard setpoint loss (COM_OBL_RC_ACT; default hold, as PX4 without RC)")
    a("--tlog", metavar="PATH", help="write a telemetry log of both directions")
    a("--tlog-max-mb", type=float, default=None, metavar="MB",
      help="rotate the tlog at this size: PATH becomes PATH.1.tlog (older ones shift), a new "
      "PATH starts; every rotated or deleted byte is counted in the stats (default: no cap)")
    a("--tlog-keep", type=int, default=3, metavar="N",
      help="rotated tlogs kept with --tlog-max-mb (default 3; older are deleted, counted)")
    a("--signing-key", metavar="HEX|FILE", help="MAVLink 2 signing key (64 hex digits or file)")
    a("--stats-file", metavar="PATH", help="JSON counters, rewritten every second and at exit")
    a("--force", action="store_true",
      help="replace an existing --tlog (and its rotated files) or --stats-file (else refused)")
    a("--zenoh-config", metavar="JSON5", help="Zenoh config file for the disturbance channel")
    a("--zenoh-endpoint", metavar="ENDPOINT",
      help="Zenoh listen endpoint (default tcp/127.0.0.1:7447+i)")
    a("--no-zenoh", action="store_true", help="no disturbance channel")
    a("--vehicle-name", help="Zenoh key chunk (default quad<sysid>)")
    a("--disturbance-bounds", metavar="TOML",
      help="limits for accepted disturbance documents ([disturbance_bounds] table)")
    a("--resend-s", type=float, default=0.25, help="lockstep: re-send the waiting step this often")
    a("--max-steps", type=int, help="exit after this many control steps")
    a("--max-wall-s", type=float, help="exit after this many wall-clock seconds")
    a("--cpu", type=int, metavar="N",
      help="run on CPU N only (Linux); give a lockstep vehicle and its controller the same N: "
      "they take turns, and on one core a turn costs a context switch, not a cross-core wake-up")
    return p


def parse_with_config(parser: argparse.ArgumentParser, argv: list[str] | None):
    """Parse argv over the --config file's values (flags override the file)."""
    pre = NoAbbrevParser(add_help=False)
    pre.add_argument("--config")
    known, _ = pre.parse_known_args(argv)
    if known.config:
        from .config_file import config_defaults
        parser.set_defaults(**config_defaults(parser, known.config))
    return parser.parse_args(argv)


def config_file_text(parser: argparse.ArgumentParser, ns: argparse.Namespace) -> str:
    """The options in `ns` as a --config file."""
    from .config_file import dump_config
    return dump_config(parser, ns)


def config_from_args(ns: argparse.Namespace):
    """The VehicleConfig the options describe (ConfigError if they are wrong)."""
    from quadsto_sitl.mavwire.address import parse_address
    from quadsto_sitl.mavwire.signing import parse_signing_key

    from .config import VehicleConfig
    from .core import CoreConfig
    from .telemetry import Home

    core = CoreConfig(control_ms=ns.control_ms, physics_hz=ns.physics_hz, sensors=ns.sensors,
                      noise_seed=ns.seed, noise_attitude_rad=ns.noise_attitude_rad,
                      noise_rate_radps=ns.noise_rate_radps, noise_position_m=ns.noise_position_m,
                      noise_velocity_mps=ns.noise_velocity_mps,
                      initial_altitude_m=ns.initial_altitude_m,
                      initial_yaw_rad=math.radians(ns.initial_yaw_deg))
    home = Home()
    if ns.home:
        try:
            lat, lon, alt = (float(v) for v in ns.home.split(","))
        except ValueError:
            raise ConfigError(f"--home {ns.home!r}: expected LAT,LON,ALT") from None
        if not (-90 <= lat <= 90 and -180 <= lon <= 180 and math.isfinite(alt)):
            raise ConfigError(f"--home {ns.home!r}: out of range")
        home = Home(lat, lon, alt)
    key = parse_signing_key(ns.signing_key) if ns.signing_key else None  # ConfigError if bad
    if ns.zenoh_endpoint is not None and not ns.no_zenoh:
        try:
            check_zenoh_endpoint(ns.zenoh_endpoint)
        except ValueError as exc:
            raise ConfigError(str(exc)) from None
    if ns.zenoh_config is not None and not ns.no_zenoh and not os.path.isfile(ns.zenoh_config):
        raise ConfigError(f"--zenoh-config {ns.zenoh_config}: no such file")
    addr = lambda v: None if v is None else parse_address(v)  # noqa: E731
    return VehicleConfig(
        instance=ns.instance, clock=ns.clock, speed_factor=ns.speed_factor, core=core,
        airframe_path=ns.airframe, gcs_bind=addr(ns.gcs_bind), gcs_target=addr(ns.gcs_target),
        offboard_bind=addr(ns.offboard_bind), offboard_target=addr(ns.offboard_target),
        tlog_path=ns.tlog, tlog_max_mb=ns.tlog_max_mb, tlog_keep=ns.tlog_keep, signing_key=key, stats_file=ns.stats_file, force_outputs=ns.force, zenoh=not ns.no_zenoh,
        zenoh_endpoint=ns.zenoh_endpoint, zenoh_config=ns.zenoh_config,
        vehicle_name=ns.vehicle_name, disturbance_bounds_path=ns.disturbance_bounds, home=home, setpoint_timeout_s=ns.setpoint_timeout_s,
        failsafe_action=ns.failsafe, resend_s=ns.resend_s, max_steps=ns.max_steps,
        max_wall_s=ns.max_wall_s, bind_host="0.0.0.0" if ns.bind_all else "127.0.0.1",
        cpu=ns.cpu)


def main(argv: list[str] | None = None) -> int:
    as_program = argv is None
    if os.environ.get("RUST_LOG"):  # Zenoh's log to stderr: stdout carries the JSON lines
        from .zenoh_channel import route_zenoh_log_to_stderr
        route_zenoh_log_to_stderr()
    parser = build_parser()
    try:
        ns = parse_with_config(parser, argv)
        check(vars(ns), BOUNDS)
    except ConfigError as exc:
        print(f"quadsto-vehicle: {exc}", file=sys.stderr)
        return 2
    if ns.dump_config:
        sys.stdout.write(config_file_text(parser, ns))
        return 0
    if ns.cpu is not None:
        from quadsto_sitl.procs import pin_to_cpu
        try:
            pin_to_cpu(ns.cpu)  # first: the start-up (kernel loads) runs there too
        except ValueError as exc:
            print(f"quadsto-vehicle: {exc}", file=sys.stderr)
            return 2
    from quadsto_sitl import jit_target
    if as_program:
        jit_target.hold_gc()  # until every kernel is loaded, before the ready line
    try:
        jit_target.import_numpy()  # before any module imports it: without BLAS threads
        from quadsto_sitl.params import load_airframe

        from .telemetry import Home
        cfgs = [config_from_args(x) for x in split_instances(ns, Home())]
        check_addresses(cfgs)
        cfg = cfgs[0]
        airframe = load_airframe(cfg.airframe_path)
        if cfg.disturbance_bounds_path is not None:
            from quadsto_sitl.disturbances import load_bounds
            load_bounds(cfg.disturbance_bounds_path)  # fail early with a clear message
        jit_target.init()  # numba's target without SciPy up front (see jit_target)
        if ns.instances is None:
            from .runner import VehicleProcess  # after validation: imports numba kernels
            proc = VehicleProcess(cfg, airframe, out=sys.stdout)
        else:  # one process, one loop, N vehicles
            from .host import build_host
            proc = build_host(cfgs, airframe, out=sys.stdout)
        jit_target.release_gc()  # every kernel loaded: the start-up is over
    except (ConfigError, OutputError) as exc:
        print(f"quadsto-vehicle: {exc}", file=sys.stderr)
        return 2
    except OSError as exc:
        what = exc.strerror if exc.filename is None else f"{exc.filename}: {exc.strerror}"
        print(f"quadsto-vehicle: {what or exc}", file=sys.stderr)
        return 2
    try:
        return proc.run()
    except Exception as exc:  # zenoh ChannelError and the like: say it plainly
        from .zenoh_channel import ChannelError
        if isinstance(exc, ChannelError):  # the endpoint or the config: one line, no trace
            print(f"quadsto-vehicle: {exc}", file=sys.stderr)
            return 2
        traceback.print_exc(file=sys.stderr)
        print(f"quadsto-vehicle: {type(exc).__name__}: {exc}", file=sys.stderr)
        return 1


if __name__ == "__main__":
    sys.exit(main())

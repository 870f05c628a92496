"""`quadsto-vehicle --config FILE.toml`: every command-line option in a file; flags override.

Keys are the options' names with underscores (``--control-ms`` is ``control_ms``), at the top
level or in the table that groups them (TABLES; an option in no table goes at the top level).
Values have the option's type (``true``/``false`` for switches); a key that is no option, in
the wrong table or of the wrong type is an error naming the file and the key, with the closest
name. Paths are read as on the command line (relative to the working directory).
`--dump-config` prints the options in force as such a file (examples/vehicle/ ships some).
"""

from __future__ import annotations

import argparse
import math

from quadsto_sitl.cli_vocab import did_you_mean
from quadsto_sitl.errors import ConfigError
from quadsto_sitl.option_bounds import check_value
from quadsto_sitl.tomlfile import load_toml

__all__ = ["TABLES", "config_defaults", "dump_config", "options"]

TABLES: dict[str, tuple[str, ...]] = {
    "clock": ("clock", "speed_factor", "control_ms", "physics_hz", "resend_s", "max_steps",
              "max_wall_s", "cpu"),
    "vehicle": ("instance", "instances", "formation", "spacing_m", "airframe", "home", "initial_altitude_m", "initial_yaw_deg"),
    "sensors": ("sensors", "seed", "noise_attitude_rad", "noise_rate_radps", "noise_position_m",
                "noise_velocity_mps"),
    "links": ("gcs_bind", "gcs_target", "offboard_bind", "offboard_target", "bind_all",
              "signing_key"),
    "failsafe": ("setpoint_timeout_s", "failsafe"),
    "zenoh": ("no_zenoh", "zenoh_endpoint", "zenoh_config", "vehicle_name",
              "disturbance_bounds"),
    "logs": ("tlog", "tlog_max_mb", "tlog_keep", "stats_file", "force"),
}
_NOT_IN_FILE = {"help", "config", "dump_config"}


def options(parser: argparse.ArgumentParser) -> dict[str, argparse.Action]:
    """dest -> action of every option a file may set (hidden aliases and --config excluded)."""
    return {a.dest: a for a in parser._actions
            if a.option_strings and a.dest not in _NOT_IN_FILE
            and a.help is not argparse.SUPPRESS}


def _table_of(dest: str) -> str | None:
    return next((t for t, keys in TABLES.items() if dest in keys), None)


def _checked(action: argparse.Action, value, where: str):
    if isinstance(action, argparse._StoreTrueAction):
        if not isinstance(value, bool):
            raise ConfigError(f"{where} must be true or false, got {value!r}")
        return value
    if isinstance(value, bool):
        raise ConfigError(f"{where} must be {'a number' if action.type else 'text'}, got "
                          f"{str(value).lower()}")
    if action.type is int:
        if not isinstance(value, int):
            raise ConfigError(f"{where} must be an integer, got {value!r}")
    elif action.type is float:
        if not isinstance(value, (int, float)) or not math.isfinite(value):
            raise ConfigError(f"{where} must be a finite number, got {value!r}")
        value = float(value)
    elif not isinstance(value, str):
        raise ConfigError(f"{where} must be text (a string), got {value!r}")
    from .cli import BOUNDS  # (the options' floors and ceilings, beside their definitions)
    if action.dest in BOUNDS:
        check_value(action.dest, value, BOUNDS[action.dest], where)
    if action.choices is not None and value not in action.choices:
        raise ConfigError(f"{where} is {value!r}{did_you_mean(value, action.choices)}; must be "
                          f"one of {', '.join(map(str, action.choices))}")
    return value


def config_defaults(parser: argparse.ArgumentParser, path: str) -> dict:
    """{dest: value} from the TOML file at `path`, checked against the parser's options."""
    data = load_toml(path, "--config")
    opts = options(parser)
    out: dict = {}

    def put(dest, value, table):
        where = f"{path}: {'[' + table + '] ' if table else ''}{dest}"
        if dest not in opts:
            raise ConfigError(f"{path}: unknown option {dest!r}"
                              f"{' in [' + table + ']' if table else ''}"
                              f"{did_you_mean(dest, opts)}")
        home = _table_of(dest)
        if table is not None and home != table:
            raise ConfigError(f"{where}: belongs in [{home}]" if home else
                              f"{where}: belongs at the top level")
        if dest in out:
            raise ConfigError(f"{where}: given twice (top level and [{home}])")
        out[dest] = _checked(opts[dest], value, where)

    for key, value in data.items():
        if isinstance(value, dict):
            if key not in TABLES:
                raise ConfigError(f"{path}: unknown table [{key}]{did_you_mean(key, TABLES)}; "
                                  f"known: {', '.join(TABLES)}")
            for k, v in value.items():
                put(k, v, key)
        else:
            put(key, value, None)
    return out


def _toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, float)):
        return repr(v)
    return '"' + str(v).replace("\\", "\\\\").replace('"', '\\"') + '"'


def dump_config(parser: argparse.ArgumentParser, ns: argparse.Namespace) -> str:
    """The options in force as a --config file (unset ones as comments: TOML has no null)."""
    opts = options(parser)
    lines = ["# quadsto-vehicle --config FILE.toml (flags given as well override these)"]

    def emit(dest):
        a = opts[dest]
        v = getattr(ns, dest, None)
        text = (a.help or "").replace("%(default)s", str(a.default)).replace("\n", " ")
        if text:
            lines.append(f"# {text}")
        lines.append(f"{dest} = {_toml_value(v)}" if v is not None else f"# {dest} = (unset)")

    top = [d for d in opts if _table_of(d) is None]
    for dest in top:
        emit(dest)
    for table, keys in TABLES.items():
        present = [k for k in keys if k in opts]
        if present:
            lines += ["", f"[{table}]"]
            for dest in present:
                emit(dest)
    return "\n".join(lines) + "\n"

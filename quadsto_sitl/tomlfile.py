"""The one TOML file reader, import-light (tomllib only) so that a command line can read its
--config before it loads the numerics (``quadsto-vehicle --help`` stays quick)."""

from __future__ import annotations

import os
import tomllib

from .errors import ConfigError

__all__ = ["MAX_CONFIG_BYTES", "load_toml"]

MAX_CONFIG_BYTES = 16 * 1024 * 1024  # a configuration file larger than this is not one


def load_toml(path: str | os.PathLike, what: str = "") -> dict:
    """The TOML file at `path` as a dict, or ConfigError with one line naming it (`what`, e.g.
    "--config", goes before the path): missing, unreadable, not UTF-8, not TOML, or larger
    than MAX_CONFIG_BYTES (read no further: /dev/zero is not a config). Every TOML reader
    (scenarios, airframes, sweep specs, disturbance bounds, the vehicle's and the daemon's
    --config) comes through here."""
    where = f"{what} {path}" if what else str(path)
    try:
        with open(path, "rb") as fh:
            raw = fh.read(MAX_CONFIG_BYTES + 1)
    except FileNotFoundError:
        raise ConfigError(f"{where}: no such file") from None
    except IsADirectoryError:
        raise ConfigError(f"{where}: is a folder, not a file") from None
    except OSError as exc:
        raise ConfigError(f"{where}: cannot read ({exc.strerror})") from None
    if len(raw) > MAX_CONFIG_BYTES:
        raise ConfigError(f"{where}: larger than {MAX_CONFIG_BYTES // (1024 * 1024)} MiB; "
                          f"not a configuration file")
    try:
        return tomllib.loads(raw.decode("utf-8"))
    except UnicodeDecodeError as exc:  # (a ValueError, as TOMLDecodeError: caught first)
        raise ConfigError(f"{where}: not UTF-8 text (byte 0x{raw[exc.start]:02x} at offset "
                          f"{exc.start})") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{where}: not valid TOML ({exc})") from None
    except RecursionError:
        raise ConfigError(f"{where}: not valid TOML (nested too deeply)") from None

"""The library's user-facing errors, in a module with no imports, so that a command line can
catch them without loading the numerics (``quadsto-sitl --help`` stays fast)."""


class ConfigError(ValueError):
    """A configuration value or file is wrong; the message says what and where."""


class DisturbanceError(ValueError):
    """A disturbance document is rejected; the message is the reason, for a person."""


class OutputError(ValueError):
    """An output path is refused (it is an input, exists without --force, or is unusable)."""

"""Airframe parameters (the paper's Table 1 plus what a physical vehicle needs).

Parameters are frozen dataclasses loaded from TOML, so a run's physics is a value that can be
printed, compared and shipped to another process.
"""

from __future__ import annotations

import dataclasses
import math
import tomllib
from dataclasses import dataclass, fields
from importlib import resources
from pathlib import Path

import numpy as np

from .errors import ConfigError  # noqa: F401  (defined import-free for the CLIs)
from .tomlfile import MAX_CONFIG_BYTES, load_toml  # noqa: F401  (the one TOML reader)


@dataclass(frozen=True)
class Airframe:
    """Rigid-body quadrotor in '+' configuration (rotor 1 front, 2 left, 3 back, 4 right).

    Rotors 1 and 3 spin clockwise seen from above, 2 and 4 counter-clockwise (paper, sec. 2.1).
    """

    mass_kg: float = 1.4
    arm_length_m: float = 1.0
    ixx_kgm2: float = 0.0116
    iyy_kgm2: float = 0.0116
    izz_kgm2: float = 0.0232
    gravity_mps2: float = 9.81
    # Physical limits (not in the paper, which has unbounded inputs).
    max_rotor_thrust_n: float = 8.0
    yaw_moment_per_thrust_m: float = 0.05  # rotor drag torque / rotor thrust
    motor_time_constant_s: float = 0.0  # first-order rotor lag; 0 = instantaneous
    rotor_inertia_kgm2: float = 0.0  # rotor gyroscopic term; 0 = neglected

    def __post_init__(self) -> None:
        for f in fields(self):
            v = getattr(self, f.name)
            if not isinstance(v, (int, float)) or isinstance(v, bool) or not math.isfinite(v):
                raise ConfigError(f"airframe.{f.name} must be a finite number, got {v!r}")
        for name in ("mass_kg", "arm_length_m", "ixx_kgm2", "iyy_kgm2", "izz_kgm2",
                     "gravity_mps2", "max_rotor_thrust_n", "yaw_moment_per_thrust_m"):
            if getattr(self, name) <= 0:
                raise ConfigError(f"airframe.{name} must be > 0, got {getattr(self, name)!r}")
        if self.motor_time_constant_s < 0 or self.rotor_inertia_kgm2 < 0:
            raise ConfigError("airframe.motor_time_constant_s and rotor_inertia_kgm2 must be >= 0")

    # Paper's lumped coefficients (eq. 19).
    @property
    def a1(self) -> float:
        return (self.iyy_kgm2 - self.izz_kgm2) / self.ixx_kgm2

    @property
    def a2(self) -> float:
        return (self.izz_kgm2 - self.ixx_kgm2) / self.iyy_kgm2

    @property
    def a3(self) -> float:
        return (self.ixx_kgm2 - self.iyy_kgm2) / self.izz_kgm2

    @property
    def b1(self) -> float:
        return 1.0 / self.ixx_kgm2

    @property
    def b2(self) -> float:
        return 1.0 / self.iyy_kgm2

    @property
    def b3(self) -> float:
        return 1.0 / self.izz_kgm2

    @property
    def hover_thrust_n(self) -> float:
        return self.mass_kg * self.gravity_mps2

    @property
    def max_thrust_n(self) -> float:
        return 4.0 * self.max_rotor_thrust_n

    @property
    def max_torque_nm(self) -> tuple[float, float, float]:
        """Largest torque per body axis (roll, pitch, yaw) the rotors can give alone."""
        f = self.max_rotor_thrust_n
        return (self.arm_length_m * f, self.arm_length_m * f, 2.0 * self.yaw_moment_per_thrust_m * f)

    def as_array(self) -> np.ndarray:
        """Packed for compiled kernels: [m, g, a1, a2, a3, b1, b2, b3, ixx, iyy, izz, l]."""
        return np.array([self.mass_kg, self.gravity_mps2, self.a1, self.a2, self.a3,
                         self.b1, self.b2, self.b3, self.ixx_kgm2, self.iyy_kgm2,
                         self.izz_kgm2, self.arm_length_m], dtype=np.float64)


# Indices into Airframe.as_array(), for kernels.
P_M, P_G, P_A1, P_A2, P_A3, P_B1, P_B2, P_B3, P_IXX, P_IYY, P_IZZ, P_L = range(12)


def from_mapping(cls, data: dict, where: str):
    """Build a frozen dataclass from a mapping, rejecting unknown keys with a clear message."""
    known = {f.name: f for f in fields(cls)}
    unknown = sorted(set(data) - set(known))
    if unknown:
        from .cli_vocab import did_you_mean
        raise ConfigError(f"{where}: unknown key(s) {', '.join(unknown)}"
                          f"{did_you_mean(unknown[0], known)}; known: {', '.join(known)}")
    kwargs = {}
    for k, v in data.items():
        default = getattr(cls(), k) if _has_defaults(cls) else None
        if isinstance(default, float) and isinstance(v, int) and not isinstance(v, bool):
            v = float(v)
        kwargs[k] = v
    try:
        return cls(**kwargs)
    except TypeError as exc:
        raise ConfigError(f"{where}: {exc}") from None


def _has_defaults(cls) -> bool:
    return all(f.default is not dataclasses.MISSING or f.default_factory is not dataclasses.MISSING
               for f in fields(cls))


def load_airframe(path: str | Path | None = None) -> Airframe:
    """Load an airframe TOML (an `[airframe]` table or top-level keys); None = the paper's."""
    if path is None:
        text = resources.files("quadsto_sitl").joinpath("data/airframe_paper.toml").read_bytes()
        data = tomllib.loads(text.decode())
        where = "airframe_paper.toml"
    else:
        data = load_toml(path)
        where = str(path)
    data = data.get("airframe", data)
    return from_mapping(Airframe, data, where)

"""What the controller does not know: the plant apart from its model, sensor noise, and
disturbance parameters as scenario keys.

A scenario's `[airframe]` is the controller's model. `[plant]` gives the simulated plant its
own mass and inertias (absent = the model's value), a first-order motor lag and a pure delay of
the applied input; `[sensor]` adds seeded Gaussian noise to the measured channels. The defaults
change nothing: plant == model, no lag, no delay, no noise, and a scenario without these
sections runs through the paper engine exactly as before (Table 2 to every digit).

`[disturbance]` keys `amplitude`, `frequency_hz`, `phase_rad`, `bias` set that field on every
entry of the scenario's disturbance document whose type has it, so a sweep (and its replay
command) can vary a disturbance with `--set disturbance.amplitude=2.0`.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, fields, replace

from . import disturbances
from .params import Airframe, ConfigError

PLANT_AIRFRAME_KEYS = ("mass_kg", "ixx_kgm2", "iyy_kgm2", "izz_kgm2")
DISTURBANCE_FIELDS = ("amplitude", "frequency_hz", "phase_rad", "bias")
MAX_DELAY_S = 1.0


def _finite(v, where: str, *, lo: float, strict: bool) -> None:
    ok = isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)
    if not ok or (v <= lo if strict else v < lo):
        rel = ">" if strict else ">="
        raise ConfigError(f"{where} must be a finite number {rel} {lo:g}, got {v!r}")


@dataclass(frozen=True)
class PlantConfig:
    """The simulated plant where it differs from the controller's model (None = the model's)."""

    mass_kg: float | None = None
    ixx_kgm2: float | None = None
    iyy_kgm2: float | None = None
    izz_kgm2: float | None = None
    motor_time_constant_s: float = 0.0  # first-order lag on thrust and torques
    delay_s: float = 0.0  # pure delay between the controller's output and the plant

    def __post_init__(self) -> None:
        for k in PLANT_AIRFRAME_KEYS:
            v = getattr(self, k)
            if v is not None:
                _finite(v, f"plant.{k}", lo=0.0, strict=True)
        _finite(self.motor_time_constant_s, "plant.motor_time_constant_s", lo=0.0, strict=False)
        _finite(self.delay_s, "plant.delay_s", lo=0.0, strict=False)
        if self.delay_s > MAX_DELAY_S:
            raise ConfigError(f"plant.delay_s must be <= {MAX_DELAY_S:g} s, got {self.delay_s!r}")

    @property
    def is_nominal(self) -> bool:
        """True when the plant is exactly the model (the paper engine runs it unchanged)."""
        return self == PlantConfig()

    def airframe(self, model: Airframe) -> Airframe:
        """The plant's airframe: the model with this config's values put in."""
        return replace(model, **{k: float(getattr(self, k)) for k in PLANT_AIRFRAME_KEYS
                                 if getattr(self, k) is not None})

    def delay_steps(self, dt_s: float) -> int:
        """The delay in physics steps (rounded to the nearest)."""
        return int(round(self.delay_s / dt_s))


@dataclass(frozen=True)
class SensorConfig:
    """Gaussian noise on the measured channels (standard deviations), seeded per run."""

    noise_angle_rad: float = 0.0  # phi, theta, psi
    noise_position_m: float = 0.0  # x, y, z
    seed: int = 0

    def __post_init__(self) -> None:
        _finite(self.noise_angle_rad, "sensor.noise_angle_rad", lo=0.0, strict=False)
        _finite(self.noise_position_m, "sensor.noise_position_m", lo=0.0, strict=False)
        if not (isinstance(self.seed, int) and not isinstance(self.seed, bool)
                and 0 <= self.seed < 2**32):
            raise ConfigError(f"sensor.seed must be an integer in [0, 2**32), got {self.seed!r}")

    @property
    def is_off(self) -> bool:
        return self.noise_angle_rad == 0.0 and self.noise_position_m == 0.0


def _from(cls, data: dict, section: str):
    known = [f.name for f in fields(cls)]
    unknown = sorted(set(data) - set(known))
    if unknown:
        raise ConfigError(f"unknown key(s) in [{section}]: {', '.join(unknown)}; "
                          f"known: {', '.join(known)}")
    kw = {k: (float(v) if isinstance(v, int) and not isinstance(v, bool) and k != "seed" else v)
          for k, v in data.items()}
    return cls(**kw)


def plant_from_mapping(data: dict) -> PlantConfig:
    return _from(PlantConfig, data, "plant")


def sensor_from_mapping(data: dict) -> SensorConfig:
    return _from(SensorConfig, data, "sensor")


def override_disturbance(dset: disturbances.DisturbanceSet, values: dict,
                         where: str = "disturbance") -> disturbances.DisturbanceSet:
    """`dset` with each field in `values` set on every entry that has it, validated again."""
    if not values:
        return dset
    doc = dset.to_document()
    for key, v in values.items():
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            raise ConfigError(f"{where}.{key} must be a number, got {v!r}")
        hits = [e for e in doc["disturbances"] if key in e]
        if not hits:
            raise ConfigError(f"{where}.{key}: the scenario's disturbance document has no entry "
                              f"with {key!r} (set disturbance.file first)")
        for e in hits:
            e[key] = float(v)
    try:
        return disturbances.parse_mapping(doc)
    except disturbances.DisturbanceError as exc:
        raise ConfigError(f"{where}: {exc}") from None


def resolved(plant: PlantConfig, sensor: SensorConfig) -> dict:
    """Plain data for a scenario's resolved() view."""
    return {"plant": asdict(plant), "sensor": asdict(sensor)}

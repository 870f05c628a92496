"""Scenario configuration: TOML files, `--set section.key=value` overrides, validation.

A scenario names everything an offline run needs (integrator, step, controller and observer
gains, trajectory, disturbance document, airframe), so a run is reproducible from its file.
The paper's cases ship as data/scenarios/{case1,case2,case3,stc}.toml.
"""

from __future__ import annotations

import copy
import dataclasses
import math
import tomllib
from dataclasses import asdict, dataclass, field
from importlib import resources
from pathlib import Path

import numpy as np

from . import disturbances, uncertainty
from .cli_vocab import did_you_mean
from .compensation import CompensationConfig, config_of as compensation_config_of
from .controllers import CONTROLLERS, BsmcGains, StcGains, gains_table
from .engine import INTEGRATORS, RunResult, run_logged
from .observer import KINDS as OBSERVER_KINDS
from .params import Airframe, ConfigError, from_mapping, load_airframe, load_toml
from .rigidbody import pack_params
from .trajectories import Trajectory

BUILTIN = ("case1", "case2", "case3", "stc")
SECTIONS = ("scenario", "sim", "controller", "observer", "trajectory", "disturbance", "airframe",
            "plant", "sensor")


@dataclass(frozen=True)
class SimConfig:
    dt: float = 1e-4
    duration_s: float = 15.0
    integrator: str = "euler"
    control_every: int = 1  # controller period in physics steps (zero-order hold)
    float32_measurements: bool = False  # round measurements as MAVLink's float fields do
    log_every: int = 10  # decimation of the logged trajectories

    def __post_init__(self) -> None:
        if not (isinstance(self.dt, float) and math.isfinite(self.dt) and 0 < self.dt <= 0.1):
            raise ConfigError(f"sim.dt must be a number in (0, 0.1] s, got {self.dt!r}")
        if not (isinstance(self.duration_s, float) and math.isfinite(self.duration_s)
                and 0 < self.duration_s <= 3600):
            raise ConfigError(f"sim.duration_s must be in (0, 3600] s, got {self.duration_s!r}")
        if self.integrator not in INTEGRATORS:
            raise ConfigError(f"sim.integrator must be one of {', '.join(INTEGRATORS)}, "
                              f"got {self.integrator!r}")
        for k in ("control_every", "log_every"):
            v = getattr(self, k)
            if not (isinstance(v, int) and not isinstance(v, bool) and 1 <= v <= 100000):
                raise ConfigError(f"sim.{k} must be an integer >= 1, got {v!r}")
        if not isinstance(self.float32_measurements, bool):
            raise ConfigError("sim.float32_measurements must be true or false")

    @property
    def n_steps(self) -> int:
        return int(round(self.duration_s / self.dt))


@dataclass(frozen=True)
class ControllerConfig:
    kind: str = "bsmc"
    kappa1: float = 1.0
    rho1: float = 1.0
    gamma1: float = 1.0
    stc_c: float = 1.0
    stc_k1: float = 1.5
    stc_k2: float = 1.1
    # Active disturbance compensation (quadsto_sitl/compensation.py): none | sto | eso.
    compensation: str = "none"
    compensation_bound: float | tuple = 5.0
    compensation_divergence: float = 50.0
    compensation_filter_s: float = 0.005
    eso_lipschitz: float = 30.0
    compensation_gate: float = 1e-3
    compensation_gate_s: float = 0.2

    def __post_init__(self) -> None:
        if self.kind not in CONTROLLERS:
            raise ConfigError(f"controller.kind must be one of {', '.join(CONTROLLERS)}, "
                              f"got {self.kind!r}")
        BsmcGains(self.kappa1, self.rho1, self.gamma1)
        StcGains(self.stc_c, self.stc_k1, self.stc_k2)
        self.compensation_config()

    def compensation_config(self) -> CompensationConfig:
        return compensation_config_of(self, "controller")

    def gains(self) -> np.ndarray:
        """(6, 3) per-channel gains in the order the compiled laws take them."""
        row = (BsmcGains(self.kappa1, self.rho1, self.gamma1) if self.kind == "bsmc"
               else StcGains(self.stc_c, self.stc_k1, self.stc_k2))
        return gains_table([row] * 6)


def _six(v, where: str) -> np.ndarray:
    if isinstance(v, bool):
        raise ConfigError(f"{where} must be a number or a list of six numbers, got {v!r}")
    if isinstance(v, (int, float)):
        arr = np.full(6, float(v))
    elif isinstance(v, (list, tuple)) and len(v) == 6 and all(
            isinstance(x, (int, float)) and not isinstance(x, bool) for x in v):
        arr = np.array(v, dtype=np.float64)
    else:
        raise ConfigError(f"{where} must be a number or a list of six numbers, got {v!r}")
    if not np.all(np.isfinite(arr)):
        raise ConfigError(f"{where} must be finite, got {v!r}")
    return arr


@dataclass(frozen=True)
class ObserverConfig:
    enabled: bool = False
    kind: str = "explicit"
    lam: float | tuple = 16.0
    alpha: float | tuple = 8.0
    initial_offset_position: float | tuple = 0.0
    initial_offset_velocity: float | tuple = 0.0

    def __post_init__(self) -> None:
        if not isinstance(self.enabled, bool):
            raise ConfigError("observer.enabled must be true or false")
        if self.kind not in OBSERVER_KINDS:
            raise ConfigError(f"observer.kind must be one of {', '.join(OBSERVER_KINDS)}, "
                              f"got {self.kind!r}")
        for k in ("lam", "alpha"):
            if np.any(_six(getattr(self, k), f"observer.{k}") < 0):
                raise ConfigError(f"observer.{k} must be >= 0")
        _six(self.initial_offset_position, "observer.initial_offset_position")
        _six(self.initial_offset_velocity, "observer.initial_offset_velocity")

    def arrays(self):
        return (_six(self.lam, "lam"), _six(self.alpha, "alpha"),
                _six(self.initial_offset_position, "p"), _six(self.initial_offset_velocity, "v"))


@dataclass(frozen=True)
class Scenario:
    name: str
    description: str
    sim: SimConfig
    controller: ControllerConfig
    observer: ObserverConfig
    trajectory: Trajectory
    airframe: Airframe
    disturbance: disturbances.DisturbanceSet
    disturbance_file: str | None = None
    plant: uncertainty.PlantConfig = uncertainty.PlantConfig()
    sensor: uncertainty.SensorConfig = uncertainty.SensorConfig()

    def resolved(self) -> dict:
        """The whole configuration as plain data (what --json prints)."""
        d = {"name": self.name, "description": self.description, "sim": asdict(self.sim),
             "controller": asdict(self.controller), "observer": asdict(self.observer),
             "trajectory": asdict(self.trajectory), "airframe": asdict(self.airframe),
             "disturbance": {"file": self.disturbance_file,
                             "document": self.disturbance.to_document()},
             **uncertainty.resolved(self.plant, self.sensor)}
        d["trajectory"]["center_m"] = list(d["trajectory"]["center_m"])
        return d


def parse_override(text: str) -> tuple[str, str, object]:
    """'section.key=value' -> (section, key, value); value read as a TOML literal, else a string."""
    if "=" not in text:
        raise ConfigError(f"--set {text!r}: expected section.key=value")
    path, raw = text.split("=", 1)
    parts = path.strip().split(".")
    if len(parts) != 2 or not all(parts):
        raise ConfigError(f"--set {text!r}: the key must be section.key (e.g. sim.dt)")
    section, key = parts
    if section not in SECTIONS:
        raise ConfigError(f"--set {text!r}: unknown section {section!r}; known: {', '.join(SECTIONS)}")
    try:
        value = tomllib.loads(f"v = {raw.strip()}")["v"]
    except tomllib.TOMLDecodeError:
        value = raw.strip()
    return section, key, value


def _builtin_path(name: str) -> Path:
    return Path(str(resources.files("quadsto_sitl").joinpath(f"data/scenarios/{name}.toml")))


def load_scenario(spec: str, overrides: list[str] = (), disturbance_file: str | None = None) -> Scenario:
    """Load a built-in scenario (case1|case2|case3|stc) or a TOML file, apply overrides."""
    if spec in BUILTIN:
        path = _builtin_path(spec)
    elif spec.endswith(".toml") or Path(spec).exists():
        path = Path(spec)
    else:
        raise ConfigError(f"unknown scenario {spec!r}: use one of {', '.join(BUILTIN)} or a .toml file")
    data = copy.deepcopy(load_toml(path))
    unknown = sorted(set(data) - set(SECTIONS))
    if unknown:
        raise ConfigError(f"{path}: unknown section(s) {', '.join(unknown)}; known: {', '.join(SECTIONS)}")
    for ov in overrides:
        section, key, value = parse_override(ov)
        known = _section_keys(section)
        if known is not None and key not in known:
            raise ConfigError(f"--set {ov!r}: unknown key(s) {key} in [{section}]"
                              f"{did_you_mean(key, known)}; known: {', '.join(known)}")
        data.setdefault(section, {})[key] = value
    return build_scenario(data, base_dir=path.parent, where=str(path),
                          disturbance_file=disturbance_file)


def _section_keys(section: str) -> tuple[str, ...] | None:
    """The keys a --set may name in `section` (None: the section's own loader checks them)."""
    cls = {"sim": SimConfig, "controller": ControllerConfig, "observer": ObserverConfig,
           "trajectory": Trajectory, "airframe": Airframe}.get(section)
    if cls is None:
        return None
    names = tuple(f.name for f in dataclasses.fields(cls))
    return names + ("file",) if section == "airframe" else names


def _floatify(cls, data: dict) -> dict:
    """TOML writes 1 for 1.0: accept integers where a float field is declared."""
    out = dict(data)
    for k, v in data.items():
        f = cls.__dataclass_fields__.get(k)
        if f is not None and f.type in ("float", float) and isinstance(v, int) and not isinstance(v, bool):
            out[k] = float(v)
    return out


def build_scenario(data: dict, base_dir: Path = Path("."), where: str = "scenario",
                   disturbance_file: str | None = None) -> Scenario:
    meta = data.get("scenario", {})
    unknown = sorted(set(meta) - {"name", "description"})
    if unknown:
        raise ConfigError(f"{where}: unknown key(s) in [scenario]: {', '.join(unknown)}")
    sim = from_mapping(SimConfig, _floatify(SimConfig, data.get("sim", {})), f"{where} [sim]")
    ctrl = from_mapping(ControllerConfig, _floatify(ControllerConfig, data.get("controller", {})),
                        f"{where} [controller]")
    obs = from_mapping(ObserverConfig, data.get("observer", {}), f"{where} [observer]")
    traj_d = dict(data.get("trajectory", {}))
    if "center_m" in traj_d:
        traj_d["center_m"] = tuple(float(v) for v in traj_d["center_m"])
    try:
        traj = from_mapping(Trajectory, _floatify(Trajectory, traj_d), f"{where} [trajectory]")
    except ValueError as exc:
        raise ConfigError(str(exc)) from None
    air_d = dict(data.get("airframe", {}))
    air_file = air_d.pop("file", None)
    base = load_airframe(base_dir / air_file if air_file else None)
    airframe = from_mapping(Airframe, {**asdict(base), **_floatify(Airframe, air_d)}, f"{where} [airframe]")
    dist_d = dict(data.get("disturbance", {}))
    unknown = sorted(set(dist_d) - {"file", *uncertainty.DISTURBANCE_FIELDS})
    if unknown:
        raise ConfigError(f"{where}: unknown key(s) in [disturbance]: {', '.join(unknown)}; "
                          f"known: file, {', '.join(uncertainty.DISTURBANCE_FIELDS)}")
    dfile = disturbance_file or (str(base_dir / dist_d["file"]) if dist_d.get("file") else None)
    dset = disturbances.EMPTY
    if dfile:
        try:
            dset = disturbances.load_document_file(dfile).resolved(0.0)
        except disturbances.DisturbanceError as exc:
            raise ConfigError(f"disturbance file {dfile}: {exc}") from None
    dset = uncertainty.override_disturbance(
        dset, {k: v for k, v in dist_d.items() if k in uncertainty.DISTURBANCE_FIELDS})
    plant = uncertainty.plant_from_mapping(data.get("plant", {}))
    sensor = uncertainty.sensor_from_mapping(data.get("sensor", {}))
    return Scenario(meta.get("name", Path(where).stem), meta.get("description", ""), sim, ctrl,
                    obs, traj, airframe, dset, dfile, plant, sensor)


def loop_args(sc: Scenario) -> tuple:
    """engine.run_loop's arguments up to (not including) settle_s, for this scenario."""
    lam, alpha, off_p, off_v = sc.observer.arrays()
    plant_air = sc.plant.airframe(sc.airframe)
    s = sc.sensor
    noise = np.array([s.noise_angle_rad] * 3 + [s.noise_position_m] * 3, dtype=np.float64)
    c = np.ascontiguousarray
    return (int(sc.sim.n_steps), float(sc.sim.dt), int(sc.sim.control_every),
            int(INTEGRATORS[sc.sim.integrator]), sc.airframe.as_array(), plant_air.as_array(),
            pack_params(plant_air), int(sc.trajectory.code), c(sc.trajectory.as_array(), np.float64),
            int(CONTROLLERS[sc.controller.kind]), c(sc.controller.gains(), np.float64),
            bool(sc.observer.enabled), int(OBSERVER_KINDS[sc.observer.kind]), lam, alpha, off_p,
            off_v, c(sc.disturbance.table, np.float64), bool(sc.sim.float32_measurements),
            np.zeros(12), c(sc.controller.compensation_config().packed(), np.float64),
            float(sc.plant.motor_time_constant_s), sc.plant.delay_steps(sc.sim.dt),
            noise, int(s.seed))


def run_scenario(sc: Scenario, settle_s: float = 5.0, diverge_bound: float = math.inf) -> RunResult:
    """Run one scenario with the compiled offline engine (rms_settled over t >= settle_s).

    The run stops early at an |error| above diverge_bound or a non-finite one.
    """
    if not (isinstance(settle_s, (int, float)) and math.isfinite(settle_s) and settle_s >= 0):
        raise ConfigError(f"settle_s must be a finite number >= 0, got {settle_s!r}")
    return run_logged(loop_args(sc), settle_s, diverge_bound, sc.sim.log_every)

"""From a spec to the list of runs: grid points, random draws, seeds and `--set` overrides.

Run i is grid point i mod G (grids in key order, the last fastest) of sample s = i div G. Each
sample's random draws and seed come from numpy's SeedSequence([sweep seed, s]), so the values of
run i depend only on the spec and i, and the runs of one sample that differ only in their grid
values share every draw: a grid over `controller.kind` compares the controllers on the same
plants and disturbances (paired). Relative values are nominal * (1 + draw), the nominal read from
the base scenario with [set] applied.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..params import ConfigError
from ..scenario import Scenario, load_scenario
from ..uncertainty import DISTURBANCE_FIELDS, PLANT_AIRFRAME_KEYS
from .spec import SweepSpec, Vary, override


@dataclass(frozen=True)
class RunPlan:
    run: int
    sample: int
    seed: int
    values: tuple      # (key, value) per varied key, in key order
    overrides: tuple   # the spec's [set] then the run's own, as --set takes them


def nominal(sc: Scenario, key: str):
    """The value of `section.key` in a built scenario (plant keys default to the model's)."""
    section, name = key.split(".")
    if section == "plant" and name in PLANT_AIRFRAME_KEYS and getattr(sc.plant, name) is None:
        return getattr(sc.airframe, name)
    if section == "disturbance":
        if name not in DISTURBANCE_FIELDS:
            raise ConfigError(f"vary {key!r}: disturbance keys are {', '.join(DISTURBANCE_FIELDS)}")
        vals = {e.get(name) for e in sc.disturbance.to_document()["disturbances"] if name in e}
        if len(vals) != 1:
            raise ConfigError(f"vary {key!r}: the base disturbance has {len(vals)} different "
                              f"{name} values; a relative value needs exactly one")
        return vals.pop()
    obj = getattr(sc, section)
    if not hasattr(obj, name):
        raise ConfigError(f"vary {key!r}: [{section}] has no key {name!r}")
    return getattr(obj, name)


def _draw(v: Vary, rng: np.random.Generator) -> float:
    if v.dist == "uniform":
        return float(rng.uniform(v.low, v.high))
    if v.dist == "log-uniform":
        return float(math.exp(rng.uniform(math.log(v.low), math.log(v.high))))
    x = float(rng.normal(v.mean, v.std))
    return min(max(x, v.clip[0]), v.clip[1]) if v.clip else x


def _seed_sequence(spec: SweepSpec, sample: int) -> np.random.SeedSequence:
    return np.random.SeedSequence([spec.seed, sample])


def plan(spec: SweepSpec) -> list[RunPlan]:
    """Every run of the sweep, in run order (validates the nominal values it needs)."""
    base = load_scenario(spec.base, list(spec.fixed))
    nominals = {}
    for v in spec.vary:
        if v.relative:
            nom = nominal(base, v.key)
            if isinstance(nom, bool) or not isinstance(nom, (int, float)):
                raise ConfigError(f"vary {v.key!r}: relative needs a numeric nominal, got {nom!r}")
            nominals[v.key] = float(nom)
    keys = {v.key for v in spec.vary} | {o.split("=", 1)[0] for o in spec.fixed}
    noisy = (not base.sensor.is_off) or any(k.startswith("sensor.noise") for k in keys)
    seed_override = noisy and "sensor.seed" not in keys
    dims = spec.grid_dims
    g_size = spec.grid_size
    out = []
    for i in range(spec.runs):
        sample, g = divmod(i, g_size)
        ss = _seed_sequence(spec, sample)
        rng = np.random.default_rng(ss)
        seed = int(ss.generate_state(1, np.uint32)[0])
        grid_vals = {}
        for v in reversed(dims):
            g, j = divmod(g, len(v.grid))
            grid_vals[v.key] = v.grid[j]
        values = []
        for v in spec.vary:
            x = grid_vals[v.key] if v.is_grid else _draw(v, rng)
            if v.relative:
                x = nominals[v.key] * (1.0 + x)
            values.append((v.key, x))
        ovs = list(spec.fixed) + [override(k, x) for k, x in values]
        if seed_override:
            ovs.append(override("sensor.seed", seed))
        out.append(RunPlan(i, sample, seed, tuple(values), tuple(ovs)))
    return out


def validate(spec: SweepSpec, runs: list[RunPlan]) -> None:
    """Build every run's scenario once, so a bad value fails before anything is written."""
    for p in runs:
        try:
            load_scenario(spec.base, list(p.overrides))
        except ConfigError as exc:
            vals = ", ".join(f"{k}={x!r}" for k, x in p.values)
            raise ConfigError(f"run {p.run} ({vals}): {exc}") from None

"""From a spec and a run index to that run: grid point, random draws, seed, `--set` overrides.

Run i is grid point i mod G (grids in key order, the last fastest) of sample s = i div G. Each
sample's random draws and seed come from numpy's SeedSequence([sweep seed, s]), so the values of
run i depend only on the spec and i, and the runs of one sample that differ only in their grid
values share every draw: a grid over `controller.kind` compares the controllers on the same
plants and disturbances (paired). Relative values are nominal * (1 + draw), the nominal read from
the base scenario with [set] applied.
"""

from __future__ import annotations

import math
from collections.abc import Iterator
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


class Planner:
    """Run i's plan from the spec and i alone, in O(varied keys): the sweep never holds its run
    list (a chunk plans its own runs when it is cut). Building one checks the nominal values
    the relative keys need."""

    def __init__(self, spec: SweepSpec) -> None:
        self.spec = spec
        base = load_scenario(spec.base, list(spec.fixed))
        self.nominals: dict[str, float] = {}
        for v in spec.vary:
            if v.relative:
                nom = nominal(base, v.key)
                if isinstance(nom, bool) or not isinstance(nom, (int, float)):
                    raise ConfigError(f"vary {v.key!r}: relative needs a numeric nominal, got {nom!r}")
                self.nominals[v.key] = float(nom)
        keys = {v.key for v in spec.vary} | {o.split("=", 1)[0] for o in spec.fixed}
        noisy = (not base.sensor.is_off) or any(k.startswith("sensor.noise") for k in keys)
        self.seed_override = noisy and "sensor.seed" not in keys
        self.dims = spec.grid_dims
        self.grid_size = spec.grid_size

    def run(self, i: int, draws: dict | None = None) -> RunPlan:
        """Run i (0 <= i < spec.runs); `draws` replaces random draws by key (validation)."""
        spec = self.spec
        if not 0 <= i < spec.runs:
            raise IndexError(f"run {i} is not in 0..{spec.runs - 1}")
        sample, g = divmod(i, self.grid_size)
        ss = _seed_sequence(spec, sample)
        rng = np.random.default_rng(ss)
        seed = int(ss.generate_state(1, np.uint32)[0])
        grid_vals = {}
        for v in reversed(self.dims):
            g, j = divmod(g, len(v.grid))
            grid_vals[v.key] = v.grid[j]
        values = []
        for v in spec.vary:
            x = grid_vals[v.key] if v.is_grid else _draw(v, rng)
            if draws and v.key in draws:
                x = draws[v.key]
            if v.relative:
                x = self.nominals[v.key] * (1.0 + x)
            values.append((v.key, x))
        ovs = list(spec.fixed) + [override(k, x) for k, x in values]
        if self.seed_override:
            ovs.append(override("sensor.seed", seed))
        return RunPlan(i, sample, seed, tuple(values), tuple(ovs))

    def runs(self, lo: int, hi: int) -> Iterator[RunPlan]:
        for i in range(lo, min(hi, self.spec.runs)):
            yield self.run(i)


def plan(spec: SweepSpec, lo: int = 0, hi: int | None = None) -> list[RunPlan]:
    """Runs lo..hi-1 of the sweep (all of them by default: for small sweeps and tests)."""
    return list(Planner(spec).runs(lo, spec.runs if hi is None else hi))


def check_run(spec: SweepSpec, p: RunPlan) -> None:
    """Build run p's scenario (ConfigError naming the run and its values if it is wrong)."""
    try:
        load_scenario(spec.base, list(p.overrides))
    except ConfigError as exc:
        vals = ", ".join(f"{k}={x!r}" for k, x in p.values)
        raise ConfigError(f"run {p.run} ({vals}): {exc}") from None


FIRST_RUNS_CHECKED = 16
GRID_VALUES_CHECKED = 32  # per grid dimension: all of a short grid, else spread over it, ends kept


def _extremes(v: Vary) -> tuple:
    """The draws a distribution can reach at its ends (none for an unclipped normal)."""
    if v.dist in ("uniform", "log-uniform"):
        return (v.low, v.high)
    return v.clip or ()


def _spread(n: int, k: int) -> list[int]:
    """Up to k indices of 0..n-1, evenly spread, both ends included."""
    if n <= k:
        return list(range(n))
    return sorted({round(i * (n - 1) / (k - 1)) for i in range(k)})


def validate(spec: SweepSpec, planner: Planner | None = None) -> Planner:
    """Fail before anything is written on what is likely wrong, in O(varied keys), not O(runs):
    the first runs, up to GRID_VALUES_CHECKED values of each grid dimension and each
    distribution's ends, each built as a scenario. Anything else (a value deep in a long grid,
    an unclipped normal's tail) is caught by the worker that runs it: one line naming the run,
    the chunks done kept."""
    planner = planner or Planner(spec)
    for i in range(min(spec.runs, FIRST_RUNS_CHECKED)):
        check_run(spec, planner.run(i))
    for d, v in enumerate(planner.dims):  # run 0 with one grid value changed: sum, not product
        stride = 1
        for w in planner.dims[d + 1:]:
            stride *= len(w.grid)
        for j in _spread(len(v.grid), GRID_VALUES_CHECKED):
            if j * stride >= FIRST_RUNS_CHECKED:
                check_run(spec, planner.run(j * stride))
    for v in spec.vary:
        for x in _extremes(v):
            check_run(spec, planner.run(0, {v.key: x}))
    return planner

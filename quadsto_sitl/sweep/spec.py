"""The sweep specification (SPEC.toml): parsing, validation, and its hash.

    [sweep]
    base = "case3"              # case1|case2|case3|stc or a scenario file (relative to the spec)
    engine = "paper"            # paper: the fully actuated model; cascade: the rigid body
    runs = 400                  # a multiple of the number of grid points
    seed = 1
    chunk_runs = 0              # runs per task; 0 = automatic, else 1..10000
    max_runs = 10000000         # the guard: more runs than this is refused (raise it here or
                                # with --max-runs)
    settle_s = 5.0              # settled metrics over t >= settle_s
    diverge_abs_error = 10.0    # |error| (rad or m) above which a run is stopped as diverged

    [set]                       # fixed overrides of the base, as `simulate --set`
    "observer.kind" = "implicit"

    [vary."plant.mass_kg"]      # any scenario key: a distribution ...
    dist = "uniform"            # uniform (low, high) | normal (mean, std[, clip]) | log-uniform (low, high)
    low = -0.5
    high = 0.5
    relative = true             # value = nominal * (1 + draw)

    [vary."controller.kind"]    # ... or a grid (grids form a full factorial)
    grid = ["bsmc", "stc"]

    [success]                   # every criterion must hold, and the run must not diverge
    position_rms_settled_m = { max = 0.05 }

Every error is a ConfigError with a one-line message naming the key.
"""

from __future__ import annotations

import hashlib
import math
from dataclasses import dataclass, field
from pathlib import Path

from ..jsonout import dumps
from ..params import ConfigError, load_toml
from ..scenario import BUILTIN, SECTIONS, load_scenario, parse_override

ENGINES = ("paper", "cascade")
DISTS = ("uniform", "normal", "log-uniform")
STATES = ("phi", "theta", "psi", "x", "y", "z")
PER_STATE = ("ise", "iae", "rms", "rms_settled", "max_abs_err")
METRICS = tuple(f"{p}_{s}" for p in PER_STATE for s in STATES) + (
    "rms_settled_max", "position_rms_settled_m", "saturation_frac", "steps")
_SWEEP_KEYS = ("name", "description", "base", "engine", "runs", "seed", "chunk_runs", "settle_s",
               "diverge_abs_error", "max_runs")
_TOP = ("sweep", "set", "vary", "success")
_VARY_KEYS = {"dist", "low", "high", "mean", "std", "clip", "relative", "grid"}
SPEC_VERSION = 1
MAX_RUNS = 10_000_000       # default guard: a sweep plans, runs and stores in O(chunk) memory,
                            # but more runs than this is more likely a typo than a plan
MAX_CHUNK_RUNS = 10_000     # a chunk's runs are held (and pickled) whole: bounded


@dataclass(frozen=True)
class Vary:
    """One varied scenario key: a grid (values) or a distribution (dist and its numbers)."""

    key: str
    grid: tuple = ()
    dist: str = ""
    low: float = 0.0
    high: float = 0.0
    mean: float = 0.0
    std: float = 0.0
    clip: tuple | None = None
    relative: bool = False

    @property
    def is_grid(self) -> bool:
        return bool(self.grid)


@dataclass(frozen=True)
class Criterion:
    metric: str
    max: float | None = None
    min: float | None = None

    def holds(self, value: float) -> bool:
        if not math.isfinite(value):
            return False
        return (self.max is None or value <= self.max) and (self.min is None or value >= self.min)

    def text(self) -> str:
        parts = ([f"<= {self.max:g}"] if self.max is not None else []) + \
                ([f">= {self.min:g}"] if self.min is not None else [])
        return f"{self.metric} {' and '.join(parts)}"


@dataclass(frozen=True)
class SweepSpec:
    path: str
    name: str
    description: str
    base: str                   # a built-in name or an absolute scenario path
    engine: str
    runs: int
    seed: int
    chunk_runs: int
    settle_s: float
    diverge_abs_error: float
    fixed: tuple                # ("section.key=value", ...) as --set takes them
    vary: tuple                 # Vary, sorted by key
    criteria: tuple             # Criterion
    base_data: dict = field(compare=False, repr=False, default_factory=dict)

    @property
    def grid_dims(self) -> tuple:
        return tuple(v for v in self.vary if v.is_grid)

    @property
    def grid_size(self) -> int:
        n = 1
        for v in self.grid_dims:
            n *= len(v.grid)
        return n

    def to_dict(self) -> dict:
        """Canonical plain data (what the hash covers, with the resolved base scenario)."""
        return {"version": SPEC_VERSION, "name": self.name, "base": self.base,
                "engine": self.engine, "runs": self.runs, "seed": self.seed,
                "chunk_runs": self.chunk_runs, "settle_s": self.settle_s,
                "diverge_abs_error": self.diverge_abs_error, "set": list(self.fixed),
                "vary": [{k: (list(v) if isinstance(v, tuple) else v)
                          for k, v in vars(x).items()} for x in self.vary],
                "success": [vars(c) for c in self.criteria]}

    def spec_hash(self) -> str:
        base = load_scenario(self.base, list(self.fixed)).resolved()
        blob = dumps({"spec": self.to_dict(), "base": base}, sort_keys=True, default=str)
        return hashlib.sha256(blob.encode()).hexdigest()


def _num(v, where: str) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        raise ConfigError(f"{where} must be a finite number, got {v!r}")
    return float(v)


def _int(v, where: str, lo: int) -> int:
    if isinstance(v, bool) or not isinstance(v, int) or v < lo:
        raise ConfigError(f"{where} must be an integer >= {lo}, got {v!r}")
    return v


def check_chunk_runs(v, where: str, auto: bool = False) -> int:
    """Runs per chunk: 1..MAX_CHUNK_RUNS (0 = automatic where `auto`)."""
    lo = 0 if auto else 1
    if isinstance(v, bool) or not isinstance(v, int) or not lo <= v <= MAX_CHUNK_RUNS:
        raise ConfigError(f"{where} must be an integer in {lo}..{MAX_CHUNK_RUNS}"
                          f"{' (0 = automatic)' if auto else ''}, got {v!r}")
    return v


def _literal(v) -> str:
    """A TOML literal for --set (floats by repr, which round-trips)."""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        return repr(v)
    if isinstance(v, int):
        return str(v)
    if isinstance(v, str):
        return dumps(v)  # a TOML basic string is a JSON string
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_literal(x) for x in v) + "]"
    raise ConfigError(f"cannot write {v!r} as a --set value")


def override(key: str, value) -> str:
    return f"{key}={_literal(value)}"


def _check_key(key: str, where: str) -> None:
    parts = key.split(".")
    if len(parts) != 2 or not all(parts):
        raise ConfigError(f"{where}: key {key!r} must be section.key (e.g. plant.mass_kg)")
    if parts[0] not in SECTIONS or parts[0] == "scenario":
        raise ConfigError(f"{where}: unknown section in {key!r}; known: "
                          f"{', '.join(s for s in SECTIONS if s != 'scenario')}")


def _parse_vary(key: str, d, where: str) -> Vary:
    w = f"{where} [vary.\"{key}\"]"
    if not isinstance(d, dict):
        raise ConfigError(f"{w} must be a table")
    _check_key(key, w)
    unknown = sorted(set(d) - _VARY_KEYS)
    if unknown:
        raise ConfigError(f"{w}: unknown key(s) {', '.join(unknown)}; known: {', '.join(sorted(_VARY_KEYS))}")
    relative = d.get("relative", False)
    if not isinstance(relative, bool):
        raise ConfigError(f"{w}: relative must be true or false")
    if "grid" in d:
        g = d["grid"]
        if set(d) - {"grid", "relative"}:
            raise ConfigError(f"{w}: a grid takes only grid and relative")
        if not isinstance(g, list) or not g:
            raise ConfigError(f"{w}: grid must be a non-empty list of values")
        if relative:
            g = [_num(v, f"{w} grid value") for v in g]
        if len(set(map(_literal, g))) != len(g):
            raise ConfigError(f"{w}: grid has repeated values")
        return Vary(key, grid=tuple(g), relative=relative)
    dist = d.get("dist")
    if dist not in DISTS:
        raise ConfigError(f"{w}: dist must be one of {', '.join(DISTS)} (or give a grid), got {dist!r}")
    need = ("mean", "std") if dist == "normal" else ("low", "high")
    allowed = set(need) | {"dist", "relative"} | ({"clip"} if dist == "normal" else set())
    extra = sorted(set(d) - allowed)
    if extra:
        raise ConfigError(f"{w}: {dist} takes {', '.join(sorted(allowed - {'dist', 'relative'}))}, "
                          f"not {', '.join(extra)}")
    missing = [k for k in need if k not in d]
    if missing:
        raise ConfigError(f"{w}: {dist} needs {', '.join(missing)}")
    vals = {k: _num(d[k], f"{w} {k}") for k in need}
    if dist == "normal":
        if vals["std"] < 0:
            raise ConfigError(f"{w}: std must be >= 0, got {vals['std']!r}")
        clip = d.get("clip")
        if clip is not None:
            if not isinstance(clip, list) or len(clip) != 2:
                raise ConfigError(f"{w}: clip must be [low, high]")
            clip = (_num(clip[0], f"{w} clip"), _num(clip[1], f"{w} clip"))
            if clip[0] > clip[1]:
                raise ConfigError(f"{w}: clip low {clip[0]:g} > high {clip[1]:g}")
        return Vary(key, dist=dist, mean=vals["mean"], std=vals["std"], clip=clip, relative=relative)
    if vals["low"] > vals["high"]:
        raise ConfigError(f"{w}: low {vals['low']:g} > high {vals['high']:g}")
    if dist == "log-uniform" and vals["low"] <= 0:
        raise ConfigError(f"{w}: log-uniform needs low > 0, got {vals['low']:g}")
    return Vary(key, dist=dist, low=vals["low"], high=vals["high"], relative=relative)


def _parse_criteria(d, where: str) -> tuple:
    if not isinstance(d, dict):
        raise ConfigError(f"{where} [success] must be a table")
    out = []
    for metric, c in sorted(d.items()):
        if metric not in METRICS:
            raise ConfigError(f"{where} [success]: unknown metric {metric!r}; known: {', '.join(METRICS)}")
        if not isinstance(c, dict) or not c or set(c) - {"max", "min"}:
            raise ConfigError(f"{where} [success].{metric} must be a table with max and/or min")
        lo = _num(c["min"], f"{where} [success].{metric}.min") if "min" in c else None
        hi = _num(c["max"], f"{where} [success].{metric}.max") if "max" in c else None
        if lo is not None and hi is not None and lo > hi:
            raise ConfigError(f"{where} [success].{metric}: min {lo:g} > max {hi:g}")
        out.append(Criterion(metric, hi, lo))
    return tuple(out)


def load_spec(path: str | Path, max_runs: int | None = None) -> SweepSpec:
    """Read and validate SPEC.toml; the base scenario is loaded (with [set]) to check it.
    `max_runs` (--max-runs) replaces the spec's own max_runs guard (default MAX_RUNS)."""
    path = Path(path)
    data = load_toml(path)
    where = str(path)
    unknown = sorted(set(data) - set(_TOP))
    if unknown:
        raise ConfigError(f"{where}: unknown table(s) {', '.join(unknown)}; known: {', '.join(_TOP)}")
    sw = data.get("sweep")
    if not isinstance(sw, dict):
        raise ConfigError(f"{where}: a [sweep] table is required")
    unknown = sorted(set(sw) - set(_SWEEP_KEYS))
    if unknown:
        raise ConfigError(f"{where} [sweep]: unknown key(s) {', '.join(unknown)}; known: {', '.join(_SWEEP_KEYS)}")
    base = sw.get("base")
    if not isinstance(base, str) or not base:
        raise ConfigError(f"{where} [sweep]: base must be one of {', '.join(BUILTIN)} or a scenario file")
    if base not in BUILTIN:
        if not base.endswith(".toml"):
            raise ConfigError(f"{where} [sweep]: unknown base scenario {base!r}; use one of "
                              f"{', '.join(BUILTIN)} or a .toml file")
        base = str((path.parent / base).resolve())
    engine = sw.get("engine", "paper")
    if engine not in ENGINES:
        raise ConfigError(f"{where} [sweep]: engine must be one of {', '.join(ENGINES)}, got {engine!r}")
    fixed_d = data.get("set", {})
    if not isinstance(fixed_d, dict):
        raise ConfigError(f"{where} [set] must be a table of \"section.key\" = value")
    for k in fixed_d:
        _check_key(k, f"{where} [set]")
    fixed = tuple(override(k, v) for k, v in sorted(fixed_d.items()))
    for o in fixed:
        parse_override(o)
    vary_d = data.get("vary", {})
    if not isinstance(vary_d, dict):
        raise ConfigError(f"{where} [vary] must hold tables [vary.\"section.key\"]")
    vary = tuple(_parse_vary(k, v, where) for k, v in sorted(vary_d.items()))
    clash = sorted(set(vary_d) & set(fixed_d))
    if clash:
        raise ConfigError(f"{where}: {', '.join(clash)} both fixed in [set] and varied")
    grid = 1
    for v in vary:
        grid *= len(v.grid) if v.is_grid else 1
    if max_runs is None:
        max_runs = _int(sw.get("max_runs", MAX_RUNS), f"{where} [sweep] max_runs", 1)
    runs = _int(sw.get("runs", grid), f"{where} [sweep] runs", 1)
    if runs > max_runs:
        what = "runs" if "runs" in sw else f"runs (the {grid} grid points)"
        raise ConfigError(f"{where} [sweep] {what} = {runs} is above max_runs = {max_runs}; "
                          f"if you mean it, raise max_runs in [sweep] (or give --max-runs)")
    if runs % grid:
        raise ConfigError(f"{where} [sweep] runs = {runs} is not a multiple of the {grid} grid points")
    spec = SweepSpec(
        path=str(path), name=str(sw.get("name", path.stem)), description=str(sw.get("description", "")),
        base=base, engine=engine, runs=runs, seed=_int(sw.get("seed", 0), f"{where} [sweep] seed", 0),
        chunk_runs=check_chunk_runs(sw.get("chunk_runs", 0), f"{where} [sweep] chunk_runs", auto=True),
        settle_s=_num(sw.get("settle_s", 5.0), f"{where} [sweep] settle_s"),
        diverge_abs_error=_num(sw.get("diverge_abs_error", 10.0), f"{where} [sweep] diverge_abs_error"),
        fixed=fixed, vary=vary, criteria=_parse_criteria(data.get("success", {}), where))
    if spec.diverge_abs_error <= 0:
        raise ConfigError(f"{where} [sweep] diverge_abs_error must be > 0")
    load_scenario(spec.base, list(spec.fixed))  # the base itself must be valid
    return spec

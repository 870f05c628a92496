"""The sweep's output folder: its identity, one Parquet file per finished chunk, the final table.

    DIR/sweep.json          spec hash, the spec, chunk size (written first; identifies the sweep)
    DIR/chunks/NNNNN.parquet one per finished task, written to a temporary name then renamed,
                            so a killed sweep leaves only whole chunks
    DIR/runs.parquet        every run, sorted by run index (pandas, polars, pyarrow read it)

Every file is written by quadsto_sitl.safe_output (a temporary beside it, renamed when whole).
The folder path is checked by safe_output.check_target (not an input, not a file, its parents
folders). A folder that holds another sweep, or anything else, is refused before anything is
written; the same sweep is continued only with --resume (finished chunks are kept, the rest is
run). Memory is O(chunk): chunks are checked one at a time as the sweep reaches them and the
final table is written chunk by chunk.
"""

from __future__ import annotations

import json
import os
from collections.abc import Iterable
from pathlib import Path

import pyarrow as pa
import pyarrow.parquet as pq

from ..errors import OutputError
from ..jsonout import dumps
from ..params import ConfigError
from ..safe_output import atomic_path, check_target, remove_stale_temporaries, write_text
from .spec import check_chunk_runs

NON_DETERMINISTIC = ("wall_s",)
META_MAX_BYTES = 64 * 1024 * 1024


class SweepStore:
    def __init__(self, out: Path, chunk_runs: int) -> None:
        self.out = out
        self.chunk_runs = chunk_runs
        self.chunks = out / "chunks"

    def chunk_path(self, chunk: int) -> Path:
        return self.chunks / f"{chunk:05d}.parquet"

    def n_present(self) -> int:
        """How many chunk files there are (a count while listing: nothing held)."""
        if not self.chunks.is_dir():
            return 0
        with os.scandir(self.chunks) as it:
            return sum(1 for e in it if e.name.endswith(".parquet") and e.name[:-8].isdigit())

    def is_done(self, chunk: int, runs: range) -> bool:
        """The chunk's file exists and holds exactly these runs (anything else is run again)."""
        p = self.chunk_path(chunk)
        if not p.exists():
            return False
        try:
            got = pq.read_table(p, columns=["run"]).column("run").to_pylist()
        except (OSError, pa.ArrowException):
            return False
        return got == list(runs)

    def write_chunk(self, result: dict) -> None:
        table = pa.table(result["columns"])
        with atomic_path(self.chunk_path(result["chunk"]), force=True) as tmp:
            pq.write_table(table, tmp)

    def finish(self, n_chunks: int) -> Path:
        """Write runs.parquet from the chunks in order (chunk c holds the runs after chunk c-1's),
        one chunk in memory at a time; returns its path."""
        schema = pq.read_schema(self.chunk_path(0))
        for c in range(1, n_chunks):  # one schema at a time (a grid of ints and floats widens)
            schema = pa.unify_schemas([schema, pq.read_schema(self.chunk_path(c))],
                                      promote_options="permissive")
        target = self.out / "runs.parquet"
        with atomic_path(target, force=True) as tmp:
            with pq.ParquetWriter(tmp, schema) as w:
                for c in range(n_chunks):
                    t = pq.read_table(self.chunk_path(c)).sort_by("run")
                    w.write_table(_conform(t, schema))
        return target


def _conform(t: pa.Table, schema: pa.Schema) -> pa.Table:
    cols = [t.column(f.name).cast(f.type) if f.name in t.column_names
            else pa.nulls(t.num_rows, f.type) for f in schema]
    return pa.Table.from_arrays(cols, schema=schema)


def _read_meta(meta: Path, out: Path) -> tuple[str, int]:
    try:
        with open(meta, "rb") as fh:
            raw = fh.read(META_MAX_BYTES + 1)
        if len(raw) > META_MAX_BYTES:
            raise ValueError("too large")
        old = json.loads(raw.decode("utf-8"))
        old_hash, old_chunk = old["spec_hash"], old["chunk_runs"]
        if not isinstance(old_hash, str):
            raise TypeError("spec_hash")
    except (OSError, ValueError, KeyError, TypeError):
        raise ConfigError(f"--out {out}: unreadable sweep.json; refusing to overwrite it") from None
    try:
        return old_hash, check_chunk_runs(old_chunk, f"--out {out}: sweep.json chunk_runs")
    except ConfigError as exc:
        raise ConfigError(f"{exc}; refusing to resume from it") from None


def open_store(out: Path, spec_hash: str, spec_doc: dict, chunk_runs: int, resume: bool,
               inputs: Iterable[str | Path] = ()) -> SweepStore:
    """Check the folder and claim it for this sweep; returns the store (chunk size kept on resume)."""
    check_target(out, inputs=inputs, force=True, kind="dir")  # OutputError: a file, an input...
    meta = out / "sweep.json"
    if meta.exists():
        old_hash, old_chunk = _read_meta(meta, out)
        if old_hash != spec_hash:
            raise ConfigError(f"--out {out} holds another sweep (spec hash {old_hash[:12]}, this "
                              f"one {spec_hash[:12]}); refusing to overwrite it")
        if not resume:
            raise ConfigError(f"--out {out} already holds this sweep; use --resume to continue it "
                              f"or choose another folder")
        store = SweepStore(out, old_chunk)
        _mkdir(store.chunks)
        # a killed run's half-written chunk or table: our own temporaries, written again now
        remove_stale_temporaries(store.chunks, r"\d+", ".parquet")
        remove_stale_temporaries(out, "runs", ".parquet")
        return store
    if out.exists() and any(out.iterdir()):
        raise ConfigError(f"--out {out} is not empty and holds no sweep; choose another folder")
    _mkdir(out)
    store = SweepStore(out, chunk_runs)
    _mkdir(store.chunks)
    write_text(meta, dumps({"spec_hash": spec_hash, "chunk_runs": chunk_runs, "spec": spec_doc},
                           indent=2))
    return store


def _mkdir(p: Path) -> None:
    try:
        p.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise OutputError(f"--out {p}: cannot create it ({exc.strerror})") from None


def deterministic_columns(table: pa.Table) -> pa.Table:
    """The table without its wall-time column: what two runs of a sweep must agree on, bit for bit."""
    return table.drop_columns([c for c in NON_DETERMINISTIC if c in table.column_names])

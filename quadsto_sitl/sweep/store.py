"""The sweep's output folder: its identity, one Parquet file per finished chunk, the final table.

    DIR/sweep.json          spec hash, the spec, chunk size (written first; identifies the sweep)
    DIR/chunks/NNNNN.parquet one per finished task, written to a temporary name then renamed,
                            so a killed sweep leaves only whole chunks
    DIR/runs.parquet        every run, sorted by run index (pandas, polars, pyarrow read it)

A folder that holds another sweep, or anything else, is refused before anything is written;
the same sweep is continued only with --resume (finished chunks are kept, the rest is run).
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import pyarrow as pa
import pyarrow.parquet as pq

from ..params import ConfigError

NON_DETERMINISTIC = ("wall_s",)


class SweepStore:
    def __init__(self, out: Path, chunk_runs: int) -> None:
        self.out = out
        self.chunk_runs = chunk_runs
        self.chunks = out / "chunks"

    def chunk_path(self, chunk: int) -> Path:
        return self.chunks / f"{chunk:05d}.parquet"

    def done(self, tasks: list[dict]) -> set[int]:
        """Chunks whose file holds exactly the task's runs (anything else is run again)."""
        ok = set()
        for t in tasks:
            p = self.chunk_path(t["chunk"])
            if not p.exists():
                continue
            try:
                runs = pq.read_table(p, columns=["run"]).column("run").to_pylist()
            except (OSError, pa.ArrowException):
                continue
            if runs == [r[0] for r in t["runs"]]:
                ok.add(t["chunk"])
        return ok

    def write_chunk(self, result: dict) -> None:
        table = pa.table(result["columns"])
        p = self.chunk_path(result["chunk"])
        tmp = p.with_suffix(f".tmp{os.getpid()}")
        pq.write_table(table, tmp)
        os.replace(tmp, p)

    def finish(self, n_chunks: int) -> pa.Table:
        """Concatenate every chunk into runs.parquet (sorted by run) and return the table."""
        parts = [pq.read_table(self.chunk_path(c)) for c in range(n_chunks)]
        table = pa.concat_tables(parts, promote_options="default").sort_by("run")
        tmp = self.out / f"runs.parquet.tmp{os.getpid()}"
        pq.write_table(table, tmp)
        os.replace(tmp, self.out / "runs.parquet")
        return table


def open_store(out: Path, spec_hash: str, spec_doc: dict, chunk_runs: int, resume: bool) -> SweepStore:
    """Check the folder and claim it for this sweep; returns the store (chunk size kept on resume)."""
    meta = out / "sweep.json"
    if out.exists() and not out.is_dir():
        raise ConfigError(f"--out {out} is a file, not a folder")
    if meta.exists():
        try:
            old = json.loads(meta.read_text())
            old_hash, old_chunk = old["spec_hash"], int(old["chunk_runs"])
        except (OSError, ValueError, KeyError, TypeError):
            raise ConfigError(f"--out {out}: unreadable sweep.json; refusing to overwrite it") from None
        if old_hash != spec_hash:
            raise ConfigError(f"--out {out} holds another sweep (spec hash {old_hash[:12]}, this "
                              f"one {spec_hash[:12]}); refusing to overwrite it")
        if not resume:
            raise ConfigError(f"--out {out} already holds this sweep; use --resume to continue it "
                              f"or choose another folder")
        store = SweepStore(out, old_chunk)
        store.chunks.mkdir(exist_ok=True)
        return store
    if out.exists() and any(out.iterdir()):
        raise ConfigError(f"--out {out} is not empty and holds no sweep; choose another folder")
    out.mkdir(parents=True, exist_ok=True)
    store = SweepStore(out, chunk_runs)
    store.chunks.mkdir(exist_ok=True)
    tmp = out / "sweep.json.tmp"
    tmp.write_text(json.dumps({"spec_hash": spec_hash, "chunk_runs": chunk_runs, "spec": spec_doc},
                              indent=2))
    os.replace(tmp, meta)
    return store


def deterministic_columns(table: pa.Table) -> pa.Table:
    """The table without its wall-time column: what two runs of a sweep must agree on, bit for bit."""
    return table.drop_columns([c for c in NON_DETERMINISTIC if c in table.column_names])

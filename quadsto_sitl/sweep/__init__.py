"""Robustness sweeps: many offline runs over uncertain quantities, on all local cores or a Dask
cluster.

Layers (each module imports only those above it):

    spec.py         the SPEC.toml format, validation, the spec hash
    sampling.py     per-run seeds, grid points and random draws -> `--set` overrides
    paper_kernel.py the paper engine (engine.run_loop) without logs: plant and model apart, metrics only
    cascade_kernel.py the same for the underactuated rigid body flown by the cascade
    batch.py        one chunk of runs -> result columns (what a worker executes)
    executors.py    local process pool, Dask distributed
    store.py        the output folder: chunk files, resume, the Parquet table
    report.py       summary.json, report.md and figures
    cli.py          `quadsto-sitl sweep`
"""

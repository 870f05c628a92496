"""Where the chunks run: a local process pool (default, all cores) or a Dask distributed cluster.

Both take the same task dicts (batch.make_tasks) and yield batch.run_chunk's results as they
finish, in any order; the caller writes each chunk once, by its index, so a task that runs twice
(a Dask worker lost mid-task and its task rescheduled) still gives one row per run.
"""

from __future__ import annotations

import logging
import os
import re
import uuid
from collections.abc import Iterator
from concurrent.futures import CancelledError, ProcessPoolExecutor, as_completed
from multiprocessing import get_context

from ..params import ConfigError
from .batch import run_chunk

EXIT_CLUSTER = 3
_ADDRESS = re.compile(r"^(tcp|tls)://[^\s/:]+:\d{1,5}$")


class ClusterError(RuntimeError):
    """The cluster cannot be used (unreachable scheduler, lost client); exit code EXIT_CLUSTER."""


def local_workers(requested: int | None) -> int:
    n = (os.cpu_count() or 1) if requested is None else requested
    if n < 1:
        raise ConfigError(f"--workers must be >= 1, got {n}")
    return n


def run_local(tasks: list[dict], workers: int) -> Iterator[dict]:
    """A pool of `workers` processes (spawned: no state inherited from this one)."""
    if not tasks:
        return
    with ProcessPoolExecutor(max_workers=min(workers, len(tasks)),
                             mp_context=get_context("spawn")) as pool:
        futs = [pool.submit(run_chunk, t) for t in tasks]
        try:
            for f in as_completed(futs):
                yield f.result()
        finally:
            for f in futs:
                f.cancel()


def check_address(address: str) -> str:
    if not _ADDRESS.match(address):
        raise ConfigError(f"--dask {address!r}: expected tcp://HOST:PORT (the scheduler's address)")
    return address


def connect(address: str, timeout_s: float = 10.0):
    """A distributed.Client on `address`, or ClusterError with a one-line reason."""
    try:
        from distributed import Client
    except ImportError:
        raise ConfigError("--dask needs the cluster extra: pip install -e '.[cluster]'") from None
    # The client logs every reconnection attempt with a traceback; the sweep reports a lost or
    # unreachable scheduler itself, in one line.
    for name in ["distributed", *logging.root.manager.loggerDict]:
        if name.startswith("distributed"):
            logging.getLogger(name).setLevel(logging.CRITICAL)
    try:
        return Client(check_address(address), timeout=f"{timeout_s}s", set_as_default=False)
    except (OSError, TimeoutError) as exc:
        reason = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        raise ClusterError(f"cannot reach the Dask scheduler at {address}: {reason}") from None


def dask_workers(client) -> int:
    return max(1, len(client.scheduler_info().get("workers", {})))


def run_dask(tasks: list[dict], client, retries: int = 3) -> Iterator[dict]:
    """Submit every task to the cluster; a worker lost mid-task has its task rescheduled."""
    from distributed import as_completed as dask_completed

    if not tasks:
        return
    token = uuid.uuid4().hex[:8]
    futs = [client.submit(run_chunk, t, key=f"quadsto-sweep-{token}-{t['chunk']}",
                          retries=retries, pure=False) for t in tasks]
    try:
        for f in dask_completed(futs, loop=client.loop):
            try:
                yield f.result()
            except (OSError, CancelledError) as exc:
                reason = str(exc).rsplit(": ", 1)[-1] or type(exc).__name__
                raise ClusterError(f"lost the Dask scheduler ({reason}); the finished chunks are "
                                   f"kept: run again with --resume") from None
    finally:
        try:
            client.cancel(futs)
        except Exception:  # noqa: BLE001 - the scheduler may be gone; nothing left to cancel
            pass

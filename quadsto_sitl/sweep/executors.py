"""Where the chunks run: a local process pool (default, all cores) or a Dask distributed cluster.

Both take an iterator of task dicts (batch.make_task, cut lazily) and yield batch.run_chunk's
results as they finish, in any order; the caller writes each chunk once, by its index, so a task
that runs twice (a Dask worker lost mid-task and its task rescheduled) still gives one row per
run. Both keep at most `window` tasks in flight (a few per worker): a sweep of 10^7 runs holds a
few chunks, not its run list. Local workers die with the sweep: each asks the kernel for SIGKILL
when its parent dies (PR_SET_PDEATHSIG), and the pool is terminated when the sweep stops early.
"""

from __future__ import annotations

import ctypes
import itertools
import logging
import os
import re
import uuid
from collections.abc import Iterable, Iterator
from concurrent.futures import FIRST_COMPLETED, CancelledError, ProcessPoolExecutor, wait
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


PER_WORKER_IN_FLIGHT = 2  # one running, one queued: a worker never waits for the parent
_PR_SET_PDEATHSIG = 1
_SIGKILL = 9


def die_with_parent(parent_pid: int) -> None:
    """Pool initializer: SIGKILL this process when its parent dies (Linux prctl), so a killed
    sweep leaves no worker behind; exits at once if the parent is already gone."""
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(_PR_SET_PDEATHSIG, _SIGKILL, 0, 0, 0)
    except (OSError, AttributeError):  # not Linux: the pool's own shutdown still applies
        pass
    if os.getppid() != parent_pid:  # the parent died before prctl took effect
        os._exit(1)


def run_local(tasks: Iterable[dict], workers: int) -> Iterator[dict]:
    """A pool of `workers` processes (spawned: no state inherited from this one), fed from
    `tasks` as results come back."""
    tasks = iter(tasks)
    first = list(itertools.islice(tasks, workers * PER_WORKER_IN_FLIGHT))
    if not first:
        return
    pool = ProcessPoolExecutor(max_workers=min(workers, len(first)),
                               mp_context=get_context("spawn"), initializer=die_with_parent,
                               initargs=(os.getpid(),))
    running = {pool.submit(run_chunk, t) for t in first}
    finished = False
    try:
        while running:
            done, running = wait(running, return_when=FIRST_COMPLETED)
            for f in done:
                nxt = next(tasks, None)
                if nxt is not None:
                    running.add(pool.submit(run_chunk, nxt))
                yield f.result()
        finished = True
    finally:
        if finished:
            pool.shutdown(wait=True)
        else:  # an error, ^C or the consumer gone: stop the workers now, not after their chunk
            for f in running:
                f.cancel()
            for proc in list(getattr(pool, "_processes", {}).values()):
                proc.terminate()
            pool.shutdown(wait=True, cancel_futures=True)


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


def run_dask(tasks: Iterable[dict], client, retries: int = 3, window: int | None = None
             ) -> Iterator[dict]:
    """Submit the tasks to the cluster, `window` at a time (default 2 per worker); a worker
    lost mid-task has its task rescheduled."""
    from distributed import as_completed as dask_completed

    tasks = iter(tasks)
    window = window or PER_WORKER_IN_FLIGHT * dask_workers(client)
    token = uuid.uuid4().hex[:8]

    def submit(t):
        return client.submit(run_chunk, t, key=f"quadsto-sweep-{token}-{t['chunk']}",
                             retries=retries, pure=False)

    first = [submit(t) for t in itertools.islice(tasks, window)]
    if not first:
        return
    live = set(first)
    queue = dask_completed(first, loop=client.loop)
    try:
        for f in queue:
            live.discard(f)
            nxt = next(tasks, None)
            if nxt is not None:
                g = submit(nxt)
                live.add(g)
                queue.add(g)
            try:
                res = f.result()
            except (OSError, CancelledError) as exc:
                # distributed's text may run over several lines: the error is one line
                reason = " ".join(str(exc).rsplit(": ", 1)[-1].split()) or type(exc).__name__
                raise ClusterError(f"lost the Dask scheduler ({reason}); the finished chunks are "
                                   f"kept: run again with --resume") from None
            f.release()
            yield res
    finally:
        try:
            client.cancel(list(live))
        except Exception:  # noqa: BLE001 - the scheduler may be gone; nothing left to cancel
            pass

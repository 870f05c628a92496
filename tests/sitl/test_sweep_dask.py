"""`quadsto-sitl sweep --dask`: a real scheduler and two workers on loopback.

The table equals the local one bit for bit; a worker SIGKILLed mid-sweep costs no run and
no duplicate row; an unreachable scheduler is one line and exit 3.
"""

import json
import os
import signal
import subprocess
import sys
import time

import pytest
from sweep_support import REPO, alive, children, cli, env, same_table, table, wait_chunks, write_spec
from zenoh_support import free_port

from quadsto_sitl.procs import stop_process

distributed = pytest.importorskip("distributed")
pytestmark = pytest.mark.slow


def _dask(*args, log=None):
    return subprocess.Popen([sys.executable, "-m", "distributed.cli.dask_" + args[0], *args[1:]],
                            env=env(), cwd=REPO, stdout=subprocess.DEVNULL,
                            stderr=log or subprocess.DEVNULL)


@pytest.fixture(scope="module")
def cluster(tmp_path_factory):
    d = tmp_path_factory.mktemp("dask")
    sched_file = d / "scheduler.json"
    procs = [_dask("scheduler", "--host", "127.0.0.1", "--port", "0", "--no-dashboard",
                   "--scheduler-file", str(sched_file))]
    try:
        deadline = time.monotonic() + 60
        while not sched_file.exists() and time.monotonic() < deadline:
            time.sleep(0.1)
        address = json.loads(sched_file.read_text())["address"]
        assert address.startswith("tcp://127.0.0.1:")
        workers = [_dask("worker", address, "--nworkers", "1", "--nthreads", "1", "--no-nanny",
                         "--no-dashboard", "--host", "127.0.0.1") for _ in range(2)]
        procs += workers
        with distributed.Client(address, timeout="30s") as c:
            c.wait_for_workers(2, timeout=60)
        yield address, workers, d
    finally:
        for p in reversed(procs):
            stop_process(p)


@pytest.fixture(scope="module")
def local_table(tmp_path_factory):
    d = tmp_path_factory.mktemp("local")
    p = cli("sweep", write_spec(d, chunk=1, duration=3.0), "--out", d / "out", "--workers", 2)
    assert p.returncode == 0, p.stderr
    return table(d / "out")


def test_dask_table_equals_local_bit_for_bit(cluster, local_table):
    address, _, d = cluster
    out = d / "same"
    p = cli("sweep", write_spec(d, chunk=1, duration=3.0), "--out", out, "--dask", address, "--json")
    assert p.returncode == 0, p.stderr
    s = json.loads(p.stdout)
    assert s["executor"] == f"dask {address} (2 workers)"
    assert same_table(table(out), local_table)


def test_worker_killed_mid_sweep_costs_no_run(cluster, tmp_path):
    address, workers, d = cluster
    out = d / "killed"
    # 16 tasks of one 60 s flight each (120,000 steps): a worker is busy for a second or more
    spec = write_spec(d, runs=16, chunk=1, duration=60.0, name="killed.toml")
    p = cli("sweep", spec, "--out", tmp_path / "local", "--workers", 2)
    assert p.returncode == 0, p.stderr
    sweep = subprocess.Popen([sys.executable, "-m", "quadsto_sitl.cli", "sweep", str(spec),
                              "--out", str(out), "--dask", address], env=env(), cwd=REPO,
                             stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        with distributed.Client(address, timeout="30s") as c:
            pid_of = c.run(os.getpid)  # {worker address: pid}
            deadline = time.monotonic() + 120
            victim = None
            while victim is None and time.monotonic() < deadline and sweep.poll() is None:
                n_done = len(list((out / "chunks").glob("[0-9]*.parquet"))) if (out / "chunks").exists() else 0
                busy = {pid_of.get(a) for a, keys in c.processing().items() if keys}
                for w in workers:
                    if w.poll() is None and w.pid in busy:
                        victim = w
                        break
                time.sleep(0.02)
            if victim is None:
                stop_process(sweep)
                pytest.fail(f"no worker seen busy mid-sweep (sweep exit {sweep.poll()}, "
                            f"{n_done} chunks): {sweep.stderr.read()[-2000:]}")
            os.kill(victim.pid, signal.SIGKILL)
            victim.wait(10)
            n_at_kill = n_done  # chunks the sweep had written when the worker died
        _, err = sweep.communicate(timeout=300)
    finally:
        stop_process(sweep)
    assert sweep.returncode == 0, err
    assert n_at_kill < 16
    t = table(out)
    assert t.column("run").to_pylist() == list(range(16))  # every run, none twice
    assert same_table(t, table(tmp_path / "local"))


def test_scheduler_down_is_one_line_and_exit_3(tmp_path):
    port = free_port()  # nothing listens there
    p = cli("sweep", write_spec(tmp_path, runs=2), "--out", tmp_path / "o",
            "--dask", f"tcp://127.0.0.1:{port}", "--dask-timeout-s", 2)
    assert p.returncode == 3, p.stderr
    lines = p.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in p.stderr
    assert lines[0].startswith(f"quadsto-sitl sweep: error: cannot reach the Dask scheduler at tcp://127.0.0.1:{port}")
    assert not (tmp_path / "o").exists()


def test_scheduler_lost_mid_sweep_then_resumed_locally(tmp_path):
    """Its own scheduler and worker (it kills the scheduler): exit 3 in one line, the finished
    chunks kept, and `--resume` on the local pool completes the same table."""
    sched_file = tmp_path / "scheduler.json"
    sched = _dask("scheduler", "--host", "127.0.0.1", "--port", "0", "--no-dashboard",
                  "--scheduler-file", str(sched_file))
    worker = sweep = None
    try:
        deadline = time.monotonic() + 60
        while not sched_file.exists() and time.monotonic() < deadline:
            time.sleep(0.1)
        address = json.loads(sched_file.read_text())["address"]
        worker = _dask("worker", address, "--nworkers", "1", "--nthreads", "1", "--no-nanny",
                       "--no-dashboard", "--host", "127.0.0.1")
        with distributed.Client(address, timeout="30s") as c:
            c.wait_for_workers(1, timeout=60)
        spec = write_spec(tmp_path, runs=24, chunk=1, duration=30.0)
        out = tmp_path / "out"
        sweep = subprocess.Popen([sys.executable, "-m", "quadsto_sitl.cli", "sweep", str(spec),
                                  "--out", str(out), "--dask", address], env=env(), cwd=REPO,
                                 stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        chunks = out / "chunks"
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline and sweep.poll() is None and \
                len(list(chunks.glob("[0-9]*.parquet")) if chunks.exists() else []) < 2:
            time.sleep(0.02)
        os.kill(sched.pid, signal.SIGKILL)
        sched.wait(10)
        _, err = sweep.communicate(timeout=120)
    finally:
        for p in (sweep, worker, sched):
            if p is not None:
                stop_process(p)
    assert sweep.returncode == 3, err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and "lost the Dask scheduler" in lines[0] and "--resume" in lines[0]
    kept = len(list(chunks.glob("[0-9]*.parquet")))
    assert 2 <= kept < 24
    p = cli("sweep", spec, "--out", out, "--resume", "--workers", 2, "--json")
    assert p.returncode == 0, p.stderr
    assert json.loads(p.stdout)["runs_run_now"] == 24 - kept
    p = cli("sweep", spec, "--out", tmp_path / "local", "--workers", 2)
    assert p.returncode == 0, p.stderr
    assert same_table(table(out), table(tmp_path / "local"))


def test_sigkilled_dask_sweep_leaves_no_local_process(cluster, tmp_path):
    """--dask spawns nothing locally that outlives the sweep (the cluster's own processes are
    not its children); the cluster goes on serving."""
    address, workers, d = cluster
    spec = write_spec(tmp_path, runs=16, chunk=1, duration=20.0)
    out = tmp_path / "o"
    sweep = subprocess.Popen([sys.executable, "-m", "quadsto_sitl.cli", "sweep", str(spec),
                              "--out", str(out), "--dask", address], env=env(), cwd=REPO,
                             stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                             start_new_session=True)
    kids: set[int] = set()
    try:
        wait_chunks(out, 1, sweep)
        kids = children(sweep.pid)
        os.kill(sweep.pid, signal.SIGKILL)
        sweep.wait(10)
        deadline = time.monotonic() + 30
        while any(alive(k) for k in kids) and time.monotonic() < deadline:
            time.sleep(0.1)
        assert not [k for k in kids if alive(k)], kids
    finally:
        stop_process(sweep)
        for k in kids:
            if alive(k):
                os.kill(k, signal.SIGKILL)
    assert any(w.poll() is None for w in workers)  # (another test kills one of them)
    with distributed.Client(address, timeout="30s") as c:
        assert c.submit(sum, [1, 2], pure=False).result(timeout=60) == 3

"""Sweeps are bounded by construction (issue 20, items 6, 7, 11, 12): a spec above max_runs is
refused at once; one just under it plans in O(chunk) memory, shows progress after its first
chunk and stops on ^C; a SIGKILLed sweep takes its workers with it; its JSON is strict; a bad
--out or a tampered sweep.json is one line, exit 2."""

from __future__ import annotations

import json
import os
import pty
import select
import signal
import subprocess
import sys
import time
import tracemalloc

import pytest
from sweep_support import REPO, SMALL_SPEC, alive, children, cli, env, wait_chunks, write_spec

from quadsto_sitl.procs import stop_process

pytestmark = pytest.mark.slow

BIG = SMALL_SPEC.replace("chunk_runs = {chunk}", "chunk_runs = {chunk}\n{extra}")


def _big(tmp_path, runs, chunk=1, duration=0.2, extra="", name="big.toml"):
    return write_spec(tmp_path, name=name, text=BIG.format(runs=runs, chunk=chunk,
                                                           duration=duration, extra=extra))


def strict_loads(text: str):
    def refuse(name):
        raise ValueError(f"not JSON: {name}")
    return json.loads(text, parse_constant=refuse)


def test_a_billion_runs_is_one_line_at_once_naming_the_key(tmp_path):
    spec = _big(tmp_path, 1_000_000_000)
    p = cli("sweep", spec, "--out", tmp_path / "o", timeout=60)
    assert p.returncode == 2, p.stderr
    assert p.stderr.strip().splitlines() == [
        f"quadsto-sitl sweep: error: {spec} [sweep] runs = 1000000000 is above max_runs = "
        f"10000000; if you mean it, raise max_runs in [sweep] (or give --max-runs)"]
    assert not (tmp_path / "o").exists()
    p = cli("sweep", spec, "--out", tmp_path / "o", "--max-runs", 1000, timeout=60)
    assert p.returncode == 2 and "above max_runs = 1000" in p.stderr
    grid = ('[sweep]\nbase = "case2"\n[vary."plant.mass_kg"]\ngrid = [%s]\n'
            '[vary."plant.ixx_kgm2"]\ngrid = [%s]\n' % (
                ", ".join(f"{1 + i * 1e-4!r}" for i in range(3000)),
                ", ".join(f"{0.01 + i * 1e-6!r}" for i in range(3000))))
    g = write_spec(tmp_path, text=grid, name="grid.toml")
    p = cli("sweep", g, "--out", tmp_path / "o", "--max-runs", 1_000_000, timeout=60)
    assert p.returncode == 2
    assert "runs (the 9000000 grid points) = 9000000 is above max_runs = 1000000" in p.stderr
    assert not (tmp_path / "o").exists()


def test_planning_ten_million_runs_holds_a_chunk_not_the_run_list(tmp_path):
    from quadsto_sitl.sweep import batch
    from quadsto_sitl.sweep.sampling import validate
    from quadsto_sitl.sweep.spec import load_spec

    small, big = _big(tmp_path, 1000, chunk=50), _big(tmp_path, 9_999_998, chunk=50, name="b.toml")
    peaks = []
    for path in (small, big):
        tracemalloc.start()
        spec = load_spec(path)
        planner = validate(spec)
        n = batch.n_chunks(spec.runs, 50)
        tasks = [batch.make_task(spec, planner, 50, c) for c in (0, 1, n - 1)]
        peaks.append(tracemalloc.get_traced_memory()[1])
        tracemalloc.stop()
        assert [len(t["runs"]) for t in tasks] == [50, 50, spec.runs - 50 * (n - 1)]
        assert tasks[-1]["runs"][-1][0] == spec.runs - 1
    # the same memory for 10^3 and 10^7 runs: a few chunks, nothing per run of the sweep
    assert peaks[1] < 2 * peaks[0] + 1_000_000, peaks


def _start(spec, out, *extra, stderr=subprocess.DEVNULL):
    return subprocess.Popen([sys.executable, "-m", "quadsto_sitl.cli", "sweep", str(spec),
                             "--out", str(out), *map(str, extra)], env=env(), cwd=REPO,
                            stdout=subprocess.DEVNULL, stderr=stderr, stdin=subprocess.DEVNULL,
                            start_new_session=True)


def test_just_under_the_guard_shows_progress_and_stops_on_ctrl_c(tmp_path):
    spec = _big(tmp_path, 9_999_998, chunk=2, duration=0.2)
    out = tmp_path / "o"
    master, slave = pty.openpty()  # a terminal: the progress bar is drawn
    proc = _start(spec, out, "--workers", 1, stderr=slave)
    os.close(slave)
    seen = b""
    try:
        wait_chunks(out, 1, proc)
        deadline = time.monotonic() + 60
        while b"/9999998" not in seen and time.monotonic() < deadline:
            if select.select([master], [], [], 0.5)[0]:
                seen += os.read(master, 65536)
        assert b"sweep" in seen and b"/9999998" in seen, seen[-500:]
        kids = children(proc.pid)
        os.killpg(proc.pid, signal.SIGINT)  # ^C at the terminal
        proc.wait(60)
        while select.select([master], [], [], 0.2)[0]:
            try:
                seen += os.read(master, 65536)
            except OSError:
                break
    finally:
        stop_process(proc)
        os.close(master)
    assert proc.returncode == 130, seen[-2000:]
    assert b"quadsto-sitl sweep: interrupted" in seen and b"Traceback" not in seen, seen[-2000:]
    deadline = time.monotonic() + 30
    while any(alive(k) for k in kids) and time.monotonic() < deadline:
        time.sleep(0.1)
    assert not [k for k in kids if alive(k)]
    assert (out / "sweep.json").exists() and not (out / "runs.parquet").exists()


def test_sigkill_of_the_sweep_takes_its_workers_and_the_tracker(tmp_path):
    spec = _big(tmp_path, 400, chunk=1, duration=5.0)
    out = tmp_path / "o"
    proc = _start(spec, out, "--workers", 2)
    kids: set[int] = set()
    try:
        wait_chunks(out, 1, proc)
        kids = children(proc.pid)  # two workers and multiprocessing's resource tracker
        assert len(kids) >= 3, kids
        os.kill(proc.pid, signal.SIGKILL)  # the parent alone, by PID
        proc.wait(10)
        deadline = time.monotonic() + 30
        while any(alive(k) for k in kids) and time.monotonic() < deadline:
            time.sleep(0.1)
        assert not [k for k in kids if alive(k)], "children outlived the sweep"
    finally:
        stop_process(proc)
        for k in kids:  # only if the check above failed: no orphan left behind by the test
            if alive(k):
                os.kill(k, signal.SIGKILL)


def test_bad_out_and_a_tampered_sweep_json_are_one_line(tmp_path):
    afile = tmp_path / "afile.txt"
    afile.write_text("mine")
    spec = write_spec(tmp_path, runs=2, chunk=1, duration=0.5)
    for target, msg in ((afile / "sub", f"{afile} is not a folder"),
                        (afile, "is a file, not a folder"),
                        (tmp_path, "refusing to write over the input")):
        p = cli("sweep", spec, "--out", target)
        assert p.returncode == 2, p.stderr
        lines = p.stderr.strip().splitlines()
        assert len(lines) == 1 and msg in lines[0], p.stderr
    assert afile.read_text() == "mine"
    p = cli("sweep", _big(tmp_path, 4, chunk=100_000), "--out", tmp_path / "x")
    assert p.returncode == 2 and "chunk_runs must be an integer in 0..10000" in p.stderr
    out = tmp_path / "o"
    p = cli("sweep", spec, "--out", out, "--workers", 1)
    assert p.returncode == 0, p.stderr
    meta = json.loads((out / "sweep.json").read_text())
    for bad in (0, -3, 10**12, "2", None):
        (out / "sweep.json").write_text(json.dumps({**meta, "chunk_runs": bad}))
        p = cli("sweep", spec, "--out", out, "--resume")
        assert p.returncode == 2, p.stderr
        lines = p.stderr.strip().splitlines()
        assert len(lines) == 1 and "sweep.json chunk_runs must be an integer in 1..10000" in \
            lines[0] and "refusing to resume" in lines[0], p.stderr
    (out / "sweep.json").write_bytes(b"\xff\xfe{")
    p = cli("sweep", spec, "--out", out, "--resume")
    assert p.returncode == 2 and "unreadable sweep.json" in p.stderr


def test_sweep_json_with_an_infinite_metric_is_strict_json(tmp_path):
    # every run "diverges" at its first step: no settled window, its settled RMS is inf/nan
    spec = write_spec(tmp_path, text=SMALL_SPEC.format(runs=4, chunk=2, duration=0.5).replace(
        "settle_s = 1.0", "settle_s = 1.0\ndiverge_abs_error = 1e-12"))
    out = tmp_path / "o"
    p = cli("sweep", spec, "--out", out, "--workers", 1, "--json")
    assert p.returncode == 0, p.stderr
    s = strict_loads(p.stdout)
    assert s["worst"][0]["position_rms_settled_m"] is None
    assert s["nonfinite"]["worst[0].position_rms_settled_m"] == "inf"
    on_disk = strict_loads((out / "summary.json").read_text())
    assert on_disk["nonfinite"] == s["nonfinite"]


def test_simulate_json_with_nan_is_strict_json():
    p = cli("simulate", "--scenario", "case1", "--set", "sim.duration_s=0.5", "--settle-s", "5",
            "--json", timeout=120)
    assert p.returncode == 0, p.stderr
    doc = strict_loads(p.stdout)
    assert doc["metrics"]["x"]["rms_settled"] is None
    assert doc["nonfinite"]["metrics.x.rms_settled"] == "nan"


def test_a_bad_value_no_up_front_check_reached_stops_the_sweep_in_one_line(tmp_path):
    from quadsto_sitl.sweep.sampling import GRID_VALUES_CHECKED, _spread
    masses = [1.0 + 0.01 * i for i in range(100)]
    assert 50 not in _spread(100, GRID_VALUES_CHECKED)
    masses[50] = -1.0
    body = ('[sweep]\nbase = "case1"\nchunk_runs = 10\n[set]\n"sim.duration_s" = 0.05\n'
            '[vary."plant.mass_kg"]\ngrid = [%s]\n' % ", ".join(map(repr, masses)))
    out = tmp_path / "o"
    p = cli("sweep", write_spec(tmp_path, text=body), "--out", out, "--workers", 1)
    assert p.returncode == 2, p.stderr
    lines = p.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in p.stderr, p.stderr
    assert lines[0].startswith("quadsto-sitl sweep: error: run 50 (plant.mass_kg=-1.0): ")
    assert lines[0].endswith(f"(the sweep stopped; its finished chunks are kept in {out})")
    assert (out / "sweep.json").exists() and not (out / "runs.parquet").exists()

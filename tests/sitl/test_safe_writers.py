"""No tool destroys data (issue 20, class 2): every writer of a user-named path goes through
quadsto_sitl.safe_output, and each is tested here (or beside its own tests) for:

- an --out equal to (or holding) an input is refused, the input intact;
- an existing output is refused, and replaced with --force;
- a failed or killed write leaves no partial target;
- nothing is left behind in the temporary folder;

plus the log readers stream (memory independent of the file's size), and a grep of the source
that finds no unlink, rmtree or truncating open on a user-named path outside safe_output.
"""

from __future__ import annotations

import json
import os
import re
import signal
import stat
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import pytest

os.environ.setdefault("MAVLINK20", "1")

from test_report import synthetic_tlog  # noqa: E402

from gcs_tools.cli import main as gcs_main  # noqa: E402
from quadsto_sitl.mavwire.rotating_tlog import RotatingTlogWriter, rotated_path  # noqa: E402
from quadsto_sitl.mavwire.tlog import TlogStats, TlogWriter, iter_tlog  # noqa: E402
from quadsto_sitl.safe_output import OutputError  # noqa: E402

ROOT = Path(__file__).resolve().parents[2]
GB = 1 << 30


def _strict_json(text: str):
    """json.loads that refuses NaN / Infinity (what JSON.parse, jq and serde refuse)."""
    def bad(name):
        raise ValueError(f"not JSON: {name}")
    return json.loads(text, parse_constant=bad)


def _leftovers(folder: Path) -> list[str]:
    """safe_output's temporaries (hidden .NAME.*.tmp files or folders) in `folder`."""
    return sorted(p.name for p in folder.iterdir() if p.name.startswith(".") and ".tmp" in p.name)


def _run(*argv: str, timeout_s: float = 120.0) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, *argv], capture_output=True, text=True,
                          timeout=timeout_s, cwd=ROOT)


def _one_line(r: subprocess.CompletedProcess, *words: str) -> None:
    assert "Traceback" not in r.stderr and len(r.stderr.strip().splitlines()) == 1, r.stderr
    for w in words:
        assert w in r.stderr, r.stderr


# ------------------------------------------------------------------------------- export

def test_export_never_loses_its_input(tmp_path, capsys):
    """Issue 20 item 2: `export f.tlog --out f.tlog` deleted f.tlog; a frame-less input
    deleted whatever --out named, and `--to csv --out EMPTY_DIR` removed the folder."""
    tlog = tmp_path / "flight.tlog"
    synthetic_tlog(tlog, duration_s=1.0)
    before = tlog.read_bytes()
    for to in ("mcap", "csv"):
        assert gcs_main(["export", str(tlog), "--to", to, "--out", str(tlog), "--force"]) == 2
        assert "refusing to write over the input" in capsys.readouterr().err
        assert tlog.read_bytes() == before
    junk = tmp_path / "junk.tlog"
    junk.write_bytes(b"\x00" * 5000)  # no frame at all
    assert gcs_main(["export", str(junk), "--to", "mcap", "--out", str(junk)]) == 2
    assert junk.read_bytes() == b"\x00" * 5000
    keep = tmp_path / "precious.mcap"
    keep.write_bytes(b"not ours")
    empty = tmp_path / "EMPTY_DIR"
    empty.mkdir()
    for to, out in (("mcap", keep), ("csv", empty)):
        for force in ([], ["--force"]):  # refused; or, forced, a frame-less log writes nothing
            assert gcs_main(["export", str(junk), "--to", to, "--out", str(out), *force]) == 2
            err = capsys.readouterr().err
            assert ("no MAVLink frame" in err) if force else ("exists" in err), err
    assert keep.read_bytes() == b"not ours" and empty.is_dir() and not any(empty.iterdir())
    assert _leftovers(tmp_path) == []


def test_export_refuses_an_existing_out_and_replaces_it_with_force(tmp_path, capsys):
    tlog = tmp_path / "f.tlog"
    synthetic_tlog(tlog, duration_s=1.0)
    out = tmp_path / "f.mcap"
    out.write_bytes(b"an earlier export")
    assert gcs_main(["export", str(tlog), "--to", "mcap", "--out", str(out)]) == 2
    assert "exists (use --force" in capsys.readouterr().err
    assert out.read_bytes() == b"an earlier export"
    assert gcs_main(["export", str(tlog), "--to", "mcap", "--out", str(out), "--force"]) == 0
    from mcap.reader import make_reader
    with open(out, "rb") as f:
        assert sum(1 for _ in make_reader(f).iter_messages()) > 100
    csv_dir = tmp_path / "f_csv"
    assert gcs_main(["export", str(tlog), "--to", "csv"]) == 0  # default RUN_csv
    (csv_dir / "mine.txt").write_text("kept")
    assert gcs_main(["export", str(tlog), "--to", "csv"]) == 2
    assert "exists" in capsys.readouterr().err
    assert gcs_main(["export", str(tlog), "--to", "csv", "--force"]) == 0
    assert (csv_dir / "mine.txt").read_text() == "kept"  # not the writer's file: left alone
    assert (csv_dir / "mavlink_sys1_ATTITUDE.csv").stat().st_size > 0
    assert _leftovers(tmp_path) == []


def _big_tlog(path: Path, copies: int) -> None:
    one = path.with_suffix(".one")
    synthetic_tlog(one, duration_s=8.0)
    chunk = one.read_bytes()
    one.unlink()
    with open(path, "wb") as f:
        for _ in range(copies):
            f.write(chunk)


def _wait_for(cond, timeout_s: float, what: str) -> None:
    end = time.monotonic() + timeout_s
    while not cond():
        assert time.monotonic() < end, what
        time.sleep(0.01)


@pytest.mark.parametrize("sig", [signal.SIGKILL, signal.SIGTERM])
def test_a_killed_export_leaves_no_partial_target(tmp_path, sig):
    """Issue 20 item 2: a killed export left a partial .mcap. Now the target is never
    partial: SIGTERM removes the temporary too; SIGKILL (uncatchable) leaves only the hidden
    temporary beside the target."""
    tlog = tmp_path / "big.tlog"
    _big_tlog(tlog, 60)
    out = tmp_path / "big.mcap"
    proc = subprocess.Popen([sys.executable, "-m", "gcs_tools.cli", "export", str(tlog), "--to",
                             "mcap", "--out", str(out)], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, cwd=ROOT)
    try:
        def writing() -> bool:  # the temporary holds some of the export: mid-write
            tmps = [p for p in tmp_path.iterdir() if p.name.startswith(".big.")]
            return proc.poll() is not None or any(p.stat().st_size > 100_000 for p in tmps)
        _wait_for(writing, 120, "the export never started writing")
        assert proc.poll() is None, "the export finished before it could be stopped"
        os.kill(proc.pid, sig)
        proc.wait(30)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert not out.exists()
    left = _leftovers(tmp_path)
    assert left == [] if sig == signal.SIGTERM else len(left) == 1


# ------------------------------------------------------------------------------- report

def test_report_out_rules_and_a_failed_write(tmp_path, capsys, monkeypatch):
    """Issue 20 item 12: `report --out EXISTING_FILE` was a traceback."""
    tlog = tmp_path / "f.tlog"
    synthetic_tlog(tlog)
    afile = tmp_path / "afile"
    afile.write_text("mine")
    assert gcs_main(["report", str(tlog), "--out", str(afile)]) == 2
    assert "is a file, not a folder" in capsys.readouterr().err
    assert afile.read_text() == "mine"
    assert gcs_main(["report", str(tlog), "--out", str(tmp_path)]) == 2  # holds the input
    assert "refusing to write over the input" in capsys.readouterr().err
    out = tmp_path / "rep"
    assert gcs_main(["report", str(tlog), "--out", str(out)]) == 0
    first = (out / "metrics.json").read_text()
    assert gcs_main(["report", str(tlog), "--out", str(out)]) == 2
    assert "exists (use --force" in capsys.readouterr().err
    (out / "metrics.json").write_text("edited")
    assert gcs_main(["report", str(tlog), "--out", str(out), "--force"]) == 0
    assert (out / "metrics.json").read_text() == first
    # a failure while writing (here: a figure) leaves no report folder and no temporary
    from quadsto_sitl import figures

    def broken(*a, **kw):
        raise OSError(28, "No space left on device")
    monkeypatch.setattr(figures, "errors", broken)
    assert gcs_main(["report", str(tlog), "--out", str(tmp_path / "rep2")]) == 2
    assert "No space left on device" in capsys.readouterr().err
    assert not (tmp_path / "rep2").exists() and _leftovers(tmp_path) == []


def test_report_of_a_short_flight_says_na_never_nan(tmp_path, capsys):
    """Issue 20 item 12: a 1.2 s log printed "position RMS after 5 s nan m", exit 0, and
    metrics.json held NaN."""
    tlog = tmp_path / "short.tlog"
    synthetic_tlog(tlog, duration_s=3.2)  # armed at 2 s: 1.2 s of flight
    assert gcs_main(["report", str(tlog), "--out", str(tmp_path / "r"), "--json"]) == 0
    doc = _strict_json(capsys.readouterr().out)
    assert doc["position_rms_m"] is None and doc["position_rms_note"].startswith("n/a")
    on_disk = _strict_json((tmp_path / "r" / "metrics.json").read_text())
    assert on_disk["position_rms_m"] is None and "nonfinite" not in on_disk
    assert "n/a" in (tmp_path / "r" / "report.md").read_text()
    assert gcs_main(["report", str(tlog), "--out", str(tmp_path / "r2")]) == 0
    printed = capsys.readouterr().out
    assert "n/a" in printed and "nan" not in printed.lower().replace("n/a", "")


# ------------------------------------------------------------------- streaming readers

def _peak_rss_of(code: str) -> tuple[int, str, str]:
    """(peak RSS in bytes, stdout, stderr) of `code` run in a fresh interpreter."""
    wrapper = (f"import resource, sys\n{code}\n"
               "print('PEAK', resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024)\n")
    r = _run("-c", wrapper, timeout_s=300)
    peak = int(re.search(r"PEAK (\d+)", r.stdout).group(1))
    return peak, r.stdout, r.stderr


def test_export_and_report_stream_a_huge_sparse_log(tmp_path):
    """Issue 20 item 10: an 8 GB sparse tlog was a MemoryError (read whole); 4 GB took 4.3 GB
    resident. A few GB of zeros now pass at disk speed in the memory a 30 MB file takes and end
    with the plain "no MAVLink frame" error. (Compared with the small file, run first, rather
    than with a fixed figure: a first run may compile and cache a numba kernel, which costs a
    few hundred MB once and says nothing about the reader.)"""
    small, big = tmp_path / "small.tlog", tmp_path / "sparse.tlog"
    for path, size in ((small, 30 << 20), (big, 3 * GB)):
        with open(path, "wb") as f:
            f.truncate(size)  # sparse: no disk used
    for tool in ("export", "report"):
        extra = ["--to", "mcap"] if tool == "export" else []
        peaks = {}
        for path in (small, big, small):  # small twice: the second is after any compile
            peak, out, err = _peak_rss_of(
                "from gcs_tools.cli import main\n"
                f"rc = main({[tool, str(path), *extra]!r})\nprint('RC', rc)\n")
            assert "RC 2" in out, (out, err)
            assert "no MAVLink frame" in err and "Traceback" not in err, err
            peaks[path] = peak  # small: its second run
        grown = peaks[big] - peaks[small]
        assert grown < 64 << 20, f"{tool}: {grown / 2**20:.0f} MB more for 3 GB than for 30 MB"
    assert not list(tmp_path.glob("*.mcap")) and _leftovers(tmp_path) == []


def test_the_reader_is_an_iterator_holding_one_chunk(tmp_path):
    """The reader yields as it reads: after 256 MB of zeros the frames behind them are found
    (resynchronised after the skip), and the reader's memory is the chunk, not the file."""
    import tracemalloc
    path = tmp_path / "zeros_then_frames.tlog"
    synthetic_tlog(tmp_path / "tail.tlog", duration_s=1.0)
    tail = (tmp_path / "tail.tlog").read_bytes()
    with open(path, "wb") as f:
        f.truncate(256 << 20)
        f.seek(0, os.SEEK_END)
        f.write(tail)
    n_tail = sum(1 for _ in iter_tlog(tmp_path / "tail.tlog"))
    st = TlogStats()
    it = iter_tlog(path, st)
    assert iter(it) is it  # a generator: nothing read until asked
    tracemalloc.start()
    try:
        n = sum(1 for _ in it)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert n == n_tail and st.skipped_bytes == 256 << 20
    assert peak < 8 << 20, f"reader peak {peak / 2**20:.1f} MB for a 256 MB log"


# ------------------------------------------------------------- the vehicle's outputs

def _vehicle(*args: str, timeout_s: float = 120) -> subprocess.CompletedProcess:
    return _run("-m", "vehicle.cli", "--clock", "lockstep", "--no-zenoh", "--gcs-bind",
                "127.0.0.1:0", "--offboard-bind", "127.0.0.1:0", "--max-wall-s", "0.5", *args,
                timeout_s=timeout_s)


def test_vehicle_tlog_and_stats_file_are_checked_before_the_ready_line(tmp_path):
    """Issue 20 item 9 (--stats-file /missing/dir/s.json: ready line, then FileNotFoundError a
    second later) and the tlog writer: an existing --tlog was truncated without a word."""
    tlog = tmp_path / "v.tlog"
    tlog.write_bytes(b"yesterday's flight")
    r = _vehicle("--tlog", str(tlog))
    assert r.returncode == 2 and '"ready"' not in r.stdout
    _one_line(r, "--tlog", "exists (use --force")
    assert tlog.read_bytes() == b"yesterday's flight"
    afile = tmp_path / "afile"
    afile.write_text("x")
    r = _vehicle("--stats-file", str(afile / "s.json"))
    assert r.returncode == 2 and '"ready"' not in r.stdout
    _one_line(r, "--stats-file", "not a folder")
    r = _vehicle("--tlog", str(tmp_path / "same"), "--stats-file", str(tmp_path / "same"))
    assert r.returncode == 2
    _one_line(r, "refusing to write over the input")
    stats = tmp_path / "missing" / "dir" / "s.json"
    r = _vehicle("--tlog", str(tlog), "--force", "--stats-file", str(stats))
    assert r.returncode == 0, r.stderr
    assert tlog.stat().st_size > 1000 and tlog.read_bytes()[:18] != b"yesterday's flight"
    assert _strict_json(stats.read_text())["event"] == "stats"
    assert _leftovers(tmp_path) == [] and _leftovers(stats.parent) == []
    r = _vehicle("--stats-file", str(stats))
    assert r.returncode == 2
    _one_line(r, "exists (use --force")


def _frame() -> bytes:
    from pymavlink.dialects.v20 import common as m2
    mav = m2.MAVLink(None, srcSystem=1, srcComponent=1)
    return mav.heartbeat_encode(2, 12, 0, 0, 3).pack(mav)


def test_rotation_deletes_only_the_files_it_made(tmp_path):
    path = tmp_path / "run.tlog"
    old = rotated_path(path, 2)
    old.write_bytes(b"an earlier run's rotated log")
    with pytest.raises(OutputError, match="earlier run"):
        RotatingTlogWriter(path, max_bytes=300, keep=2)
    assert not path.exists()
    frame = _frame()
    rec = len(frame) + 8
    w = RotatingTlogWriter(path, max_bytes=300, keep=2, buffer_bytes=1, force=True)
    for k in range(300 // rec + 1):  # one rotation: run.tlog -> run.1.tlog
        w.write_frame(frame, 1.7e9 + k)
    assert w.stats["rotations"] == 1
    assert old.read_bytes() == b"an earlier run's rotated log"  # not touched by rotation
    for k in range(10 * (300 // rec)):  # many: our files shift onto run.2 (--force allowed)
        w.write_frame(frame, 1.8e9 + k)
    w.close()
    st = w.stats
    files = w.files()
    assert old.read_bytes()[:8] != b"an earli"
    assert st["bytes_written"] == sum(p.stat().st_size for p in files) + st["bytes_deleted"]


def test_tlog_writer_refuses_an_existing_file_unless_forced(tmp_path):
    path = tmp_path / "g.tlog"
    path.write_bytes(b"keep")
    with pytest.raises(OutputError, match="exists"):
        TlogWriter(path)
    assert path.read_bytes() == b"keep"
    with TlogWriter(path, force=True) as w:
        w.write_frame(_frame(), 1.7e9)
    assert sum(1 for _ in iter_tlog(path)) == 1
    with TlogWriter(os.devnull) as w:  # a device holds nothing to lose: written, not refused
        w.write_frame(_frame(), 1.7e9)


def test_a_stopped_vehicle_leaves_no_stderr_file(tmp_path):
    """Issue 20 item 14: every launched vehicle (demo, fleet, plugin) left an empty
    quadsto-vehicle-*.err in the temporary folder."""
    from gcs_tools.sitl import start_vehicle
    v = start_vehicle(out_dir=tmp_path)
    err = Path(v.handle.err_path)
    assert err.exists() and err.parent == Path(tempfile.gettempdir())
    v.stop()
    assert not err.exists() and v.handle.err_kept is None
    assert isinstance(v.handle.stderr(), str)  # its text outlives the file


def test_a_failed_vehicle_keeps_its_stderr_and_says_where(tmp_path, capsys):
    from vehicle.launch import VehicleHandle
    fd, err_path = tempfile.mkstemp(prefix="quadsto-vehicle-", suffix=".err")
    with os.fdopen(fd, "w") as err:
        proc = subprocess.Popen([sys.executable, "-c", "import sys; print('boom', "
                                 "file=sys.stderr); sys.exit(3)"], stdout=subprocess.PIPE,
                                stderr=err, text=True)
    h = VehicleHandle(proc, err_path, owns_err_file=True)
    try:
        proc.wait(30)
        h.stop()
        assert h.err_kept == err_path and Path(err_path).read_text().strip() == "boom"
        assert f"kept in {err_path}" in capsys.readouterr().err
    finally:
        Path(err_path).unlink(missing_ok=True)  # the test's own


def test_a_stderr_file_the_handle_did_not_make_is_never_removed(tmp_path):
    """A caller's stderr path (a test passed os.devnull: as root, unlinking it removed the
    machine's /dev/null) stays whatever happens: only launch_vehicle's own file is removed."""
    from vehicle.launch import VehicleHandle
    mine = tmp_path / "mine.err"
    for path in (str(mine), os.devnull):
        with open(path, "w") as err:
            proc = subprocess.Popen([sys.executable, "-c", "pass"], stdout=subprocess.PIPE,
                                    stderr=err, text=True)
        h = VehicleHandle(proc, path)
        proc.wait(30)
        h.stop()
        assert os.path.exists(path)
    assert mine.is_file() and stat.S_ISCHR(os.stat(os.devnull).st_mode)


# ------------------------------------------------- the commands' run folders and files

@pytest.mark.parametrize("argv", [
    ("-m", "quadsto_sitl.cli", "demo", "--out"),
    ("-m", "quadsto_sitl.cli", "fleet", "--vehicles", "1", "--out"),
    ("-m", "quadsto_sitl.cli", "paper", "--out"),
    ("-m", "quadsto_sitl.cli", "simulate", "--out"),
])
def test_an_existing_run_folder_is_refused_before_anything_runs(tmp_path, argv):
    out = tmp_path / "run"
    out.mkdir()
    (out / "vehicle.tlog").write_bytes(b"an earlier flight")
    r = _run(*argv, str(out), timeout_s=120)
    assert r.returncode == 2
    _one_line(r, "exists (use --force")
    assert (out / "vehicle.tlog").read_bytes() == b"an earlier flight"
    assert sorted(p.name for p in out.iterdir()) == ["vehicle.tlog"]


def test_simulate_out_replaced_with_force_and_never_over_its_scenario(tmp_path):
    scen = tmp_path / "s.toml"
    scen.write_text('[sim]\nduration_s = 0.5\n')
    r = _run("-m", "quadsto_sitl.cli", "simulate", "--scenario", str(scen), "--out", str(scen),
             "--force")
    assert r.returncode == 2
    _one_line(r, "refusing to write over the input")
    assert scen.read_text() == '[sim]\nduration_s = 0.5\n'

    out = tmp_path / "run"
    out.mkdir()
    (out / "run.json").write_text("old")
    r = _run("-m", "quadsto_sitl.cli", "simulate", "--set", "sim.duration_s=0.5", "--out", str(out),
             "--force", "--json")
    assert r.returncode == 0, r.stderr
    assert _strict_json((out / "run.json").read_text())["steps"] > 0
    assert (out / "tracking.png").stat().st_size > 0 and _leftovers(tmp_path) == []


def test_daemon_log_and_disturb_schema_out(tmp_path):
    old = tmp_path / "run.csv"
    old.write_text("an earlier run\n")
    r = _run("-m", "quadsto_sitl.cli", "offboard", "--connect", "udpin:127.0.0.1:0", "--log",
             str(old), "--duration-s", "1")
    assert r.returncode == 2
    _one_line(r, "--log", "exists (use --force")
    assert old.read_text() == "an earlier run\n"
    schema = tmp_path / "schema.json"
    schema.write_text("mine")
    r = _run("-m", "gcs_tools.cli", "disturb", "schema", "--out", str(schema))
    assert r.returncode == 2 and schema.read_text() == "mine"
    _one_line(r, "exists")
    r = _run("-m", "gcs_tools.cli", "disturb", "schema", "--out", str(schema), "--force")
    assert r.returncode == 0 and "$schema" in _strict_json(schema.read_text())


# ------------------------------------------------------------------- the source itself

# What may delete, rename over, or truncate a path outside safe_output, and why.
ALLOWED = {
    ("quadsto_sitl/mavwire/rotating_tlog.py", "os.unlink(self.path)"):
        "keep=0 rotation: the live file this writer created (or truncated under --force)",
    ("quadsto_sitl/mavwire/rotating_tlog.py", "oldest.unlink()"):
        "a rotated file this writer made (it is in self._mine)",
    ("quadsto_sitl/mavwire/rotating_tlog.py", "os.replace(src, dst"):
        "rotation shifts this writer's own rotated files",
    ("quadsto_sitl/mavwire/rotating_tlog.py", "os.replace(self.path, dst"):
        "rotation: the live file becomes PATH.1 (an earlier run's only under --force)",
    ("quadsto_sitl/figures.py", "fig.savefig(tmp"): "into safe_output.atomic_path's temporary",
    ("quadsto_sitl/cli.py", "np.savez_compressed(out /"):
        "into safe_output.atomic_dir's temporary folder",
    ("vehicle/launch.py", "os.unlink(self.err_path)"):
        "the stderr file launch_vehicle made with mkstemp",
    ("vehicle/launch.py", 'os.fdopen(fd, "w")'): "the descriptor mkstemp just made",
    ("vehicle/zenoh_channel.py", 'open(out_fd, "w"'): "a duplicated stdout descriptor, no path",
    ("quadsto_sitl/sweep/report.py", "fig.savefig(tmp"):
        "into safe_output.atomic_path's temporary",
}
DANGEROUS = re.compile(
    r"\.unlink\(|os\.unlink\(|os\.remove\(|rmtree\(|\.rmdir\(|os\.replace\(|\.rename\("
    r"|open\([^)]*['\"](w|wb|w\+|wt|a|ab)['\"]|\.write_text\(|\.write_bytes\(|savefig\("
    r"|to_parquet\(|O_TRUNC|np\.save(z|z_compressed)?\(")


def test_no_writer_bypasses_safe_output():
    """Issue 20's "done when": no unlink, rmtree or truncating open (nor a rename over, a
    write_text, a savefig ...) on a user-named path outside quadsto_sitl/safe_output.py, save
    the exceptions above, each with its reason."""
    hits = []
    for pkg in ("quadsto_sitl", "vehicle", "gcs_tools"):
        for path in sorted((ROOT / pkg).rglob("*.py")):
            rel = path.relative_to(ROOT).as_posix()
            if rel == "quadsto_sitl/safe_output.py":
                continue
            for n, line in enumerate(path.read_text().splitlines(), 1):
                code = line.split("#")[0]
                if DANGEROUS.search(code) and not any(
                        f == rel and s in code for f, s in ALLOWED):
                    hits.append(f"{rel}:{n}: {line.strip()}")
    assert not hits, "writers outside safe_output:\n" + "\n".join(hits)

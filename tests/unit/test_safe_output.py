"""The one writer (quadsto_sitl.safe_output): atomic rename, inputs and existing outputs
refused, nothing it did not create ever removed."""

import json
import math
import os

import pytest

from quadsto_sitl.jsonout import NONFINITE_KEY, dumps
from quadsto_sitl.safe_output import (OutputError, atomic_dir, atomic_file, atomic_path,
                                      check_target, open_stream, remove_stale_temporaries,
                                      write_text)


def _listing(d):
    return sorted(str(p.relative_to(d)) for p in d.rglob("*"))


def test_file_written_whole_and_no_temporary_left(tmp_path):
    out = tmp_path / "a.mcap"
    with atomic_file(out) as fh:
        fh.write(b"x" * 10)
        assert not out.exists()  # nothing at the target until the block ends
    assert out.read_bytes() == b"x" * 10
    assert _listing(tmp_path) == ["a.mcap"]


def test_failure_leaves_the_existing_target_as_it_was(tmp_path):
    out = tmp_path / "keep.json"
    out.write_text("old")
    with pytest.raises(RuntimeError):
        with atomic_file(out, force=True) as fh:
            fh.write(b"half")
            raise RuntimeError("killed half way")
    assert out.read_text() == "old"
    assert _listing(tmp_path) == ["keep.json"]


@pytest.mark.parametrize("spelling", ["same", "dotdot", "symlink"])
def test_an_input_is_refused_however_spelled(tmp_path, spelling):
    src = tmp_path / "flight.tlog"
    src.write_bytes(b"precious")
    (tmp_path / "sub").mkdir()
    out = {"same": src, "dotdot": tmp_path / "sub" / ".." / "flight.tlog",
           "symlink": tmp_path / "link.tlog"}[spelling]
    if spelling == "symlink":
        out.symlink_to(src)
    for force in (False, True):
        with pytest.raises(OutputError, match="input"):
            with atomic_file(out, inputs=[src], force=force) as fh:
                fh.write(b"")
    assert src.read_bytes() == b"precious"


def test_a_folder_holding_an_input_is_refused(tmp_path):
    src = tmp_path / "d" / "flight.tlog"
    src.parent.mkdir()
    src.write_bytes(b"precious")
    with pytest.raises(OutputError, match="input"):
        with atomic_dir(tmp_path / "d", inputs=[src], force=True):
            pass
    assert src.read_bytes() == b"precious"


def test_existing_output_needs_force(tmp_path):
    out = tmp_path / "r.md"
    out.write_text("mine")
    with pytest.raises(OutputError, match="--force"):
        write_text(out, "new")
    assert out.read_text() == "mine"
    write_text(out, "new", force=True)
    assert out.read_text() == "new"


def test_wrong_kind_and_a_file_as_parent(tmp_path):
    (tmp_path / "afile.txt").write_text("x")
    with pytest.raises(OutputError, match="not a folder"):
        check_target(tmp_path / "afile.txt" / "sub", kind="dir")
    with pytest.raises(OutputError, match="is a file"):
        check_target(tmp_path / "afile.txt", kind="dir", force=True)
    (tmp_path / "d").mkdir()
    with pytest.raises(OutputError, match="is a folder"):
        check_target(tmp_path / "d", kind="file", force=True)
    assert (tmp_path / "afile.txt").read_text() == "x"


def test_dir_new_is_renamed_whole_and_failure_removes_only_ours(tmp_path):
    out = tmp_path / "csv"
    with atomic_dir(out) as d:
        (d / "a.csv").write_text("1")
        assert not out.exists()
    assert _listing(out) == ["a.csv"]
    with pytest.raises(RuntimeError):
        with atomic_dir(tmp_path / "csv2") as d:
            (d / "b.csv").write_text("1")
            raise RuntimeError
    assert _listing(tmp_path) == ["csv", "csv/a.csv"]


def test_dir_force_replaces_its_files_and_keeps_the_users(tmp_path):
    out = tmp_path / "report"
    out.mkdir()
    (out / "notes.txt").write_text("the user's")
    (out / "report.md").write_text("old")
    with atomic_dir(out, force=True) as d:
        (d / "report.md").write_text("new")
    assert (out / "notes.txt").read_text() == "the user's"
    assert (out / "report.md").read_text() == "new"
    assert _listing(tmp_path) == ["report", "report/notes.txt", "report/report.md"]


def test_atomic_path_keeps_the_suffix(tmp_path):
    with atomic_path(tmp_path / "fig.png") as tmp:
        assert tmp.suffix == ".png" and tmp.parent == tmp_path
        tmp.write_bytes(b"png")
    assert (tmp_path / "fig.png").read_bytes() == b"png"


def test_open_stream_never_truncates_without_force(tmp_path):
    log = tmp_path / "run.tlog"
    log.write_bytes(b"old frames")
    with pytest.raises(OutputError, match="--force"):
        open_stream(log)
    assert log.read_bytes() == b"old frames"
    with open_stream(log, force=True) as fh:
        fh.write(b"new")
    assert log.read_bytes() == b"new"
    with open_stream(tmp_path / "new.tlog") as fh:
        fh.write(b"n")
    assert (tmp_path / "new.tlog").read_bytes() == b"n"


def test_empty_path_refused():
    with pytest.raises(OutputError):
        check_target("")


@pytest.mark.parametrize("value, word", [(math.nan, "nan"), (math.inf, "inf"),
                                         (-math.inf, "-inf")])
def test_json_nonfinite_is_null_with_a_reason(value, word):
    import numpy as np
    text = dumps({"ok": 1.5, "m": {"x": [1.0, value]}, "a": np.array([value]),
                  "s": np.float64(value)})
    doc = json.loads(text)  # strict: json.loads accepts NaN, so check the text too
    assert "NaN" not in text and "Infinity" not in text
    assert doc["m"]["x"] == [1.0, None] and doc["a"] == [None] and doc["s"] is None
    assert doc[NONFINITE_KEY] == {"m.x[1]": word, "a[0]": word, "s": word}
    assert doc["ok"] == 1.5


def test_json_finite_has_no_reason_key():
    assert json.loads(dumps({"a": [1, 2.5, True, None, "x"]})) == {"a": [1, 2.5, True, None, "x"]}


def test_sigterm_unwinds_an_atomic_write(tmp_path):
    """`kill PID` during a command's write: SystemExit, the temporary removed, no target."""
    import signal
    import threading
    if threading.current_thread() is not threading.main_thread():
        pytest.skip("signals are delivered to the main thread only")
    from quadsto_sitl.safe_output import sigterm_as_exit
    with pytest.raises(SystemExit) as exc:
        with sigterm_as_exit(), atomic_file(tmp_path / "out.bin") as fh:
            fh.write(b"half")
            os.kill(os.getpid(), signal.SIGTERM)
    assert exc.value.code == 128 + signal.SIGTERM
    assert list(tmp_path.iterdir()) == []
    assert signal.getsignal(signal.SIGTERM) is not None  # the previous handler is back


def test_outputs_get_the_umask_mode_and_devices_are_not_refused(tmp_path):
    old = os.umask(0o022)
    os.umask(old)
    write_text(tmp_path / "a.txt", "x")
    with atomic_dir(tmp_path / "d") as d:
        write_text(d / "b.txt", "y")
    assert (tmp_path / "a.txt").stat().st_mode & 0o777 == 0o666 & ~old
    assert (tmp_path / "d").stat().st_mode & 0o777 == 0o777 & ~old
    with open_stream(os.devnull) as fh:  # exists, but a device: nothing to lose
        fh.write(b"gone")


def test_stale_temporaries_of_ours_are_removed_and_nothing_else(tmp_path):
    ours = [tmp_path / ".00003.6gk85mmn.tmp.parquet", tmp_path / ".12.abcdefgh.tmp.parquet"]
    others = [tmp_path / "00003.parquet", tmp_path / ".00003.toolong12.tmp.parquet",
              tmp_path / ".runs.6gk85mmn.tmp.parquet", tmp_path / ".00003.6gk85mmn.tmp.csv",
              tmp_path / "notes.6gk85mmn.tmp.parquet"]
    for p in ours + others:
        p.write_bytes(b"x")
    (tmp_path / ".7.6gk85mmn.tmp.parquet").mkdir()  # a folder of that name is not ours
    removed = remove_stale_temporaries(tmp_path, r"\d+", ".parquet")
    assert sorted(removed) == sorted(ours)
    assert all(p.exists() for p in others) and not any(p.exists() for p in ours)
    assert (tmp_path / ".7.6gk85mmn.tmp.parquet").is_dir()
    assert remove_stale_temporaries(tmp_path / "missing", r"\d+", ".parquet") == []


def test_a_killed_writer_leaves_a_temporary_the_cleaner_recognises(tmp_path):
    import subprocess
    import sys
    code = ("import os, signal, sys; from quadsto_sitl.safe_output import atomic_file\n"
            "with atomic_file(sys.argv[1]) as fh:\n"
            "    fh.write(b'half'); fh.flush(); os.kill(os.getpid(), signal.SIGKILL)\n")
    subprocess.run([sys.executable, "-c", code, str(tmp_path / "00007.parquet")], timeout=60)
    left = list(tmp_path.iterdir())
    assert len(left) == 1 and not (tmp_path / "00007.parquet").exists()
    assert remove_stale_temporaries(tmp_path, r"\d+", ".parquet") == left
    assert list(tmp_path.iterdir()) == []


def test_a_device_target_is_written_as_it_is_never_replaced(tmp_path):
    import stat
    before = os.stat(os.devnull)
    with atomic_file(os.devnull) as fh:  # exists, a device: no --force needed, nothing renamed
        fh.write(b"into the void")
    write_text(os.devnull, "again", force=True)
    after = os.stat(os.devnull)
    assert stat.S_ISCHR(after.st_mode) and after.st_ino == before.st_ino
    fifo = tmp_path / "pipe"
    os.mkfifo(fifo)
    sock_like = tmp_path / "sock"
    import socket
    s = socket.socket(socket.AF_UNIX)
    try:
        s.bind(str(sock_like))
        with pytest.raises(OutputError, match="not a regular file"):
            write_text(sock_like, "x", force=True)
        assert stat.S_ISSOCK(os.lstat(sock_like).st_mode)
    finally:
        s.close()
    assert stat.S_ISFIFO(os.lstat(fifo).st_mode)

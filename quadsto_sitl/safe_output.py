"""The one writer behind every file and folder a command writes.

Exports, reports, sweeps, figures, stats files and logs all go through here, so the rules hold
for each of them at once:

- a finished output is written under a temporary name beside its target and renamed into
  place when complete (``atomic_file``, ``atomic_dir``): a killed writer leaves the target as
  it was, plus at most its own hidden ``.NAME.*.tmp`` temporary;
- an output that is one of the command's inputs, contains one, or lies inside one is refused
  (``OutputError``), whatever the spelling of the path (symlinks and ``..`` resolved);
- an existing output is refused unless ``force=True`` (the commands' ``--force``); with it, a
  file is replaced whole and a folder gets the new files, each replaced whole, while files of
  the folder this writer does not produce are left alone;
- nothing this module did not create is unlinked: it removes only its own temporaries.

Streamed logs (a tlog, the daemon's CSV, which must survive a killed process as far as they
got) are opened with ``open_stream``: created new, or with ``force`` truncated, never silently
(a device or a FIFO, which holds nothing to lose, is opened as it is). A command wraps its
writing in ``sigterm_as_exit`` so that ``kill PID`` unwinds like Ctrl-C and removes the
temporary; only SIGKILL can leave one (hidden, beside the target; never a partial target).
Outputs get the mode a plain ``open`` would give them (the umask's), not mkstemp's 0600.
"""

from __future__ import annotations

import contextlib
import os
import re
import shutil
import signal
import stat
import tempfile
import threading
from collections.abc import Iterable, Iterator
from pathlib import Path
from typing import IO

from .errors import OutputError

__all__ = ["OutputError", "atomic_dir", "atomic_file", "atomic_path", "check_target",
           "open_stream", "remove_stale_temporaries", "sigterm_as_exit", "write_bytes",
           "write_text"]

PathLike = str | os.PathLike


def _resolved(p: PathLike) -> Path:
    return Path(os.path.abspath(os.path.realpath(os.fspath(p))))


def _within(inner: Path, outer: Path) -> bool:
    return inner == outer or outer in inner.parents


def check_target(target: PathLike, *, inputs: Iterable[PathLike] = (), force: bool = False,
                 kind: str = "file", what: str = "--out") -> Path:
    """Check that `target` may be written as a `kind` ("file" or "dir") and return it.

    Raises OutputError when it is (or contains, or lies inside) an input, when it exists and
    `force` is false, when it exists as the other kind, or when its parent is not a folder.
    Missing parent folders are created (an empty folder destroys nothing)."""
    if kind not in ("file", "dir"):
        raise ValueError(f"kind must be 'file' or 'dir', got {kind!r}")
    target = Path(os.fspath(target))
    if str(target) in ("", "."):
        raise OutputError(f"{what} {str(target)!r}: not a usable output path")
    real = _resolved(target)
    for src in inputs:
        src_real = _resolved(src)
        if _within(src_real, real) or _within(real, src_real):
            raise OutputError(f"{what} {target}: refusing to write over the input {src}")
    if target.is_symlink() and not force:
        raise OutputError(f"{what} {target}: exists (a symlink; use --force to replace it)")
    if os.path.lexists(target):
        is_dir = target.is_dir()
        if kind == "file" and is_dir:
            raise OutputError(f"{what} {target}: is a folder, not a file")
        if kind == "dir" and not is_dir:
            raise OutputError(f"{what} {target}: is a file, not a folder")
        if not force:
            raise OutputError(f"{what} {target}: exists (use --force to replace it)")
    parent = real.parent
    for anc in [parent, *parent.parents]:
        if anc.exists():
            if not anc.is_dir():
                raise OutputError(f"{what} {target}: {anc} is not a folder")
            break
    try:
        parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise OutputError(f"{what} {target}: cannot create {parent} ({exc.strerror})") from None
    return target


def _is_device(target: PathLike) -> bool:
    """An existing character device or FIFO (followed through symlinks): no data to lose."""
    try:
        mode = os.stat(target).st_mode
    except OSError:
        return False
    return stat.S_ISCHR(mode) or stat.S_ISFIFO(mode)


def _umask() -> int:
    old = os.umask(0o022)
    os.umask(old)
    return old


# mkstemp/mkdtemp make 0600/0700; an output gets the mode a plain open() would have given it
_FILE_MODE, _DIR_MODE = 0o666 & ~_umask(), 0o777 & ~_umask()


def _tmp_name(target: Path) -> tuple[str, str]:
    # hidden, beside the target, keeping the suffix (matplotlib picks the format from it)
    return f".{target.stem}.", f".tmp{target.suffix}"


@contextlib.contextmanager
def atomic_file(target: PathLike, *, inputs: Iterable[PathLike] = (), force: bool = False,
                mode: str = "wb", what: str = "--out", encoding: str | None = None
                ) -> Iterator[IO]:
    """Open a temporary file beside `target` for writing; rename it onto `target` when the
    block ends without an exception, else delete it (the target is untouched either way)."""
    if mode not in ("w", "wb"):
        raise ValueError(f"mode must be 'w' or 'wb', got {mode!r}")
    with atomic_path(target, inputs=inputs, force=force, what=what) as tmp:
        kw = {"encoding": encoding or "utf-8", "newline": ""} if mode == "w" else {}
        with open(tmp, mode, **kw) as fh:
            yield fh
            fh.flush()
            if stat.S_ISREG(os.fstat(fh.fileno()).st_mode):  # a device cannot be synced
                os.fsync(fh.fileno())


@contextlib.contextmanager
def atomic_path(target: PathLike, *, inputs: Iterable[PathLike] = (), force: bool = False,
                what: str = "--out") -> Iterator[Path]:
    """A temporary path beside `target` (created, empty) for a library that wants a file name
    (matplotlib, pyarrow); renamed onto `target` when the block ends without an exception.
    An existing character device or pipe (/dev/null) is written as it is: renaming a file
    onto it would replace the device node itself (as root, the machine's /dev/null)."""
    if _is_device(target):
        check_target(target, inputs=inputs, force=True, kind="file", what=what)
        yield Path(target)
        return
    target = check_target(target, inputs=inputs, force=force, kind="file", what=what)
    if os.path.lexists(target) and not os.path.islink(target) and not os.path.isfile(target):
        raise OutputError(f"{what} {target}: not a regular file; refusing to replace it")
    prefix, suffix = _tmp_name(target)
    fd, name = tempfile.mkstemp(prefix=prefix, suffix=suffix, dir=_resolved(target).parent)
    os.fchmod(fd, _FILE_MODE)
    os.close(fd)
    tmp = Path(name)
    try:
        yield tmp
        os.replace(tmp, target)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            tmp.unlink()  # ours: created by mkstemp above
        raise


@contextlib.contextmanager
def atomic_dir(target: PathLike, *, inputs: Iterable[PathLike] = (), force: bool = False,
               what: str = "--out") -> Iterator[Path]:
    """A temporary folder beside `target` to fill; when the block ends without an exception
    it becomes `target` (renamed whole if `target` did not exist; with `force` into an existing
    folder each produced file replaces its namesake whole). On an exception it is removed."""
    target = check_target(target, inputs=inputs, force=force, kind="dir", what=what)
    prefix, _ = _tmp_name(target)
    tmp = Path(tempfile.mkdtemp(prefix=prefix, suffix=".tmp", dir=_resolved(target).parent))
    os.chmod(tmp, _DIR_MODE)
    try:
        yield tmp
        if not target.exists():
            os.rename(tmp, target)
            return
        for src in sorted(tmp.rglob("*")):
            rel = src.relative_to(tmp)
            dst = target / rel
            if src.is_dir():
                if dst.exists() and not dst.is_dir():
                    raise OutputError(f"{what} {target}: {dst} is a file, not a folder")
                dst.mkdir(exist_ok=True)
            else:
                if dst.is_dir():
                    raise OutputError(f"{what} {target}: {dst} is a folder, not a file")
                os.replace(src, dst)
    finally:
        if tmp.exists():
            shutil.rmtree(tmp)  # ours: created by mkdtemp above, never the target


_TMP_RE = re.compile(r"^\.(?P<stem>.*)\.[a-z0-9_]{8}\.tmp(?P<suffix>(\.[^.]*)?)$")


def remove_stale_temporaries(folder: PathLike, stem_re: str, suffix: str) -> list[Path]:
    """Remove, from `folder`, the temporaries a killed writer of ours left for targets named
    STEM + `suffix` with STEM matching the regular expression `stem_re` whole: files named
    ``.STEM.XXXXXXXX.tmpSUFFIX``, as ``atomic_path`` names them. Returns what it removed. Only
    regular files of exactly that form are touched (a resumed sweep calls this for the chunk
    files it is about to write again)."""
    stem = re.compile(stem_re)
    removed: list[Path] = []
    folder = Path(folder)
    if not folder.is_dir():
        return removed
    with os.scandir(folder) as it:
        for e in it:
            m = _TMP_RE.match(e.name)
            if (m and m["suffix"] == suffix and stem.fullmatch(m["stem"])
                    and e.is_file(follow_symlinks=False)):
                with contextlib.suppress(FileNotFoundError):
                    os.unlink(e.path)
                removed.append(Path(e.path))
    return removed


def write_bytes(target: PathLike, data: bytes, **kw) -> Path:
    """Write `data` to `target` atomically (the rules of ``atomic_file``)."""
    with atomic_file(target, mode="wb", **kw) as fh:
        fh.write(data)
    return Path(target)


def write_text(target: PathLike, text: str, **kw) -> Path:
    """Write `text` (UTF-8) to `target` atomically (the rules of ``atomic_file``)."""
    return write_bytes(target, text.encode("utf-8"), **kw)


def open_stream(target: PathLike, *, inputs: Iterable[PathLike] = (), force: bool = False,
                what: str = "--out", buffering: int = -1) -> IO[bytes]:
    """Open a log that is written as it goes (binary): a new file, or with `force` an existing
    file truncated. Refuses an input, a folder and (without `force`) an existing file. An
    existing device or pipe (/dev/null, a FIFO a viewer reads) holds no data to lose: it is
    opened as it is, not truncated."""
    if _is_device(target):
        check_target(target, inputs=inputs, force=True, kind="file", what=what)
        return open(target, "wb", buffering=buffering)  # a device: nothing truncated
    target = check_target(target, inputs=inputs, force=force, kind="file", what=what)
    flags = os.O_WRONLY | os.O_CREAT | (os.O_TRUNC if force else os.O_EXCL)
    try:
        fd = os.open(target, flags, 0o644)
    except FileExistsError:
        raise OutputError(f"{what} {target}: exists (use --force to replace it)") from None
    return os.fdopen(fd, "wb", buffering=buffering)


@contextlib.contextmanager
def sigterm_as_exit(code: int = 128 + signal.SIGTERM) -> Iterator[None]:
    """Within the block SIGTERM raises SystemExit(`code`) in the main thread, so a command
    stopped by `kill PID` unwinds like Ctrl-C: its temporaries are removed and the target is
    left as it was (SIGKILL cannot be caught: it leaves the hidden temporary beside the
    target, never a partial target). Elsewhere than in the main thread, a no-op."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def _exit(signum, frame):
        raise SystemExit(code)

    previous = signal.signal(signal.SIGTERM, _exit)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)

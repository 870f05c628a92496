"""`quadsto-vehicle --config FILE.toml` (every option, flags override) and the tlog size cap.

The config: shipped examples load, the file's values hold unless a flag overrides them, the
complete example names every option, bad keys/tables/types are one-line errors naming the
file and the key with the close name. The cap: rotated files each a whole readable tlog at
most the cap, the newest records kept in order, and bytes_written == bytes on disk + deleted,
with a full disk counted as dropped; then on a real vehicle process from a --config file.
"""

from __future__ import annotations

import json
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

from gcs_tools.tlog import TlogStats, iter_tlog
from quadsto_sitl.mavwire.rotating_tlog import RotatingTlogWriter, rotated_path
from vehicle import cli
from vehicle.config_file import options

EXAMPLES = Path(__file__).resolve().parents[2] / "examples" / "vehicle"


def _heartbeat() -> bytes:
    from pymavlink.dialects.v20 import common as m2
    mav = m2.MAVLink(None, srcSystem=1, srcComponent=1)
    return bytes(mav.heartbeat_encode(2, 12, 0, 0, 3).pack(mav))


def _parse(*argv: str):
    return cli.parse_with_config(cli.build_parser(), list(argv))


def test_shipped_examples_load_and_flags_override():
    ns = _parse("--config", str(EXAMPLES / "lockstep-daemon.toml"))
    assert (ns.clock, ns.control_ms, ns.physics_hz, ns.sensors) == ("lockstep", 1, 4000,
                                                                     "partial")
    assert (ns.tlog, ns.tlog_max_mb, ns.tlog_keep) == ("vehicle.tlog", 50.0, 3)
    ns = _parse("--config", str(EXAMPLES / "lockstep-daemon.toml"), "--control-ms", "2",
                "--clock", "realtime")
    assert (ns.clock, ns.control_ms, ns.physics_hz) == ("realtime", 2, 4000)
    ns = _parse("--config", str(EXAMPLES / "realtime-gcs.toml"))
    assert ns.noise_position_m == 0.01 and ns.failsafe == "land" and ns.seed == 1
    cli.config_from_args(ns)  # a valid VehicleConfig


def test_the_complete_example_holds_every_option_at_its_default():
    parser = cli.build_parser()
    data = tomllib.loads((EXAMPLES / "every-option.toml").read_text())
    flat = {k: v for t in data.values() if isinstance(t, dict) for k, v in t.items()}
    flat |= {k: v for k, v in data.items() if not isinstance(v, dict)}
    text = (EXAMPLES / "every-option.toml").read_text()
    missing = [d for d in options(parser) if d not in flat and f"# {d} = (unset)" not in text]
    assert not missing, (f"options missing from examples/vehicle/every-option.toml: {missing}; "
                         f"regenerate it with quadsto-vehicle --dump-config")
    defaults = parser.parse_args([])
    assert all(getattr(defaults, k) == v for k, v in flat.items())
    loaded = vars(_parse("--config", str(EXAMPLES / "every-option.toml")))
    assert loaded.pop("config").endswith("every-option.toml")
    assert loaded == {k: v for k, v in vars(defaults).items() if k != "config"}


def test_dump_config_round_trips(tmp_path):
    ns = _parse("--clock", "lockstep", "--control-ms", "1", "--tlog", "x.tlog",
                "--tlog-max-mb", "2.5", "--no-zenoh", "--home", "47.1,8.5,400")
    f = tmp_path / "dumped.toml"
    f.write_text(cli.config_file_text(cli.build_parser(), ns))
    again = vars(_parse("--config", str(f)))
    assert again.pop("config") == str(f)
    assert again == {k: v for k, v in vars(ns).items() if k != "config"}


@pytest.mark.parametrize("text, message", [
    ("contrl_ms = 1\n", "unknown option 'contrl_ms' (did you mean 'control_ms'?)"),
    ("[clok]\nclock = 'lockstep'\n", "unknown table [clok] (did you mean 'clock'?)"),
    ("[logs]\nclock = 'lockstep'\n", "[logs] clock: belongs in [clock]"),
    ("control_ms = 1.5\n", "control_ms must be an integer"),
    ("control_ms = true\n", "control_ms must be a number"),
    ("no_zenoh = 'yes'\n", "no_zenoh must be true or false"),
    ("clock = 'lockstp'\n", "clock is 'lockstp' (did you mean 'lockstep'?)"),
    ("tlog = 3\n", "tlog must be text"),
    ("control_ms = 1\n[clock]\ncontrol_ms = 2\n", "given twice"),
    ("clock = \n", "not valid TOML"),
])
def test_bad_config_is_one_line_naming_file_and_key(tmp_path, text, message):
    f = tmp_path / "v.toml"
    f.write_text(text)
    r = subprocess.run([sys.executable, "-m", "vehicle.cli", "--config", str(f)],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 2, r.stderr
    assert message in r.stderr and str(f) in r.stderr, r.stderr
    assert len(r.stderr.strip().splitlines()) == 1 and "Traceback" not in r.stderr


def test_cap_rotates_whole_tlogs_and_counts_every_byte(tmp_path):
    path = tmp_path / "run.tlog"
    frame, rec = _heartbeat(), len(_heartbeat()) + 8
    per_file = 1000 // rec
    w = RotatingTlogWriter(path, max_bytes=1000, keep=2, buffer_bytes=300)
    for k in range(500):
        w.write_frame(frame, 1.7e9 + k * 1e-3)
    w.close()
    st = w.stats
    files = w.files()
    assert [p.name for p in files] == ["run.tlog", "run.1.tlog", "run.2.tlog"]
    sizes = [p.stat().st_size for p in files]
    assert all(s <= 1000 and s % rec == 0 for s in sizes)
    assert st["frames"] == 500 and st["bytes_written"] == 500 * rec
    assert st["bytes_written"] == sum(sizes) + st["bytes_deleted"]
    assert st["rotations"] == 499 // per_file and st["bytes_rotated"] == \
        st["rotations"] * per_file * rec
    assert st["frames_dropped"] == st["bytes_dropped"] == 0
    # each file is a whole tlog; together they hold the newest records, in order
    times = []
    for p in reversed(files):
        ts = TlogStats()
        times += [t for t, _ in iter_tlog(p, ts)]
        assert ts.skipped_bytes == ts.truncated_tail_bytes == 0
    assert len(times) == sum(sizes) // rec and times == sorted(times)
    assert times[-1] == pytest.approx(1.7e9 + 0.499, abs=1e-6)


def test_keep_zero_and_a_full_disk(tmp_path):
    frame = _heartbeat()
    rec = len(frame) + 8
    w = RotatingTlogWriter(tmp_path / "z.tlog", max_bytes=100, keep=0, buffer_bytes=1)
    for k in range(10):
        w.write_frame(frame, 1.7e9 + k)
    w.close()
    assert w.stats["bytes_written"] == 10 * rec == (tmp_path / "z.tlog").stat().st_size \
        + w.stats["bytes_deleted"]
    assert w.files() == [tmp_path / "z.tlog"]
    full = RotatingTlogWriter("/dev/full", buffer_bytes=100)
    for k in range(10):
        full.write_frame(frame, 1.7e9 + k)
    full.close()
    st = full.stats
    assert st["frames_dropped"] == 10 and st["bytes_dropped"] == 10 * rec and st["frames"] == 0
    assert "No space left on device" in st["last_error"]


def test_vehicle_from_a_config_file_caps_its_tlog(tmp_path):
    tlog = tmp_path / "v.tlog"
    cfg = tmp_path / "v.toml"
    cfg.write_text(f'[clock]\nclock = "realtime"\nmax_wall_s = 3.0\ncontrol_ms = 1\n'
                   f'[logs]\ntlog = "{tlog}"\ntlog_max_mb = 0.05\ntlog_keep = 2\n')
    r = subprocess.run([sys.executable, "-m", "vehicle.cli", "--config", str(cfg), "--no-zenoh",
                        "--gcs-bind", "127.0.0.1:0", "--offboard-bind", "127.0.0.1:0",
                        "--gcs-target", "127.0.0.1:9", "--offboard-target", "127.0.0.1:9"],
                       capture_output=True, text=True, timeout=90)  # ends by max_wall_s
    assert r.returncode == 0, r.stderr
    ready, stats = (json.loads(line) for line in r.stdout.splitlines()[-2:])
    assert ready["clock"] == "realtime" and ready["control_ms"] == 1 and ready["tlog"]
    t = stats["tlog"]
    files = [p for p in (tlog, rotated_path(tlog, 1), rotated_path(tlog, 2)) if p.exists()]
    assert t["rotations"] >= 2 and len(files) == 3
    assert t["bytes_written"] == sum(p.stat().st_size for p in files) + t["bytes_deleted"]
    assert all(p.stat().st_size <= 50_000 for p in files) and t["bytes_dropped"] == 0
    n = 0
    for p in files:
        ts = TlogStats()
        n += sum(1 for _ in iter_tlog(p, ts))
        assert ts.skipped_bytes == 0 and ts.truncated_tail_bytes == 0
    assert n > 1000  # every frame of the kept files reads back

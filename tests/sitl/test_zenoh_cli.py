"""`quadsto-gcs disturb` as a real subprocess against an in-process vehicle channel."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

from vehicle.zenoh_channel import DisturbanceChannel
from zenoh_support import StepLoop, endpoint, free_port

NAME = "qcli"


def gcs(*args: str, stdin: bytes | None = None, timeout_s: float = 60.0):
    return subprocess.run([sys.executable, "-m", "gcs_tools.cli", "disturb", *args],
                          input=stdin, capture_output=True, timeout=timeout_s)


@pytest.fixture(scope="module")
def vehicle():
    port = free_port()
    ch = DisturbanceChannel(NAME, endpoint=endpoint(port))
    ch.start()
    loop = StepLoop(ch).__enter__()
    try:
        yield ch, ["--connect", endpoint(port), "--vehicle", NAME, "--timeout-s", "20"]
    finally:
        loop.__exit__()
        ch.close()


def test_sinusoid_from_flags_accepted_and_applied(vehicle):
    ch, common = vehicle
    r = gcs("sinusoid", *common, "--channel", "z", "--amplitude", "0.5", "--frequency-hz", "0.2",
            "--start-s", "1000", "--id", "cli-sin", "--wait-applied", "--print")
    assert r.returncode == 0, r.stderr.decode()
    sent = json.loads(r.stdout.decode().splitlines()[0])
    assert sent == {"version": 1, "id": "cli-sin", "disturbances": [
        {"type": "sinusoid", "target": "accel", "channel": "z", "amplitude": 0.5,
         "frequency_hz": 0.2, "start_s": 1000.0}]}
    assert "applied: document cli-sin" in r.stdout.decode()
    assert ch.active.doc_id == "cli-sin" and ch.active.entries[0].start_s == 1000.0


@pytest.mark.parametrize("args, check", [
    (["step", "--force", "x", "--amplitude", "2"], lambda e: (e.target, e.where) == ("force", "x")),
    (["gust", "--torque", "y", "--amplitude", "0.1", "--length-s", "0.5", "--duration-s", "3"],
     lambda e: e.type == "gust" and e.length_s == 0.5 and e.duration_s == 3.0),
    (["noise", "--channel", "roll", "--amplitude", "0.1", "--cutoff-hz", "5", "--seed", "9"],
     lambda e: e.type == "noise" and e.seed == 9 and e.cutoff_hz == 5.0),
])
def test_other_waveforms(vehicle, args, check):
    ch, common = vehicle
    r = gcs(*args, *common, "--wait-applied")
    assert r.returncode == 0, r.stderr.decode()
    assert check(ch.active.entries[0])


def test_reject_exits_1_with_reason_and_keeps_active_set(vehicle):
    ch, common = vehicle
    assert gcs("step", *common, "--channel", "x", "--amplitude", "0.1", "--id", "keep",
               "--wait-applied").returncode == 0
    r = gcs("sinusoid", *common, "--channel", "z", "--amplitude", "1000", "--frequency-hz", "1")
    assert r.returncode == 1
    assert "rejected: disturbances[0] (sinusoid): |bias| + |amplitude| = 1000 m/s^2, above the " \
           "accel bound of 50 m/s^2" in r.stderr.decode()
    r = gcs("file", "-", *common, stdin=b"\xff\xfe")
    assert r.returncode == 1 and "not UTF-8" in r.stderr.decode()
    r = gcs("step", *common, "--channel", "x", "--amplitude", "nan")
    assert r.returncode == 1 and "NaN is not a JSON number" in r.stderr.decode()
    assert ch.active.doc_id == "keep"


def test_file_clear_show_watch(vehicle, tmp_path):
    ch, common = vehicle
    p = tmp_path / "doc.json"
    p.write_text(json.dumps({"version": 1, "id": "from-file", "disturbances": [
        {"type": "step", "channel": "yaw", "amplitude": 0.3, "start_s": 0.0}]}))
    r = gcs("file", str(p), *common)
    assert r.returncode == 0 and "accepted: document from-file" in r.stdout.decode(), r.stderr.decode()
    r = gcs("show", *common)
    assert r.returncode == 0, r.stderr.decode()
    shown = json.loads(r.stdout)
    assert shown["active"]["id"] == "from-file" and shown["vehicle"] == NAME
    watcher = subprocess.Popen([sys.executable, "-m", "gcs_tools.cli", "disturb", "watch",
                                *common, "--count", "2"], stdout=subprocess.PIPE)
    try:
        # the watcher subscribes before the clear's events only once it is up: retry clears
        for _ in range(20):
            assert gcs("clear", *common).returncode == 0
            try:
                out, _ = watcher.communicate(timeout=3)
                break
            except subprocess.TimeoutExpired:
                continue
        events = [json.loads(line) for line in out.decode().splitlines()]
    finally:
        if watcher.poll() is None:
            watcher.kill()
            watcher.wait()
    assert len(events) == 2 and {e["event"] for e in events} <= {"accepted", "applied"}
    assert all(e["action"] == "clear" for e in events)
    assert len(ch.active) == 0
    r = gcs("file", str(tmp_path / "nope.json"), *common)
    assert r.returncode != 0 and "nope.json" in r.stderr.decode()


def test_no_vehicle_exits_3():
    port = free_port()
    r = gcs("show", "--connect", endpoint(port), "--vehicle", "ghost", "--timeout-s", "1")
    assert r.returncode == 3 and r.stderr.decode().strip()


def test_zenoh_config_file_replaces_the_default_session(vehicle, tmp_path):
    ch, common = vehicle
    connect = common[common.index("--connect") + 1]
    cfg = tmp_path / "tool.json5"
    cfg.write_text(f"{{ mode: 'client', connect: {{ endpoints: ['{connect}'] }},\n"
                   "  scouting: { multicast: { enabled: false } } }\n")
    r = gcs("show", "--zenoh-config", str(cfg), "--vehicle", NAME, "--timeout-s", "20")
    assert r.returncode == 0, r.stderr.decode()
    assert json.loads(r.stdout)["vehicle"] == NAME
    bad = tmp_path / "bad.json5"
    bad.write_text("{ mode: ")
    r = gcs("show", "--zenoh-config", str(bad), "--vehicle", NAME, "--timeout-s", "2")
    assert r.returncode == 3 and "zenoh config" in r.stderr.decode()


def test_wait_applied_on_a_vehicle_that_does_not_step_says_so():
    port = free_port()
    with DisturbanceChannel("qidle", endpoint=endpoint(port)):  # nobody calls poll()
        r = gcs("step", "--connect", endpoint(port), "--vehicle", "qidle", "--channel", "x",
                "--amplitude", "0.1", "--wait-applied", "--timeout-s", "2")
    assert r.returncode == 3
    assert "accepted at sim time 0.000000 s but not applied within 2 s" in r.stderr.decode()

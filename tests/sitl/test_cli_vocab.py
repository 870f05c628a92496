"""One option vocabulary across quadsto-gcs disturb / monitor / vehicles (issue 15).

New names work, old spellings still work (with a note), prefixes never expand to another
option, arguments and documents are checked before any network I/O, errors name the address
or file (never a library's source path), and "no vehicle" errors list the vehicles alive.
"""

from __future__ import annotations

import json
import socket
import subprocess
import sys

import pytest

from quadsto_sitl import cli_vocab
from vehicle.launch import launch_vehicle
from vehicle.zenoh_channel import DisturbanceChannel
from zenoh_support import StepLoop, endpoint, free_port


def gcs(*args: str, timeout_s: float = 60.0, stdin: bytes | None = None):
    return subprocess.run([sys.executable, "-m", "gcs_tools.cli", *args], capture_output=True,
                          input=stdin, timeout=timeout_s, text=stdin is None)


def test_vocab_checks():
    assert cli_vocab.zenoh_endpoint_for(9) == "tcp/127.0.0.1:7456"
    assert cli_vocab.vehicle_name_for(9) == "quad10"
    cli_vocab.check_zenoh_endpoint("tls/localhost:7447")
    with pytest.raises(ValueError, match=r"udp:/udpin: are MAVLink's"):
        cli_vocab.check_zenoh_endpoint("udp:127.0.0.1:7447")
    with pytest.raises(ValueError, match=r"unknown protocol 'tpc' \(did you mean 'tcp'\?\)"):
        cli_vocab.check_zenoh_endpoint("tpc/127.0.0.1:7447")
    with pytest.raises(ValueError, match="port in 0..65535"):
        cli_vocab.check_zenoh_endpoint("tcp/127.0.0.1:99999")
    for ok in ("udp:0.0.0.0:14550", "udpin:127.0.0.1:0", "udpout:127.0.0.1:14550",
               "tcp:127.0.0.1:5760", "/dev/ttyUSB0", "run.tlog"):
        cli_vocab.check_mavlink_connect(ok)
    with pytest.raises(ValueError, match=r"unknown scheme 'udpinn' \(did you mean 'udpin'\?\)"):
        cli_vocab.check_mavlink_connect("udpinn:0.0.0.0:14550")
    with pytest.raises(ValueError, match="instance"):
        cli_vocab.check_instance(300)


def test_prefixes_never_expand():
    r = gcs("disturb", "show", "--zenoh-c", "x.json5")
    assert r.returncode == 2 and "unrecognized arguments: --zenoh-c" in r.stderr
    r = gcs("monitor", "--dur", "1")
    assert r.returncode == 2 and "unrecognized arguments: --dur" in r.stderr


def test_broken_document_is_rejected_locally_without_zenoh(tmp_path):
    bad = tmp_path / "BAD.json"
    bad.write_text('{"version": 1, "disturbances": [')
    # no vehicle anywhere: the file is judged here, no session is opened
    r = gcs("disturb", "file", str(bad), "--zenoh-endpoint", endpoint(free_port()))
    assert r.returncode == 1, r.stderr
    assert f"rejected: {bad}: not valid JSON" in r.stderr and "nothing sent" in r.stderr
    assert "Zenoh" not in r.stderr and ".rs:" not in r.stderr
    r = gcs("disturb", "step", "--channel", "z", "--amplitude", "inf")
    assert r.returncode == 1 and "Infinity is not a JSON number" in r.stderr
    r = gcs("disturb", "show", "--zenoh-endpoint", "udp:127.0.0.1:7447")
    assert r.returncode == 2 and "MAVLink's" in r.stderr
    r = gcs("disturb", "show", "--timeout-s", "0")
    assert r.returncode == 2 and "--timeout-s must be > 0" in r.stderr
    r = gcs("disturb", "show", "--vehicle-name", "a/b")
    assert r.returncode == 2 and "not a valid key chunk" in r.stderr
    r = gcs("disturb", "show", "--zenoh-config", str(tmp_path / "none.json5"))
    assert r.returncode == 2 and "none.json5: no such file" in r.stderr


def test_instance_new_and_old_names_and_the_alive_list():
    port = free_port()
    ep = endpoint(port)
    with DisturbanceChannel("quad10", endpoint=ep) as ch, StepLoop(ch):
        # the default name (quad1) is not there: the error lists who is
        r = gcs("disturb", "show", "--zenoh-endpoint", ep, "--timeout-s", "2")
        assert r.returncode == 3
        assert "no vehicle 'quad1'" in r.stderr and f"alive: quad10 at {ep}" in r.stderr
        # --instance 9 names quad10
        r = gcs("disturb", "show", "--instance", "9", "--zenoh-endpoint", ep,
                "--timeout-s", "20")
        assert r.returncode == 0 and json.loads(r.stdout)["vehicle"] == "quad10", r.stderr
        # the old spellings still work, and say what the new name is
        r = gcs("disturb", "step", "--connect", ep, "--vehicle", "quad10", "--channel", "x",
                "--amplitude", "0.2", "--timeout-s", "20")
        assert r.returncode == 0, r.stderr
        assert "--connect is deprecated, use --zenoh-endpoint" in r.stderr
        assert "--vehicle is deprecated, use --vehicle-name" in r.stderr
        r = gcs("vehicles", "--zenoh-endpoint", ep, "--connect", "none", "--json")
        assert r.returncode == 0, r.stderr
        assert json.loads(r.stdout)["vehicles"] == [
            {"name": "quad10", "zenoh": ep, "zenoh_id": ch.zenoh_id, "mavlink": None}]


def test_vehicles_lists_zenoh_and_mavlink(tmp_path):
    gcs_port = free_port()
    eps = [endpoint(free_port()), endpoint(free_port())]
    vs = []
    try:
        for inst, ep in zip((2, 5), eps):
            vs.append(launch_vehicle("--instance", str(inst), "--clock", "realtime",
                                     "--zenoh-endpoint", ep, "--gcs-target",
                                     f"127.0.0.1:{gcs_port}", no_zenoh=False))
        r = gcs("vehicles", "--zenoh-endpoint", eps[0], "--zenoh-endpoint", eps[1],
                "--connect", f"udpin:127.0.0.1:{gcs_port}", "--listen-s", "2.5", "--json")
        assert r.returncode == 0, r.stderr
        got = {v["name"]: v for v in json.loads(r.stdout)["vehicles"]}
        assert set(got) == {"quad3", "quad6"}
        for name, ep, sysid in (("quad3", eps[0], 3), ("quad6", eps[1], 6)):
            assert got[name]["zenoh"] == ep
            assert got[name]["mavlink"]["sysid"] == sysid
            assert got[name]["mavlink"]["type"] == "MAV_TYPE_QUADROTOR"
            assert got[name]["mavlink"]["armed"] is False
        # the GCS port held by someone else: said, with the address; Zenoh still answers
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as busy:
            busy.bind(("127.0.0.1", 0))
            addr = f"udpin:127.0.0.1:{busy.getsockname()[1]}"
            r = gcs("vehicles", "--zenoh-endpoint", eps[0], "--connect", addr, "--json")
            doc = json.loads(r.stdout)
            assert r.returncode == 0 and [v["name"] for v in doc["vehicles"]] == ["quad3"]
            assert doc["mavlink_error"].startswith(f"cannot open {addr}: Address already in use")
            r = gcs("monitor", "--connect", addr, "--duration-s", "1")
            assert r.returncode == 2 and addr in r.stderr and "in use" in r.stderr
    finally:
        for v in vs:
            v.stop()


def test_monitor_without_its_vehicle_names_who_it_heard():
    gcs_port = free_port()
    with launch_vehicle("--clock", "realtime", "--gcs-target", f"127.0.0.1:{gcs_port}"):
        r = gcs("monitor", "--connect", f"udpin:127.0.0.1:{gcs_port}", "--instance", "8",
                "--duration-s", "2.5", "--json")
    assert r.returncode == 3
    assert "no HEARTBEAT from system 9" in r.stderr and "heard systems 1" in r.stderr


def test_nothing_alive_says_how_to_find_vehicles():
    r = gcs("vehicles", "--zenoh-endpoint", endpoint(free_port()), "--connect", "none")
    assert r.returncode == 3


def test_quadsto_sitl_help_is_whole_and_set_suggests(capsys):
    from quadsto_sitl.cli import main as sitl_main
    r = subprocess.run([sys.executable, "-m", "quadsto_sitl.cli", "--help"], capture_output=True,
                       text=True, timeout=60)
    assert "offboard daemon, the demo, robustness sweeps and fleets." in " ".join(r.stdout.split())
    assert sitl_main(["simulate", "--set", "sim.dtt=1e-3"]) == 2
    err = capsys.readouterr().err
    assert "--set 'sim.dtt=1e-3': unknown key(s) dtt in [sim] (did you mean 'dt'?)" in err
    assert "case1.toml" not in err
    r = subprocess.run([sys.executable, "-m", "quadsto_sitl.cli", "simulate", "--dur", "1"],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and "unrecognized arguments: --dur" in r.stderr


def test_a_port_in_use_names_the_link_and_the_address():
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as busy:
        busy.bind(("127.0.0.1", 0))
        port = busy.getsockname()[1]
        r = subprocess.run([sys.executable, "-m", "vehicle.cli", "--no-zenoh", "--gcs-bind",
                            "127.0.0.1:0", "--offboard-bind", f"127.0.0.1:{port}"],
                           capture_output=True, text=True, timeout=60)
    assert r.returncode == 2
    assert f"offboard link: cannot bind 127.0.0.1:{port} (Address already in use" in r.stderr
    assert "--offboard-bind" in r.stderr and "Errno" not in r.stderr


def test_vehicle_zenoh_errors_are_one_line():
    base = [sys.executable, "-m", "vehicle.cli", "--gcs-bind", "127.0.0.1:0", "--offboard-bind",
            "127.0.0.1:0"]
    r = subprocess.run(base + ["--zenoh-endpoint", "udp:127.0.0.1:7447"], capture_output=True,
                       text=True, timeout=60)
    assert r.returncode == 2 and "not a Zenoh endpoint" in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1
    with socket.socket() as busy:
        busy.bind(("127.0.0.1", 0))
        busy.listen()
        ep = f"tcp/127.0.0.1:{busy.getsockname()[1]}"
        r = subprocess.run(base + ["--zenoh-endpoint", ep], capture_output=True, text=True,
                           timeout=60)
    assert r.returncode == 2 and f"listening on {ep}" in r.stderr and "in use" in r.stderr
    assert "Traceback" not in r.stderr and ".rs:" not in r.stderr


def _daemon_config(*argv: str):
    from quadsto_sitl.cli import build_parser
    from quadsto_sitl.offboard.config import DaemonConfig
    return DaemonConfig.from_args(build_parser("offboard").parse_args(["offboard", *argv]))


def test_daemon_instance_sysid_and_udp(capsys):
    cfg = _daemon_config("--instance", "3")
    assert cfg.connect == "udpin:0.0.0.0:14543" and cfg.target_system == 4
    cfg = _daemon_config()
    assert cfg.connect == "udpin:0.0.0.0:14540" and cfg.target_system == 0  # as before
    assert _daemon_config("--connect", "udp:127.0.0.1:0").endpoint == ("udpin", "127.0.0.1", 0)
    assert _daemon_config("--instance", "3", "--sysid", "9").target_system == 9
    assert _daemon_config("--target-system", "7").target_system == 7
    assert "--target-system is deprecated, use --sysid" in capsys.readouterr().err
    from quadsto_sitl.params import ConfigError
    with pytest.raises(ConfigError, match="instance"):
        _daemon_config("--instance", "300")
    with pytest.raises(ConfigError, match="udp:, as pymavlink spells it"):
        _daemon_config("--connect", "tcp:127.0.0.1:5760")


def test_daemon_flies_on_a_udp_connect_string():
    port = free_port()
    with launch_vehicle("--clock", "lockstep", "--control-ms", "4", offboard_target=port):
        r = subprocess.run([sys.executable, "-m", "quadsto_sitl.cli", "offboard", "--connect",
                            f"udp:127.0.0.1:{port}", "--duration-s", "1", "--json"],
                           capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    assert json.loads(r.stdout.splitlines()[-1])["setpoints_sent"] > 200

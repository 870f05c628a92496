"""MAVProxy (headless) connects on the GCS link, loads every parameter once, shows mode/attitude."""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import threading
import time

import pytest

os.environ["MAVLINK20"] = "1"
from pymavlink import mavutil  # noqa: E402

from quadsto_sitl.procs import stop_process  # noqa: E402
from vehicle.launch import free_udp_port, launch_vehicle  # noqa: E402

pytestmark = [pytest.mark.sitl, pytest.mark.slow]
MAVPROXY = shutil.which("mavproxy.py")


@pytest.mark.skipif(MAVPROXY is None, reason="mavproxy.py not installed")
def test_mavproxy_connects_loads_params_shows_mode_and_attitude(tmp_path):
    port = free_udp_port()  # MAVProxy binds it itself (udpin); the vehicle sends there
    tlog = tmp_path / "vehicle.tlog"
    with launch_vehicle("--tlog", str(tlog), gcs_target=port) as v:
        proc = subprocess.Popen(
            [MAVPROXY, f"--master=udpin:127.0.0.1:{port}", "--non-interactive",
             "--cmd=repeat add 1 status ATTITUDE"],
            cwd=tmp_path, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
            stdin=subprocess.DEVNULL, text=True)
        lines: list[str] = []
        reader = threading.Thread(target=lambda: lines.extend(proc.stdout), daemon=True)
        reader.start()
        try:
            end = time.monotonic() + 30.0
            while time.monotonic() < end and proc.poll() is None:
                text = "".join(lines)
                if "Received" in text and text.count("ATTITUDE {") >= 2:
                    break
                time.sleep(0.1)
        finally:
            stop_process(proc)
            reader.join(10)
        text = "".join(lines)
        stats = v.stop()
    assert "Detected vehicle 1:1" in text, text
    assert "Mode LOITER" in text or "LOITER>" in text, text  # PX4 AUTO.LOITER (hold) at boot
    assert "fence breach" not in text.lower(), text
    m = re.search(r"Received (\d+) parameters", text)
    assert m, text
    assert "ATTITUDE {time_boot_ms : 0, roll : 0.0" in text, text
    # Every parameter arrived and MAVProxy did not have to re-request any (no retries): the
    # vehicle's own tlog (complete once it stopped) holds exactly one PARAM_REQUEST_LIST from
    # MAVProxy, no PARAM_REQUEST_READ, and one full PARAM_VALUE sweep.
    log = mavutil.mavlink_connection(str(tlog))
    sent = {"PARAM_REQUEST_LIST": 0, "PARAM_REQUEST_READ": 0}
    values = []
    count = None
    while (msg := log.recv_match()) is not None:
        t = msg.get_type()
        if t in sent and msg.get_srcSystem() == 255:
            sent[t] += 1
        elif t == "PARAM_VALUE" and msg.get_srcSystem() == 1:
            values.append(msg.param_index)
            count = msg.param_count
    assert count is not None and int(m.group(1)) == count
    assert sorted(values) == list(range(count))  # each exactly once
    assert sent == {"PARAM_REQUEST_LIST": 1, "PARAM_REQUEST_READ": 0}, sent
    assert stats["counters"].get("ftp_nak", 0) >= 1  # MAVProxy's FTP attempt was NAKed

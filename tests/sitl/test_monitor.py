"""`quadsto-gcs monitor` against a live vehicle + daemon, read off a real terminal (tmux).

The monitor runs in a tmux pane (a pseudo-terminal, 120x60; a pexpect pty where tmux is not
installed); the vehicle (real time) sends it
its GCS link and the daemon its STO estimates; a case-3 document is put over Zenoh mid-flight.
The test reads the screen (`tmux capture-pane`) until it shows the armed vehicle in OFFBOARD,
the state rows, the controller's estimates, the disturbance from STATUSTEXT and from the
Zenoh query, and the link table. A tlog replay and bad options are checked without a terminal.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import signal
import subprocess
import sys
import time
import uuid

import pytest

from gcs_tools import sitl
from gcs_tools.cli import main as gcs_main
from quadsto_sitl.disturbances import case3_document

REPO = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


class Tmux:
    """A private tmux server (own socket) with one pane running `command`."""

    def __init__(self, command: str, width: int = 120, height: int = 60) -> None:
        self.sock = f"qsmon-{os.getpid()}-{uuid.uuid4().hex[:8]}"
        # the pane may start at tmux's default 80x24 before the window takes -x/-y: set the
        # pty size (and what Rich reads) before the command starts
        sized = (f"stty cols {width} rows {height}; export COLUMNS={width} LINES={height}; "
                 f"{command}")
        self._tmux("new-session", "-d", "-s", "mon", "-x", str(width), "-y", str(height), sized)
        self.pane_pid = int(self._tmux("display-message", "-p", "-t", "mon",
                                       "#{pane_pid}").strip())

    def _tmux(self, *args: str) -> str:
        return subprocess.run(["tmux", "-L", self.sock, *args], capture_output=True, text=True,
                              timeout=10, check=True).stdout

    def screen(self) -> str:
        try:
            return self._tmux("capture-pane", "-p", "-t", "mon")
        except subprocess.CalledProcessError:
            return ""

    def wait_screen(self, pattern: str, timeout_s: float) -> str:
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            text = self.screen()
            if re.search(pattern, text, re.S):
                return text
            time.sleep(0.2)
        raise AssertionError(f"screen never matched {pattern!r}:\n{self.screen()}")

    def close(self) -> None:
        try:
            os.kill(self.pane_pid, signal.SIGTERM)
        except ProcessLookupError:
            pass
        subprocess.run(["tmux", "-L", self.sock, "kill-server"], capture_output=True,
                       timeout=10)


class Pty:
    """Fallback without tmux: a pexpect pseudo-terminal; the screen is the last frame Rich
    painted (the text after the last header, escape sequences removed)."""

    _ANSI = re.compile(r"\x1b\[[0-9;?]*[A-Za-z]|\x1b[()][AB012]|\r")

    def __init__(self, command: str, width: int = 120, height: int = 60) -> None:
        import threading

        pexpect = pytest.importorskip("pexpect")
        self.child = pexpect.spawn("/bin/sh", ["-c", command], dimensions=(height, width),
                                   encoding="utf-8", codec_errors="replace",
                                   env={**os.environ, "COLUMNS": str(width),
                                        "LINES": str(height), "TERM": "xterm"})
        self.pane_pid = self.child.pid
        self._text = ""
        self._lock = threading.Lock()
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self) -> None:
        while True:
            try:
                chunk = self.child.read_nonblocking(65536, timeout=0.2)
            except Exception as exc:  # TIMEOUT: keep reading; EOF: done
                if type(exc).__name__ == "TIMEOUT":
                    continue
                return
            with self._lock:
                self._text = (self._text + chunk)[-400_000:]

    def screen(self) -> str:
        with self._lock:
            text = self._ANSI.sub("", self._text)
        i = text.rfind("quadsto-gcs monitor on")
        return text[i:] if i >= 0 else text

    wait_screen = Tmux.wait_screen

    def close(self) -> None:
        try:
            os.kill(self.pane_pid, signal.SIGTERM)
        except ProcessLookupError:
            pass
        self.child.close(force=True)


def terminal(command: str):
    """tmux when installed (a real screen), else a pexpect pty."""
    return Tmux(command) if shutil.which("tmux") else Pty(command)


def _row(screen: str, label: str) -> list[float]:
    line = next(ln for ln in screen.splitlines() if label in ln)
    return [float(v) for v in re.findall(r"[-+]\d+\.\d+", line.split(label, 1)[1])]


@pytest.mark.sitl
def test_monitor_shows_a_live_flight_in_a_terminal(tmp_path):
    err = tmp_path / "monitor.err"
    zport = sitl.free_tcp_port()
    endpoint = f"tcp/127.0.0.1:{zport}"
    cmd = (f"cd {REPO} && MAVLINK20=1 {sys.executable} -m gcs_tools.cli monitor "
           f"--connect udpin:127.0.0.1:0 --zenoh {endpoint} --vehicle quad1 "
           f"--duration-s 90 2>{err}")
    tm = terminal(cmd)
    try:
        end = time.monotonic() + 30
        while time.monotonic() < end and "listening on" not in (
                err.read_text() if err.exists() else ""):
            time.sleep(0.1)
        port = int(re.search(r"listening on [\d.]+:(\d+)", err.read_text()).group(1))
        seen = {}

        def watch(vehicle, daemon):
            s = tm.wait_screen(r"OFFBOARD\s+ARMED\s+status ACTIVE", 40)
            # one screen with everything the asserts below read (on a loaded machine the
            # first screen with the STO rows may predate the first in-air EXTENDED_SYS_STATE
            # or a HEARTBEAT rate)
            rows = [r"STO v_hat.*STO ref", r"landed IN_AIR", r"thrust \d\.\d+", *(
                rf"{kind}[\s│]+\d+\.\d[\s│]+\d+" for kind in (
                    "ATTITUDE", "LOCAL_POSITION_NED", "HEARTBEAT", "DEBUG_FLOAT_ARRAY",
                    "ACTUATOR_CONTROL_TARGET"))]
            s = tm.wait_screen("".join(f"(?=.*{r})" for r in rows), 30)
            seen["state"] = s
            d = sitl.Disturber(vehicle)
            try:
                seen["event"] = d.send(case3_document(doc_id="mon-case3"), applied=True)
            finally:
                d.close()
            seen["dist"] = tm.wait_screen(r"6 entries since t=.*Zenoh query: 6 active.*"
                                          r"sinusoid on roll, pitch, yaw, x, y, z: amplitude=0.5",
                                          20)
            end = time.monotonic() + 30
            while time.monotonic() < end:  # climbing along the helix (z up in the paper frame)
                seen["late"] = tm.screen()
                if "paper rad | m" in seen["late"] and _row(seen["late"], "paper rad | m")[5] > 0.2:
                    break
                time.sleep(0.2)
            daemon.stop()

        flight = sitl.fly(tmp_path / "flight", duration_s=60.0, zenoh=True,
                          zenoh_endpoint=endpoint, on_running=watch,
                          vehicle_args=("--clock", "realtime", "--gcs-target", f"127.0.0.1:{port}"),
                          daemon_args=("--estimates-to", f"127.0.0.1:{port}"))
    finally:
        final = tm.screen()
        tm.close()
    assert seen["event"]["event"] == "applied"
    s = seen["state"]
    assert "sysid 1  QUADROTOR / PX4" in s and "landed IN_AIR" in s
    for kind in ("ATTITUDE", "LOCAL_POSITION_NED", "HEARTBEAT", "DEBUG_FLOAT_ARRAY",
                 "ACTUATOR_CONTROL_TARGET"):
        assert re.search(rf"{kind}[\s│]+\d+\.\d[\s│]+\d+", s), kind
    thrust = float(re.search(r"thrust (\d\.\d+)", s).group(1))
    assert 0.2 < thrust < 0.8  # hover-ish collective (weight 13.7 N of 32 N)
    assert _row(s, "STO v_hat") and len(_row(s, "STO ref")) == 6
    late = seen["late"]
    assert _row(late, "paper rad | m")[5] > 0.2  # climbed along the helix (z up)
    assert _row(late, "NED  deg | m")[5] < -0.2  # the same height as NED z
    assert "Armed" in final or "Armed" in late
    assert flight.summary["stopped_by"] == "SIGTERM"
    print(seen["dist"])  # the screen, for whoever reads the log with -s


def test_monitor_replays_a_tlog_and_prints_json(tmp_path, capsys):
    sys.path.insert(0, os.path.dirname(__file__))
    from test_report import synthetic_tlog

    synthetic_tlog(tmp_path / "f.tlog", sto=True)
    assert gcs_main(["monitor", "--connect", str(tmp_path / "f.tlog"), "--json"]) == 0
    snap = json.loads(capsys.readouterr().out)
    assert snap["sysid"] == 1 and snap["heartbeat"]["armed"]
    assert snap["link"]["seq_lost"] == 0 and snap["link"]["counts"]["ATTITUDE"] == 800
    assert snap["sto_vhat"] == pytest.approx([0.01] * 6, abs=1e-7)
    assert snap["paper_q"][5] == pytest.approx(-snap["position_ned"][2])
    assert 90 < snap["link"]["rates_hz"]["ATTITUDE"] < 110  # recorded at 100 Hz (tlog times)


def test_monitor_rejects_bad_options_and_reports_silence(tmp_path, capsys):
    assert gcs_main(["monitor", "--duration-s", "-1"]) == 2
    assert "--duration-s" in capsys.readouterr().err
    (tmp_path / "empty.tlog").write_bytes(b"")
    assert gcs_main(["monitor", "--connect", str(tmp_path / "empty.tlog"), "--json"]) == 3
    assert json.loads(capsys.readouterr().out)["link"]["messages"] == 0
    assert gcs_main(["monitor", "--connect", "udpin:127.0.0.1:0", "--duration-s", "0.5",
                     "--json"]) == 3  # nobody talked
    snap = json.loads(capsys.readouterr().out)
    assert snap["heartbeat"] is None and snap["link"]["messages"] == 0


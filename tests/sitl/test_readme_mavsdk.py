"""The README's MAVSDK script is a real file, shown verbatim, and it flies a real vehicle on
the API link (the vehicle's offboard link, PX4's 14540+i)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from vehicle.launch import free_udp_port, launch_vehicle

pytest.importorskip("mavsdk.asyncio", reason="mavsdk not installed")
pytestmark = [pytest.mark.sitl, pytest.mark.slow]
ROOT = Path(__file__).resolve().parents[2]
SCRIPT = ROOT / "examples" / "mavsdk_fly.py"


def test_readme_shows_the_script_verbatim():
    body = SCRIPT.read_text().split('"""', 2)[2].strip()
    assert body in (ROOT / "README.md").read_text()


def test_script_flies_the_vehicle_on_the_api_link():
    port = free_udp_port()
    with launch_vehicle(offboard_target=port, clock="realtime") as v:
        p = subprocess.run([sys.executable, str(SCRIPT), "--port", str(port)],
                           capture_output=True, text=True, timeout=240)
        stats = v.stop()
    assert p.returncode == 0, p.stdout[-2000:] + p.stderr[-3000:]
    for line in ("took off, flight mode HOLD", "goto_location reached",
                 "offboard position reached", "landed at home and auto-disarmed"):
        assert line in p.stdout
    assert not stats["armed"] and stats["counters"].get("handler_error", 0) == 0

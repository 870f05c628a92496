"""MAVProxy (interactive, through a pty) flies the vehicle: arm throttle, takeoff, mode changes.

`param set`, `arm throttle`, `takeoff 3` (a relative altitude, as MAVProxy sends it), the
prompt following the PX4 modes (LOITER -> TAKEOFF -> LOITER), a mode PX4 has not got refused
(DENIED, no change), RTL back home and down, the vehicle auto-disarmed. Modes are set with
`long DO_SET_MODE 1 <main> <sub>`: MAVProxy 1.8's `mode RTL` passes pymavlink's PX4 mode tuple
where a float is expected ("required argument is not a float") and never sends anything.
"""

from __future__ import annotations

import shutil

import pytest

from vehicle.launch import free_udp_port, launch_vehicle

pexpect = pytest.importorskip("pexpect")
pytestmark = [pytest.mark.sitl, pytest.mark.slow]
MAVPROXY = shutil.which("mavproxy.py")


@pytest.mark.skipif(MAVPROXY is None, reason="mavproxy.py not installed")
def test_mavproxy_arm_takeoff_modes_rtl(tmp_path):
    port = free_udp_port()
    with launch_vehicle(gcs_target=port, clock="realtime") as v:
        child = pexpect.spawn(MAVPROXY, [f"--master=udpin:127.0.0.1:{port}", "--streamrate=-1"],
                              cwd=str(tmp_path), encoding="utf-8", timeout=30)
        seen: list[str] = []

        def expect(pattern: str, timeout_s: float = 30.0) -> None:
            child.expect(pattern, timeout=timeout_s)
            seen.append(child.before + child.after)

        try:
            expect("Received [0-9]+ parameters")
            child.sendline("param set RTL_RETURN_ALT 3")
            expect(r"RTL_RETURN_ALT\s+3")
            child.sendline("param set COM_DISARM_LAND 1")
            expect(r"COM_DISARM_LAND\s+1")
            child.sendline("long DO_SET_MODE 1 5 0")  # ACRO: not flown by this vehicle
            expect("DO_SET_MODE: DENIED")
            child.sendline("arm throttle")
            expect("COMPONENT_ARM_DISARM: ACCEPTED")
            child.sendline("takeoff 3")
            expect("NAV_TAKEOFF: ACCEPTED")
            expect("TAKEOFF>")
            expect("Takeoff complete", 30)
            expect("LOITER>")
            child.sendline("long DO_SET_MODE 1 4 5")  # AUTO.RTL
            expect("DO_SET_MODE: ACCEPTED")
            expect("RTL>")
            expect("Landing detected", 60)
            expect("DISARMED", 30)
        finally:
            child.close(force=True)
        stats = v.stop()
    text = "".join(seen)
    assert "Mode change denied: unknown mode" in text
    assert not stats["armed"] and stats["failsafe"] is None
    assert stats["counters"].get("handler_error", 0) == 0, text

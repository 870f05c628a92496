"""Replay QGroundControl's connect sequence against a vehicle and check PX4's answers.

What QGroundControl's PX4 plugin does when a vehicle appears (its InitialConnectStateMachine,
then the plan managers and the flight-mode menu), one step at a time, as a ground station with
sysid 255 / compid 190:

1. HEARTBEAT from the autopilot (compid 1, MAV_AUTOPILOT_PX4, custom-mode flag);
2. REQUEST_MESSAGE(AUTOPILOT_VERSION): ACCEPTED, a version >= 1.4.1 (below it QGC asks for a
   firmware upgrade), MAVLINK2 and MISSION_INT capabilities;
3. REQUEST_PROTOCOL_VERSION: ACCEPTED and PROTOCOL_VERSION 200, or UNSUPPORTED with the
   MAVLINK2 capability bit (QGC then uses MAVLink 2 from the capability bits; pymavlink has no
   PROTOCOL_VERSION message, so the vehicle answers that way);
4. PARAM_REQUEST_LIST: every index 0..count-1 once, one fixed count;
5. mission, fence and rally download (MISSION_REQUEST_LIST per type -> MISSION_COUNT of that
   type -> MISSION_REQUEST_INT per item -> MISSION_ITEM_INT; then MISSION_ACK);
6. REQUEST_MESSAGE(HOME_POSITION);
7. DO_SET_MODE with PX4 custom modes (base MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, main, sub):
   ACCEPTED and the HEARTBEAT's custom_mode then says so.

``quadsto-gcs qgc-check --connect udpin:127.0.0.1:14550`` prints one JSON line per step
(``ok``, what was answered) and exits 0 if every step got PX4's answer, 1 otherwise.
"""

from __future__ import annotations

import argparse
import os
import sys
import time

os.environ.setdefault("MAVLINK20", "1")
from pymavlink import mavutil  # noqa: E402
from pymavlink.dialects.v20 import common as mavlink  # noqa: E402

from quadsto_sitl.jsonout import dumps  # noqa: E402

QGC_MIN_VERSION = (1, 4, 1)
# PX4 custom modes QGroundControl offers a multicopter, (name, main, sub).
MODES = {"HOLD": (4, 3), "POSCTL": (3, 0), "OFFBOARD": (6, 0), "TAKEOFF": (4, 2),
         "LAND": (4, 6), "RTL": (4, 5), "MISSION": (4, 4)}


class QgcSession:
    """A pymavlink connection that behaves as QGroundControl does at connect."""

    def __init__(self, connect: str, timeout_s: float = 5.0) -> None:
        self.conn = mavutil.mavlink_connection(connect, source_system=255, source_component=190,
                                               dialect="common")
        self.timeout_s = timeout_s
        self.target = (1, 1)

    def close(self) -> None:
        self.conn.close()

    def recv(self, kind, cond=None, timeout_s: float | None = None):
        end = time.monotonic() + (self.timeout_s if timeout_s is None else timeout_s)
        while (left := end - time.monotonic()) > 0:
            m = self.conn.recv_match(type=kind, blocking=True, timeout=min(left, 0.2))
            if m is not None and m.get_srcSystem() == self.target[0] and (cond is None or cond(m)):
                return m
        return None

    def heartbeat(self) -> None:
        self.conn.mav.heartbeat_send(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0,
                                     mavlink.MAV_STATE_ACTIVE)

    def command(self, command: int, *params: float):
        p = list(params) + [0.0] * (7 - len(params))
        self.conn.mav.command_long_send(*self.target, command, 0, *p)
        return self.recv("COMMAND_ACK", lambda m: m.command == command)

    # ------------------------------------------------------------------ the steps
    def wait_autopilot(self) -> dict:
        self.heartbeat()
        hb = self.recv("HEARTBEAT", lambda m: m.get_srcComponent() == 1, 10.0)
        if hb is None:
            return {"ok": False, "why": "no HEARTBEAT"}
        self.target = (hb.get_srcSystem(), 1)
        ok = (hb.autopilot == mavlink.MAV_AUTOPILOT_PX4
              and hb.base_mode & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED)
        return {"ok": bool(ok), "sysid": hb.get_srcSystem(), "autopilot": hb.autopilot,
                "custom_mode": hb.custom_mode}

    def autopilot_version(self) -> dict:
        ack = self.command(mavlink.MAV_CMD_REQUEST_MESSAGE,
                           mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
        av = self.recv("AUTOPILOT_VERSION")
        if ack is None or av is None:
            return {"ok": False, "why": "no ACK or no AUTOPILOT_VERSION"}
        v = av.flight_sw_version
        version = (v >> 24 & 0xFF, v >> 16 & 0xFF, v >> 8 & 0xFF)
        caps = av.capabilities
        need = mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2 | mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_INT
        ok = (ack.result == mavlink.MAV_RESULT_ACCEPTED and version >= QGC_MIN_VERSION
              and caps & need == need)
        return {"ok": bool(ok), "result": ack.result, "version": ".".join(map(str, version)),
                "capabilities": caps}

    def protocol_version(self, capabilities: int) -> dict:
        ack = self.command(mavlink.MAV_CMD_REQUEST_PROTOCOL_VERSION, 1)
        if ack is None:
            return {"ok": False, "why": "no COMMAND_ACK"}
        v2 = bool(capabilities & mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2)
        if ack.result == mavlink.MAV_RESULT_ACCEPTED:
            pv = self.recv("PROTOCOL_VERSION")
            return {"ok": pv is not None and pv.version >= 200, "result": ack.result}
        return {"ok": ack.result == mavlink.MAV_RESULT_UNSUPPORTED and v2, "result": ack.result,
                "fallback": "MAVLINK2 capability bit"}

    def parameters(self) -> dict:
        self.conn.mav.param_request_list_send(*self.target)
        seen: dict[int, str] = {}
        counts = set()
        while (m := self.recv("PARAM_VALUE", timeout_s=2.0)) is not None:
            seen[m.param_index] = m.param_id
            counts.add(m.param_count)
            if len(counts) == 1 and len(seen) == m.param_count:
                break
        n = counts.pop() if len(counts) == 1 else None
        ok = n is not None and sorted(seen) == list(range(n))
        return {"ok": ok, "count": n, "received": len(seen)}

    def download(self, mission_type: int) -> dict:
        self.conn.mav.mission_request_list_send(*self.target, mission_type)
        c = self.recv("MISSION_COUNT", lambda m: m.mission_type == mission_type)
        if c is None:
            return {"ok": False, "why": "no MISSION_COUNT"}
        items = []
        for seq in range(c.count):
            self.conn.mav.mission_request_int_send(*self.target, seq, mission_type)
            it = self.recv("MISSION_ITEM_INT", lambda m: m.seq == seq)
            if it is None:
                return {"ok": False, "why": f"no MISSION_ITEM_INT {seq}"}
            items.append(it.command)
        if c.count:
            self.conn.mav.mission_ack_send(*self.target, mavlink.MAV_MISSION_ACCEPTED,
                                           mission_type)
        return {"ok": True, "count": c.count, "commands": items}

    def home(self) -> dict:
        ack = self.command(mavlink.MAV_CMD_REQUEST_MESSAGE, mavlink.MAVLINK_MSG_ID_HOME_POSITION)
        h = self.recv("HOME_POSITION")
        ok = ack is not None and ack.result == mavlink.MAV_RESULT_ACCEPTED and h is not None
        return {"ok": ok, "lat": None if h is None else h.latitude}

    def set_mode(self, name: str) -> dict:
        main, sub = MODES[name]
        ack = self.command(mavlink.MAV_CMD_DO_SET_MODE,
                           mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, main, sub)
        want = (main << 16) | (sub << 24)
        hb = None
        if ack is not None and ack.result == mavlink.MAV_RESULT_ACCEPTED:
            hb = self.recv("HEARTBEAT", lambda m: m.get_srcComponent() == 1
                           and m.custom_mode == want, 4.0)
        return {"ok": hb is not None, "mode": name,
                "result": None if ack is None else ack.result}


def replay(connect: str, modes: list[str], timeout_s: float = 5.0) -> list[dict]:
    """Every step's report, in order (stops after a vehicle that never appears)."""
    s = QgcSession(connect, timeout_s)
    out = []
    try:
        first = s.wait_autopilot()
        out.append({"step": "heartbeat", **first})
        if not first["ok"] and "sysid" not in first:
            return out
        av = s.autopilot_version()
        out.append({"step": "autopilot_version", **av})
        out.append({"step": "protocol_version", **s.protocol_version(av.get("capabilities", 0))})
        out.append({"step": "parameters", **s.parameters()})
        for mtype, name in ((0, "mission"), (1, "fence"), (2, "rally")):
            out.append({"step": f"download_{name}", **s.download(mtype)})
        out.append({"step": "home_position", **s.home()})
        for m in modes:
            s.heartbeat()
            out.append({"step": "set_mode", **s.set_mode(m)})
    finally:
        s.close()
    return out


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--connect", default="udpin:0.0.0.0:14550", help="pymavlink connection")
    p.add_argument("--modes", default="HOLD", help="comma-separated PX4 modes to set: "
                   + ",".join(MODES) + " (empty: none)")
    p.add_argument("--timeout-s", type=float, default=5.0, help="per answer")


def run(args: argparse.Namespace) -> int:
    modes = [m.strip().upper() for m in args.modes.split(",") if m.strip()]
    bad = [m for m in modes if m not in MODES]
    if bad:
        print(f"quadsto-gcs qgc-check: unknown mode(s) {bad}; known: {', '.join(MODES)}",
              file=sys.stderr)
        return 2
    steps = replay(args.connect, modes, args.timeout_s)
    for s in steps:
        print(dumps(s), flush=True)
    return 0 if steps and all(s["ok"] for s in steps) else 1

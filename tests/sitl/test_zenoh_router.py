"""Two hosts in principle: vehicle and tool meet only through a Zenoh router session (loopback)."""

from __future__ import annotations

import json

import pytest
import zenoh

from gcs_tools.disturb import DisturbClient
from vehicle.zenoh_channel import DisturbanceChannel
from zenoh_support import StepLoop, endpoint, free_port

NAME = "qrouted"
DOC = json.dumps({"version": 1, "disturbances": [
    {"type": "gust", "target": "torque", "axis": "z", "amplitude": 0.2, "length_s": 1.0}]}).encode()


def open_router(listen_port: int, connect: list[str] | None = None) -> zenoh.Session:
    c = zenoh.Config()
    c.insert_json5("mode", '"router"')
    c.insert_json5("listen/endpoints", json.dumps([endpoint(listen_port)]))
    c.insert_json5("scouting/multicast/enabled", "false")
    if connect:
        c.insert_json5("connect/endpoints", json.dumps(connect))
    return zenoh.open(c)


def exercise(ch: DisturbanceChannel, router_port: int) -> None:
    with StepLoop(ch), DisturbClient(NAME, connect=endpoint(router_port)) as cl:
        assert cl.wait_alive(10.0), "vehicle not visible through the router"
        ev = cl.send(DOC, timeout_s=10.0, applied=True)
        assert ev is not None and ev["event"] == "applied", ev
        assert ev["start_s"] == [ev["sim_time_s"]]
        reply = cl.show(10.0)
        assert reply["active"]["disturbances"][0]["type"] == "gust"
        bad = cl.send(b'{"version": 1, "disturbances": [{"type": "gust"}]}', timeout_s=10.0)
        assert bad["event"] == "rejected" and "missing field 'channel'" in bad["reason"]
        assert cl.show(10.0)["active"] == reply["active"]


@pytest.mark.parametrize("vehicle_side", ["listen, router connects to it",
                                          "listen and connect to the router"])
def test_tool_reaches_listening_vehicle_through_router(vehicle_side):
    vport, rport = free_port(), free_port()
    router = None
    ch = DisturbanceChannel(NAME, endpoint=endpoint(vport),
                            connect=[endpoint(rport)] if "connect" in vehicle_side else None)
    try:
        if "connect" in vehicle_side:
            router = open_router(rport)
            ch.start()
        else:
            ch.start()
            router = open_router(rport, connect=[endpoint(vport)])
        exercise(ch, rport)
    finally:
        ch.close()
        if router is not None:
            router.close()


def test_vehicle_as_client_from_a_config_file(tmp_path):
    rport = free_port()
    cfg = tmp_path / "remote.json5"
    cfg.write_text(f"{{ mode: 'client', connect: {{ endpoints: ['{endpoint(rport)}'] }},"
                   " scouting: { multicast: { enabled: false } } }")
    router = open_router(rport)
    ch = DisturbanceChannel(NAME, config_path=cfg)
    try:
        ch.start()
        exercise(ch, rport)
    finally:
        ch.close()
        router.close()

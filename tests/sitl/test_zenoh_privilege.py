"""Least privilege on Zenoh (issue 20, items 4 and 13, class 4), with real sessions on loopback.

With the shipped access control (examples/zenoh/vehicle-secure.json5) a viewer that declares a
queryable on quadsto/<v>/disturbance and liveliness tokens (the vehicle's and a ghost's) is
refused by the vehicle's ACL: the operator's `disturb show` returns the real vehicle's set and
`vehicles` lists no ghost; the viewer still reads (show, watch) and the operator still pushes.
Through a router (router-secure.json5) only the vehicle identity serves its own key space.
Without authentication (the open default session) the tools check the replier instead: a reply
from a session other than the one the vehicle's id token names is ignored and named, and two
sessions claiming one vehicle are refused. `vehicles --zenoh-config F` asks F's endpoints.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest
import zenoh

from gcs_tools.disturb import DisturbClient
from vehicle.launch import launch_vehicle
from vehicle.zenoh_channel import DisturbanceChannel, make_config
from vehicle.zenoh_identity import IdentityError, vehicle_ids
from zenoh_support import StepLoop, endpoint, free_port, shipped_config, wait_until

pytestmark = pytest.mark.sitl

RUST_LOG = "zenoh::net::routing::interceptor::access_control=trace"
DENIED = ("unauthorized to Declare Queryable (ingress) on quadsto/quad1/disturbance",
          "unauthorized to Liveliness Token (ingress) on quadsto/quad1/alive")
FORGED = {"version": 1, "id": "forged", "disturbances": [
    {"type": "step", "target": "accel", "channel": c, "amplitude": 9.0} for c in "xyz"]}


def gcs(*args: str, timeout_s: float = 60.0) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "gcs_tools.cli", *args],
                          capture_output=True, text=True, timeout=timeout_s)


class Impostor:
    """A session that answers for vehicle `name` and claims it and a ghost vehicle alive."""

    def __init__(self, config: zenoh.Config, name: str) -> None:
        self.session = zenoh.open(config)
        self.zid = str(self.session.info.zid())
        self.queries = 0
        self.name = name
        self._ents = [self.session.declare_queryable(f"quadsto/{name}/disturbance",
                                                     self._answer)]
        live = self.session.liveliness()
        self._ents += [live.declare_token(k) for k in (
            f"quadsto/{name}/alive", f"quadsto/{name}/alive/{self.zid}",
            "quadsto/ghost/alive", f"quadsto/ghost/alive/{self.zid}")]

    def sync(self) -> None:
        """One round trip: what this session declared before has reached its peer (one link,
        in order), refused or not."""
        list(self.session.liveliness().get(f"quadsto/{self.name}/alive", timeout=10.0))

    def _answer(self, query) -> None:
        self.queries += 1
        reply = {"vehicle": self.name, "sim_time_s": 0.0, "pending": 0, "active": FORGED,
                 "stats": {}}
        query.reply(f"quadsto/{self.name}/disturbance", json.dumps(reply).encode())

    def close(self) -> None:
        for e in self._ents:
            e.undeclare()
        self.session.close()


def test_viewer_cannot_answer_or_declare_for_the_vehicle_under_the_shipped_acl(tmp_path):
    ep = endpoint(free_port())
    vcfg = shipped_config(tmp_path, "vehicle-secure.json5", ep)
    operator = shipped_config(tmp_path, "gcs-operator.json5", ep)
    viewer = shipped_config(tmp_path, "gcs-viewer.json5", ep)
    op = ["--zenoh-config", str(operator), "--timeout-s", "10"]
    env = dict(os.environ, RUST_LOG=RUST_LOG)
    with launch_vehicle("--clock", "realtime", "--zenoh-config", str(vcfg), "--vehicle-name",
                        "quad1", no_zenoh=False, env=env) as v:
        r = gcs("disturb", "step", "--channel", "z", "--amplitude", "0.3", "--id", "real",
                "--wait-applied", *op)
        assert r.returncode == 0 and r.stdout.startswith("applied"), r.stderr
        impostor = Impostor(make_config(config_path=viewer), "quad1")
        try:
            # the impostor's declarations reached the vehicle, and its ACL refused them
            assert wait_until(lambda: all(d in v.stderr() for d in DENIED), 20.0), v.stderr()
            for who in (operator, viewer):  # the viewer may read, and nobody is fooled
                r = gcs("disturb", "show", "--zenoh-config", str(who), "--timeout-s", "10")
                assert r.returncode == 0, r.stderr
                shown = json.loads(r.stdout)
                assert shown["active"]["id"] == "real", shown
                assert [e["amplitude"] for e in shown["active"]["disturbances"]] == [0.3]
                assert "ignored" not in r.stderr  # refused by the ACL, not merely filtered
            r = gcs("vehicles", "--zenoh-config", str(operator), "--connect", "none", "--json")
            assert r.returncode == 0, r.stderr
            rows = json.loads(r.stdout)["vehicles"]
            assert [(row["name"], row["zenoh"]) for row in rows] == [("quad1", ep)], rows
            assert rows[0]["zenoh_id"] not in (None, impostor.zid) and "warning" not in rows[0]
            assert impostor.queries == 0
        finally:
            impostor.close()


def test_viewer_watches_the_operators_documents_and_the_operator_still_pushes(tmp_path):
    port = free_port()
    vcfg = shipped_config(tmp_path, "vehicle-secure.json5", endpoint(port))
    operator = shipped_config(tmp_path, "gcs-operator.json5", endpoint(port))
    viewer = shipped_config(tmp_path, "gcs-viewer.json5", endpoint(port))
    ch = DisturbanceChannel("quad1", config_path=vcfg)
    ch.start()
    try:
        with StepLoop(ch), DisturbClient("quad1", connect=None, config_path=viewer) as watcher, \
                DisturbClient("quad1", connect=None, config_path=operator) as pusher:
            assert watcher.wait_alive(10.0) and pusher.wait_alive(10.0)
            doc = json.dumps({"version": 1, "id": "op-1", "disturbances": [
                {"type": "step", "channel": "x", "amplitude": 0.2}]}).encode()
            ev = pusher.send(doc, timeout_s=10.0, applied=True, corr_id="op-1")
            assert ev is not None and ev["event"] == "applied", ev
            seen = watcher.wait_for("op-1", 10.0, applied=True)
            assert seen is not None and seen["event"] == "applied"
            assert watcher.show(10.0)["active"]["id"] == "op-1"
            assert watcher.foreign_repliers == ()
            # the viewer's own put is dropped by the ACL: no answer, the set unchanged
            assert watcher.send(doc.replace(b"op-1", b"viewer"), timeout_s=2.0) is None
            assert ch.active.doc_id == "op-1" and ch.stats["received"] == 1
    finally:
        ch.close()


def test_open_network_replies_from_another_session_are_ignored_and_named():
    ep = endpoint(free_port())
    ch = DisturbanceChannel("quad1", endpoint=ep)
    ch.start()
    impostor = None
    try:
        with StepLoop(ch), DisturbClient("quad1", connect=ep) as cl:
            assert cl.wait_alive(10.0)
            assert cl.send(json.dumps({"version": 1, "id": "real", "disturbances": []}).encode(),
                           timeout_s=10.0, applied=True)["event"] == "applied"
            # an impostor that answers but does not claim the vehicle's id: filtered by replier
            impostor = zenoh.open(make_config(mode="client", connect=[ep]))
            q = impostor.declare_queryable("quadsto/quad1/disturbance", lambda query: query.reply(
                "quadsto/quad1/disturbance", json.dumps({"active": FORGED}).encode()))
            assert wait_until(lambda: cl.show(10.0) and cl.foreign_repliers, 20.0)
            assert cl.show(10.0)["active"]["id"] == "real"
            assert cl.foreign_repliers == (str(impostor.info.zid()),)
            r = gcs("disturb", "show", "--zenoh-endpoint", ep, "--vehicle-name", "quad1",
                    "--timeout-s", "10")
            assert r.returncode == 0 and json.loads(r.stdout)["active"]["id"] == "real"
            assert f"ignored 1 reply(ies) from Zenoh session(s) {impostor.info.zid()}, not " \
                   f"vehicle 'quad1''s" in r.stderr, r.stderr
            # one that also claims the vehicle's name and id: nobody is trusted
            q.undeclare()
            impostor.close()
            impostor = Impostor(make_config(mode="client", connect=[ep]), "quad1")
            assert wait_until(lambda: len(vehicle_ids(cl._session, "quad1", 5.0)) == 2, 20.0)
            with pytest.raises(IdentityError, match="2 Zenoh sessions claim to be vehicle"):
                cl.show(10.0)
            r = gcs("disturb", "show", "--zenoh-endpoint", ep, "--vehicle-name", "quad1",
                    "--timeout-s", "10")
            assert r.returncode == 3 and "2 Zenoh sessions claim" in r.stderr, r.stderr
            r = gcs("vehicles", "--zenoh-endpoint", ep, "--connect", "none", "--json")
            rows = {row["name"]: row for row in json.loads(r.stdout)["vehicles"]}
            assert rows["quad1"]["zenoh_id"] is None and "2 Zenoh sessions" in \
                rows["quad1"]["warning"]
            assert rows["ghost"]["zenoh_id"] == impostor.zid  # open network: said in the docs
    finally:
        if impostor is not None:
            impostor.close()
        ch.close()


def test_vehicles_asks_the_endpoints_of_its_zenoh_config(tmp_path):
    ep = endpoint(free_port())
    ch = DisturbanceChannel("quad1", endpoint=ep)
    ch.start()
    configs = {"client.json5": f"mode: 'client', connect: {{ endpoints: ['{ep}'] }}",
               "peer.json5": f"mode: 'peer', listen: {{ endpoints: ['{ep}'] }}",  # as a vehicle
               "none.json5": "mode: 'client'"}
    for name, body in configs.items():
        (tmp_path / name).write_text(f"{{ {body}, scouting: {{ multicast: {{ enabled: false }}"
                                     " } }")
    try:
        for name in ("client.json5", "peer.json5"):  # connect endpoints, else listen ones
            r = gcs("vehicles", "--zenoh-config", str(tmp_path / name), "--connect", "none",
                    "--json", "--timeout-s", "5")
            assert r.returncode == 0, r.stderr
            doc = json.loads(r.stdout)
            assert doc["zenoh_endpoints_asked"] == 1
            assert doc["vehicles"] == [{"name": "quad1", "zenoh": ep, "zenoh_id": ch.zenoh_id,
                                        "mavlink": None}]
        r = gcs("vehicles", "--zenoh-config", str(tmp_path / "none.json5"), "--connect", "none")
        assert r.returncode == 2 and "names no connect or listen endpoint" in r.stderr
        r = gcs("vehicles", "--zenoh-config", str(tmp_path / "missing.json5"), "--connect", "none")
        assert r.returncode == 2 and "missing.json5" in r.stderr and "Traceback" not in r.stderr
    finally:
        ch.close()


def test_through_the_router_only_the_vehicle_identity_serves_its_key_space(tmp_path):
    ep = endpoint(free_port())
    router = zenoh.open(make_config(config_path=shipped_config(tmp_path, "router-secure.json5",
                                                               ep)))
    ch = DisturbanceChannel("quad1", config_path=shipped_config(tmp_path,
                                                                "vehicle-via-router.json5", ep))
    impostors = []
    try:
        ch.start()
        operator = shipped_config(tmp_path, "gcs-operator.json5", ep)
        # a viewer and an operator answering for quad1; the vehicle identity quad1 for quad2
        for cfg, name in ((shipped_config(tmp_path, "gcs-viewer.json5", ep), "quad1"),
                          (operator, "quad1"),
                          (tmp_path / "vehicle-via-router.json5", "quad2")):
            impostors.append(Impostor(make_config(config_path=cfg), name))
            impostors[-1].sync()
        with StepLoop(ch), DisturbClient("quad1", connect=None, config_path=operator) as cl:
            assert cl.wait_alive(10.0)
            ev = cl.send(json.dumps({"version": 1, "id": "routed", "disturbances": []}).encode(),
                         timeout_s=10.0, applied=True, corr_id="routed")
            assert ev is not None and ev["event"] == "applied", ev
            assert cl.show(10.0)["active"]["id"] == "routed" and cl.foreign_repliers == ()
            assert vehicle_ids(cl._session, "quad1", 5.0) == [ch.zenoh_id]
            assert vehicle_ids(cl._session, "quad2", 5.0) == []
        r = gcs("vehicles", "--zenoh-config", str(operator), "--connect", "none", "--json")
        assert r.returncode == 0, r.stderr
        assert json.loads(r.stdout)["vehicles"] == [
            {"name": "quad1", "zenoh": ep, "zenoh_id": ch.zenoh_id, "mavlink": None}]
        assert [imp.queries for imp in impostors] == [0, 0, 0]
    finally:
        for imp in impostors:
            imp.close()
        ch.close()
        router.close()

"""The vehicle's Zenoh disturbance channel with a real Zenoh session pair on loopback."""

from __future__ import annotations

import json
import math
import time

import numpy as np
import pytest
import zenoh

from gcs_tools.disturb import DisturbClient
from quadsto_sitl import disturbance_table
from quadsto_sitl.disturbances import DisturbanceBounds
from vehicle.zenoh_channel import (ChannelError, DisturbanceChannel, default_endpoint, keys,
                                   merge_events)
from zenoh_support import StepLoop, endpoint, free_port, wait_until

NAME = "qtest"


def make_doc(*entries, doc_id=None) -> bytes:
    d = {"version": 1, "disturbances": list(entries)}
    if doc_id is not None:
        d["id"] = doc_id
    return json.dumps(d).encode()


SIN = {"type": "sinusoid", "channel": "z", "amplitude": 0.5, "frequency_hz": 0.2}
STEP_X = {"type": "step", "channel": "x", "amplitude": 0.25, "start_s": 0.0}


@pytest.fixture
def pair():
    port = free_port()
    ch = DisturbanceChannel(NAME, endpoint=endpoint(port), max_pending=4, max_notices=8)
    ch.start()
    cl = DisturbClient(NAME, connect=endpoint(port)).open()
    try:
        assert cl.wait_alive(10.0), "vehicle token never seen"
        yield ch, cl
    finally:
        cl.close()
        ch.close()


def send_and_apply(ch, cl, payload: bytes, t: float) -> dict:
    ev = cl.send(payload, timeout_s=10.0)
    assert ev is not None and ev["event"] == "accepted", ev
    ch.poll(t)
    return ev


def test_defaults():
    assert default_endpoint(0) == "tcp/127.0.0.1:7447" and default_endpoint(3).endswith(":7450")
    assert keys("quad1") == {"disturbance": "quadsto/quad1/disturbance",
                             "clear": "quadsto/quad1/disturbance/clear",
                             "events": "quadsto/quad1/events", "alive": "quadsto/quad1/alive"}
    with pytest.raises(ChannelError, match="not a valid key chunk"):
        DisturbanceChannel("a/b")


def test_accept_then_apply_atomically_at_next_poll(pair):
    ch, cl = pair
    ch.poll(0.5)
    corr = cl.put(make_doc(SIN, STEP_X))
    ev = cl.wait_for(corr, 10.0)
    assert ev["event"] == "accepted" and ev["entries"] == 2 and ev["sim_time_s"] == 0.5
    # accepted but not yet applied: the active set has not moved
    assert len(ch.active) == 0 and ch.table.shape == (0, disturbance_table.NCOL)
    texts = ch.poll(1.25)
    assert texts == [("INFO", f"Disturbance applied: 2 entries at t=1.250s ({corr})")]
    applied = cl.wait_for(corr, 10.0, applied=True)
    assert applied["event"] == "applied" and applied["sim_time_s"] == 1.25
    assert applied["start_s"] == [1.25, 0.0]
    out = np.zeros(12)
    disturbance_table.evaluate(ch.table, 3.0, out)
    assert out[5] == pytest.approx(0.5 * math.sin(2 * math.pi * 0.2 * 1.75), abs=1e-15)
    assert out[3] == 0.25 and np.count_nonzero(out) == 2
    assert ch.stats["accepted"] == 1 and ch.stats["applied"] == 1


def test_future_start_is_announced(pair):
    ch, cl = pair
    corr = cl.put(make_doc({**STEP_X, "start_s": 5.0}))
    assert cl.wait_for(corr, 10.0)["event"] == "accepted"
    assert ch.poll(1.0) == [("INFO", f"Disturbance applied: 1 entries at t=1.000s, "
                                     f"from t=5.000s ({corr})")]
    out = np.zeros(12)
    disturbance_table.evaluate(ch.table, 4.999, out)
    assert out[3] == 0.0
    disturbance_table.evaluate(ch.table, 5.0, out)
    assert out[3] == 0.25


def test_query_reports_active_set_and_sim_time(pair):
    ch, cl = pair
    send_and_apply(ch, cl, make_doc(STEP_X, doc_id="mine"), 2.0)
    ch.poll(2.001)
    reply = cl.show(10.0)
    assert reply["vehicle"] == NAME and reply["sim_time_s"] == 2.001 and reply["pending"] == 0
    assert reply["active"] == ch.active.to_document()
    assert reply["active"]["disturbances"][0]["amplitude"] == 0.25


def test_clear_and_delete(pair):
    ch, cl = pair
    send_and_apply(ch, cl, make_doc(STEP_X), 1.0)
    assert len(ch.active) == 1
    ev = cl.send(b"", clear=True, timeout_s=10.0)
    assert ev["event"] == "accepted" and ev["action"] == "clear"
    assert len(ch.active) == 1
    assert ch.poll(1.5)[0][1].startswith("Disturbance cleared at t=1.500s")
    assert len(ch.active) == 0
    # a Zenoh delete on the document key clears too
    send_and_apply(ch, cl, make_doc(STEP_X), 2.0)
    cl._session.delete(keys(NAME)["disturbance"], attachment=b"del1")
    assert cl.wait_for("del1", 10.0)["action"] == "clear"
    ch.poll(2.5)
    assert len(ch.active) == 0


def test_two_documents_in_one_step_later_wins(pair):
    ch, cl = pair
    a = cl.put(make_doc(STEP_X))
    b = cl.put(make_doc(SIN))
    assert cl.wait_for(a, 10.0)["event"] == "accepted"
    assert cl.wait_for(b, 10.0)["event"] == "accepted"
    ch.poll(0.75)
    assert ch.active.entries[0].type == "sinusoid" and len(ch.active) == 1
    evs = {}
    while len(evs) < 2:
        e = cl.next_event(10.0)
        assert e is not None
        if e["event"] in ("applied", "superseded"):
            evs[e["id"]] = e["event"]
    assert evs == {a: "superseded", b: "applied"}


BAD = [
    (b"{\"version\": 1, ", "not valid JSON"),
    (b"\x80\x81 not text", "not UTF-8"),
    (make_doc(SIN)[:-1] + b", \"version\": 1}", "duplicate key"),
    (b'{"version": 3, "disturbances": []}', "unsupported version 3"),
    (make_doc({**SIN, "type": "chirp"}), "type is 'chirp'"),
    (make_doc({**SIN, "amplitud": 0.5}), "unknown field(s) 'amplitud'"),
    (make_doc({"type": "sinusoid", "channel": "z", "amplitude": 0.5}),
     "missing field 'frequency_hz'"),
    (make_doc({**SIN, "frequency_hz": "fast"}), "frequency_hz must be a number, got a string"),
    (make_doc({**SIN, "amplitude": False}), "amplitude must be a number, got a boolean"),
    (make_doc(SIN).replace(b"0.5", b"NaN"), "NaN is not a JSON number"),
    (make_doc(SIN).replace(b"0.5", b"Infinity"), "Infinity is not a JSON number"),
    (make_doc({**SIN, "amplitude": 3.0}), "above the accel bound of 2 m/s^2"),
    (make_doc({"type": "step", "target": "force", "axis": "z", "amplitude": 11.0}),
     "above the force bound of 10 N"),
    (make_doc({**SIN, "duration_s": -1.0}), "duration_s must be > 0 s"),
    (make_doc(SIN, SIN, {**SIN, "channel": "w"}), "disturbances[2] (sinusoid).channel is 'w'"),
    (make_doc(SIN, doc_id="x" * 5000), "above the bound of 4096 bytes"),
    (b"[]", "must be a JSON object, got an array"),
]


@pytest.mark.parametrize("payload, reason", BAD, ids=[r for _, r in BAD])
def test_bad_document_rejected_whole_with_reason(payload, reason):
    port = free_port()
    bounds = DisturbanceBounds(max_accel=2.0, max_force_n=10.0, max_payload_bytes=4096)
    with DisturbanceChannel(NAME, endpoint=endpoint(port), bounds=bounds) as ch, \
            DisturbClient(NAME, connect=endpoint(port)) as cl:
        assert cl.wait_alive(10.0)
        send_and_apply(ch, cl, make_doc(STEP_X, doc_id="before"), 1.0)
        before = ch.active
        ev = cl.send(payload, timeout_s=10.0)
        assert ev is not None and ev["event"] == "rejected", ev
        assert reason in ev["reason"], ev["reason"]
        assert ev["vehicle"] == NAME and ev["sim_time_s"] == 1.0
        texts = ch.poll(1.001)
        assert ch.active is before and ch.active.doc_id == "before"
        assert texts == [("WARNING", f"Disturbance rejected: {ev['reason']}")]
        assert ch.stats["rejected"] == 1 and ch.stats["accepted"] == 1 and not ch._pending
        out = np.zeros(12)
        disturbance_table.evaluate(ch.table, 1.5, out)
        assert out[3] == 0.25 and np.count_nonzero(out) == 1


def test_flood_is_bounded_and_never_half_applied():
    port = free_port()
    n_docs = 600
    expect = {f"d{i}": 1 + i % 5 for i in range(n_docs)}
    ch = DisturbanceChannel(NAME, endpoint=endpoint(port), max_pending=4, max_notices=8)
    ch.start()
    cl = DisturbClient(NAME, connect=endpoint(port)).open()
    try:
        assert cl.wait_alive(10.0)
        with StepLoop(ch, expect_entries=expect) as loop:
            steps_before = loop.steps
            corrs = [cl.put(make_doc(*[{**STEP_X, "amplitude": 0.001 * i}] * expect[f"d{i}"],
                                     doc_id=f"d{i}"), corr_id=f"d{i}")
                     for i in range(n_docs)]
            answers: dict[str, str] = {}
            finals: dict[str, str] = {}
            while len(answers) < n_docs or len(finals) < ch.stats["accepted"]:
                ev = cl.next_event(15.0)
                assert ev is not None, (len(answers), len(finals), ch.stats)
                if ev["event"] in ("accepted", "rejected"):
                    for c in ev.get("ids") or [ev["id"]]:
                        assert c not in answers, c  # one answer per put
                        answers[c] = ev
                else:
                    finals[ev["id"]] = ev["event"]
            steps_during = loop.steps - steps_before
        assert set(answers) == set(corrs)
        accepted = [c for c, e in answers.items() if e["event"] == "accepted"]
        rejected = [e for e in answers.values() if e["event"] == "rejected"]
        assert len(accepted) == ch.stats["accepted"] >= 1
        assert len(rejected) == ch.stats["rejected"] == \
            ch.stats["dropped"] + ch.stats["rate_limited"]
        assert ch.stats["rate_limited"] > 0 and ch.stats["dropped"] > 0
        assert sum("dropped: 4 documents already wait" in e["reason"] for e in rejected) == \
            ch.stats["dropped"]
        assert sum("rate limit: more than 200 documents per second" in e["reason"]
                   for e in rejected) == ch.stats["rate_limited"]
        assert ch.stats["received"] == n_docs
        assert set(finals) == set(accepted)
        assert loop.max_pending <= 4
        assert loop.half_applied == 0 and steps_during > 0  # the loop kept stepping
        assert cl.events_dropped == 0
        last = max(accepted, key=lambda c: int(c[1:]))
        assert ch.active.doc_id == last and len(ch.active) == expect[last]
        assert finals[last] == "applied"
    finally:
        cl.close()
        ch.close()


def test_rate_limit_rejects_before_parsing():
    port = free_port()
    with DisturbanceChannel(NAME, endpoint=endpoint(port), max_docs_per_s=0.01,
                            burst_docs=2) as ch, \
            DisturbClient(NAME, connect=endpoint(port)) as cl:
        assert cl.wait_alive(10.0)
        assert cl.send(make_doc(STEP_X), timeout_s=10.0)["event"] == "accepted"
        assert cl.send(b"not json", timeout_s=10.0)["reason"].startswith("not valid JSON")
        ev = cl.send(make_doc(STEP_X), timeout_s=10.0)
        assert ev["event"] == "rejected" and ev["reason"].startswith("rate limit: more than")
        ev = cl.send(b"", clear=True, timeout_s=10.0)
        assert ev["event"] == "rejected" and ev["action"] == "clear"
        assert ch.stats["rate_limited"] == 2 and ch.stats["received"] == 4


def test_answers_carry_the_callback_start_on_the_shared_monotonic_clock():
    """Accepted and every kind of rejection carry recv_mono_s: after the put, at or before the
    event was queued (mono_s); the benchmark subtracts its put time from it."""
    port = free_port()
    with DisturbanceChannel(NAME, endpoint=endpoint(port), max_docs_per_s=0.01,
                            burst_docs=3, max_pending=1) as ch, \
            DisturbClient(NAME, connect=endpoint(port)) as cl:
        assert cl.wait_alive(10.0)
        kinds = []
        for payload, clear in ((make_doc(STEP_X), False), (b"not json", False),
                               (make_doc(SIN), False), (b"", True)):
            t_put = time.monotonic()
            ev = cl.send(payload, clear=clear, timeout_s=10.0)
            t_back = time.monotonic()
            assert ev is not None and ev["event"] in ("accepted", "rejected"), ev
            assert t_put <= ev["recv_mono_s"] <= ev["mono_s"] <= t_back, ev
            kinds.append((ev["event"], ev.get("reason", "")[:12]))
        # accepted; bad JSON; dropped (max_pending 1, not polled); rate-limited clear
        assert kinds == [("accepted", ""), ("rejected", "not valid JS"),
                         ("rejected", "dropped: 1 d"), ("rejected", "rate limit: ")], kinds


def test_merge_events_batches_only_marked_consecutive_rejections():
    def ev(i, merge, action="set", event="rejected"):
        m = {"event": event, "action": action, "id": f"c{i}", "seq": i}
        if merge:
            m["_merge"] = True
        return m
    batch = [ev(0, False, event="accepted"), ev(1, True), ev(2, True), ev(3, True),
             ev(4, True, action="clear"), ev(5, False), ev(6, True), ev(7, True)]
    out = merge_events(batch, max_ids=2)
    assert [(m["id"], m.get("ids"), m.get("count")) for m in out] == [
        ("c0", None, None), ("c1", ["c1", "c2"], 2), ("c3", ["c3"], 1), ("c4", ["c4"], 1),
        ("c5", None, None), ("c6", ["c6", "c7"], 2)]
    assert all("_merge" not in m for m in out)


def test_statustext_notices_are_bounded(pair):
    ch, cl = pair
    for i in range(30):
        assert cl.send(b"nope", timeout_s=10.0)["event"] == "rejected"
    texts = ch.poll(0.1)
    assert len(texts) == 9 and texts[-1] == ("WARNING", "Disturbance: 22 more documents rejected")
    assert ch.poll(0.2) == []


def test_liveliness_token_follows_the_channel():
    port = free_port()
    ch = DisturbanceChannel(NAME, endpoint=endpoint(port))
    ch.start()
    with DisturbClient(NAME, connect=endpoint(port)) as cl:
        assert cl.wait_alive(10.0)
        ch.close()
        assert wait_until(lambda: not cl.wait_alive(0.3), 10.0)
    ch.close()  # idempotent


def test_config_file_replaces_default(tmp_path):
    port = free_port()
    cfg = tmp_path / "vehicle.json5"
    cfg.write_text("{ // standard zenoh config\n mode: 'peer',\n"
                   f" listen: {{ endpoints: ['tcp/127.0.0.1:{port}'] }},\n"
                   " scouting: { multicast: { enabled: false } },\n}\n")
    with DisturbanceChannel(NAME, config_path=cfg) as ch, \
            DisturbClient(NAME, connect=endpoint(port)) as cl:
        assert cl.wait_alive(10.0)
        send_and_apply(ch, cl, make_doc(STEP_X), 0.0)
        assert len(ch.active) == 1
    bad = tmp_path / "bad.json5"
    bad.write_text("{ mode: 'peer', listen: ")
    with pytest.raises(ChannelError, match="zenoh config"):
        DisturbanceChannel(NAME, config_path=bad)
    with pytest.raises(ChannelError, match="zenoh config"):
        DisturbanceChannel(NAME, config_path=tmp_path / "missing.json5")


def test_port_in_use_is_a_clear_error():
    port = free_port()
    with DisturbanceChannel(NAME, endpoint=endpoint(port)):
        other = DisturbanceChannel("other", endpoint=endpoint(port))
        with pytest.raises(ChannelError, match="cannot open the Zenoh session"):
            other.start()
        other.close()


def test_raw_zenoh_client_without_attachment_uses_document_id():
    """Any Zenoh client, no quadsto tool: correlation falls back to the document's id."""
    port = free_port()
    with DisturbanceChannel(NAME, endpoint=endpoint(port)) as ch:
        c = zenoh.Config()
        c.insert_json5("mode", '"client"')
        c.insert_json5("connect/endpoints", json.dumps([endpoint(port)]))
        c.insert_json5("scouting/multicast/enabled", "false")
        got = []
        with zenoh.open(c) as s:
            sub = s.declare_subscriber(keys(NAME)["events"], lambda smp: got.append(
                json.loads(smp.payload.to_bytes())))
            assert wait_until(lambda: any(r.ok for r in s.liveliness().get(
                keys(NAME)["alive"], timeout=1.0)), 10.0)
            s.put(keys(NAME)["disturbance"], make_doc(STEP_X, doc_id="raw-1"),
                  congestion_control=zenoh.CongestionControl.BLOCK)
            assert wait_until(lambda: got, 10.0)
            assert got[0]["event"] == "accepted" and got[0]["id"] == "raw-1"
            ch.poll(0.0)
            assert ch.active.doc_id == "raw-1"
            sub.undeclare()

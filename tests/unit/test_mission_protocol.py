"""The mission protocol class (vehicle/mission.py) and its item validation, without sockets.

Messages go through real MAVLink 2 framing (a GCS packer, the vehicle's parser), so source
ids and extension fields are what a client would really send.
"""

from __future__ import annotations

import math
import os

import pytest

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import common as mavlink  # noqa: E402

from vehicle.mission import RETRY_S, TIMEOUT_S, MissionProtocol, MissionStore  # noqa: E402
from vehicle.mission_items import MissionLimits, parse_item  # noqa: E402
from vehicle.telemetry import Home, _lat_lon, ned_from_lat_lon  # noqa: E402

HOME = Home()
M = mavlink
REL = M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT


class Gcs:
    """Frames messages as a ground station (sysid 255, compid 190) and parses them back."""

    def __init__(self, sysid: int = 255, compid: int = 190) -> None:
        self.tx = M.MAVLink(None, sysid, compid)
        self.rx = M.MAVLink(None, 1, 1)

    def __call__(self, msg):
        return self.rx.decode(bytearray(msg.pack(self.tx)))


def wp(seq, north=0.0, east=0.0, alt=5.0, cmd=M.MAV_CMD_NAV_WAYPOINT, frame=REL,
       p=(0.0, 0.0, 0.0, math.nan), legacy=False):
    lat, lon = _lat_lon(HOME, north, east)
    if legacy:
        return M.MAVLink_mission_item_message(1, 1, seq, frame, cmd, 0, 1, *p, lat / 1e7,
                                              lon / 1e7, alt, 0)
    return M.MAVLink_mission_item_int_message(1, 1, seq, frame, cmd, 0, 1, *p, lat, lon, alt, 0)


def mission4():
    return [wp(0, 0, 0, 5), wp(1, 10, 0, 5, p=(1.0, 0.5, 0, 90.0)), wp(2, 10, 10, 6),
            wp(3, 0, 0, 0, cmd=M.MAV_CMD_NAV_LAND)]


def types(reply):
    return [m.get_type() for m in reply.messages]


def upload(proto, gcs, items, t0=0.0, mtype=0):
    """Run a whole upload; returns the final reply (the ACK)."""
    r = proto.handle(gcs(M.MAVLink_mission_count_message(1, 1, len(items), mtype)), t0)
    for i, it in enumerate(items):
        assert types(r) == ["MISSION_REQUEST_INT"] and r.messages[0].seq == i, types(r)
        r = proto.handle(gcs(it), t0 + 0.01 * (i + 1))
    return r


@pytest.fixture
def setup():
    store = MissionStore()
    return store, MissionProtocol(store, lambda: HOME), Gcs()


def test_projection_round_trip():
    lat, lon = _lat_lon(HOME, 123.4, -56.7)
    n, e = ned_from_lat_lon(HOME, lat / 1e7, lon / 1e7)
    assert n == pytest.approx(123.4, abs=0.01) and e == pytest.approx(-56.7, abs=0.01)


def test_upload_download_round_trip_and_items(setup):
    store, proto, gcs = setup
    r = upload(proto, gcs, mission4())
    assert types(r) == ["MISSION_ACK"] and r.messages[0].type == M.MAV_MISSION_ACCEPTED
    assert r.messages[0].target_system == 255 and r.messages[0].target_component == 190
    assert len(store) == 4 and store.version == 1 and store.current == 0
    it = store.items[1]
    assert it.hold_s == 1.0 and it.acceptance_radius_m == 0.5
    assert it.yaw_rad == pytest.approx(math.pi / 2)
    n, e, d = it.ned(HOME)
    assert (n, e, d) == (pytest.approx(10, abs=0.01), pytest.approx(0, abs=0.01), -5.0)
    assert math.isnan(store.items[0].acceptance_radius_m)  # 0 -> NAV_ACC_RAD
    assert math.isnan(store.items[0].yaw_rad)
    assert store.items[3].ned(HOME)[2] == 0.0
    bc = store.take_broadcasts()
    assert [m.get_type() for m in bc] == ["MISSION_CURRENT"] and bc[0].total == 4
    # download: the same fields back
    r = proto.handle(gcs(M.MAVLink_mission_request_list_message(1, 1, 0)), 1.0)
    assert types(r) == ["MISSION_COUNT"] and r.messages[0].count == 4
    for i, sent in enumerate(mission4()):
        r = proto.handle(gcs(M.MAVLink_mission_request_int_message(1, 1, i, 0)), 1.1)
        got = r.messages[0]
        assert got.get_type() == "MISSION_ITEM_INT" and got.seq == i
        for f in ("frame", "command", "x", "y", "z", "param1", "param2", "param3"):
            assert getattr(got, f) == pytest.approx(getattr(sent, f)), f
        assert got.current == int(i == 0)
    r = proto.handle(gcs(M.MAVLink_mission_ack_message(1, 1, 0, 0)), 1.2)
    assert r.counter == "mission_download_done" and not proto.busy


def test_legacy_mission_request_and_item(setup):
    store, proto, gcs = setup
    r = proto.handle(gcs(M.MAVLink_mission_count_message(1, 1, 2, 0)), 0.0)
    r = proto.handle(gcs(wp(0, 3, 4, 5, legacy=True)), 0.1)
    assert types(r) == ["MISSION_REQUEST"]  # the peer spoke legacy: so do we
    r = proto.handle(gcs(wp(1, 0, 0, 0, cmd=M.MAV_CMD_NAV_LAND, legacy=True)), 0.2)
    assert r.messages[0].type == M.MAV_MISSION_ACCEPTED
    # legacy MISSION_ITEM carries degrees as float32: ~0.4 m steps at this latitude
    assert store.items[0].ned(HOME)[0] == pytest.approx(3, abs=0.5)
    r = proto.handle(gcs(M.MAVLink_mission_request_message(1, 1, 0, 0)), 0.3)
    got = r.messages[0]
    assert got.get_type() == "MISSION_ITEM" and got.x == pytest.approx(store.items[0].lat_deg)


@pytest.mark.parametrize("item, result", [
    (wp(1, cmd=M.MAV_CMD_NAV_LOITER_UNLIM), M.MAV_MISSION_UNSUPPORTED),
    (wp(1, cmd=M.MAV_CMD_DO_SET_SERVO), M.MAV_MISSION_UNSUPPORTED),
    (wp(1, frame=M.MAV_FRAME_LOCAL_NED), M.MAV_MISSION_UNSUPPORTED_FRAME),
    (wp(1, frame=M.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT), M.MAV_MISSION_UNSUPPORTED_FRAME),
    (wp(1, p=(-1.0, 0, 0, 0)), M.MAV_MISSION_INVALID_PARAM1),
    (wp(1, p=(math.inf, 0, 0, 0)), M.MAV_MISSION_INVALID_PARAM1),
    (wp(1, p=(0, -2.0, 0, 0)), M.MAV_MISSION_INVALID_PARAM2),
    (wp(1, p=(0, 0, 0, 720.0)), M.MAV_MISSION_INVALID_PARAM4),
    (wp(1, north=20_000.0), M.MAV_MISSION_INVALID_PARAM5_X),
    (wp(1, east=-20_000.0), M.MAV_MISSION_INVALID_PARAM6_Y),
    (M.MAVLink_mission_item_int_message(1, 1, 1, REL, 16, 0, 1, 0, 0, 0, 0, 91 * 10**7, 0, 5,
                                        0), M.MAV_MISSION_INVALID_PARAM5_X),
    (wp(1, alt=-1.0), M.MAV_MISSION_INVALID_PARAM7),
    (wp(1, alt=math.nan), M.MAV_MISSION_INVALID_PARAM7),
    (wp(1, alt=5000.0), M.MAV_MISSION_INVALID_PARAM7),
    (wp(1, alt=100.0, frame=M.MAV_FRAME_GLOBAL_INT), M.MAV_MISSION_INVALID_PARAM7),  # underground
    (wp(1, cmd=M.MAV_CMD_NAV_LOITER_TIME, p=(-5, 0, 0, 0)), M.MAV_MISSION_INVALID_PARAM1),
    (M.MAVLink_mission_item_int_message(1, 1, 1, 2, 178, 0, 1, 1, 99, -1, 0, 0, 0, 0, 0),
     M.MAV_MISSION_INVALID_PARAM2),
    (M.MAVLink_mission_item_int_message(1, 1, 1, 2, 178, 0, 1, 7, 5, -1, 0, 0, 0, 0, 0),
     M.MAV_MISSION_INVALID_PARAM1),
])
def test_bad_item_rejects_upload_and_keeps_previous_mission(setup, item, result):
    store, proto, gcs = setup
    upload(proto, gcs, mission4())
    before = (store.items, store.raw, store.version)
    r = proto.handle(gcs(M.MAVLink_mission_count_message(1, 1, 3, 0)), 10.0)
    r = proto.handle(gcs(wp(0, 1, 1, 3)), 10.1)
    r = proto.handle(gcs(item), 10.2)
    assert types(r) == ["MISSION_ACK"] and r.messages[0].type == result
    assert r.statustexts and r.statustexts[0][1].startswith("Mission rejected: item 1")
    assert (store.items, store.raw, store.version) == before and not proto.busy
    # the next upload starts cleanly
    assert upload(proto, gcs, mission4()[:2], t0=11.0).messages[0].type == 0 and len(store) == 2


def test_supported_items_parse():
    store = MissionStore()
    proto, gcs = MissionProtocol(store, lambda: HOME), Gcs()
    items = [M.MAVLink_mission_item_int_message(1, 1, 0, REL, 22, 0, 1, 0, 0, 0, math.nan, 0, 0,
                                                4.0, 0),  # takeoff "here"
             M.MAVLink_mission_item_int_message(1, 1, 1, 2, 178, 0, 1, 1, 3.5, -1, 0, 0, 0, 0, 0),
             wp(2, 5, 5, 4, cmd=M.MAV_CMD_NAV_LOITER_TIME, p=(2.0, 0, 0, 0)),
             M.MAVLink_mission_item_int_message(1, 1, 3, 2, 178, 0, 1, 1, -2, -1, 0, 0, 0, 0, 0),
             M.MAVLink_mission_item_int_message(1, 1, 4, 2, 20, 0, 1, 0, 0, 0, 0, 0, 0, 0, 0),
             wp(5, 1, 1, 488 + 3.0, frame=M.MAV_FRAME_GLOBAL_INT)]
    assert upload(proto, gcs, items).messages[0].type == M.MAV_MISSION_ACCEPTED
    to, sp, lo, sd, rtl, ab = store.items
    n, e, d = to.ned(HOME)
    assert math.isnan(n) and math.isnan(e) and d == -4.0
    assert sp.speed_mps == 3.5 and sp.speed_type == 1 and not sp.is_nav
    assert lo.hold_s == 2.0 and sd.speed_mps == -2.0 and rtl.command == 20
    assert ab.ned(HOME)[2] == pytest.approx(-3.0)
    moved = Home(HOME.lat_deg, HOME.lon_deg, HOME.alt_m + 1.0)
    assert ab.ned(moved)[2] == pytest.approx(-2.0) and lo.ned(moved)[2] == -4.0
    assert lo.ned(HOME, home_down_m=-1.5)[2] == -5.5  # relative: above a moved home point
    assert ab.ned(HOME, home_down_m=-1.5)[2] == pytest.approx(-3.0)  # AMSL: not moved


def test_ten_thousand_items_no_space_bounded(setup):
    store, proto, gcs = setup
    upload(proto, gcs, mission4())
    r = proto.handle(gcs(M.MAVLink_mission_count_message(1, 1, 10_000, 0)), 5.0)
    assert types(r) == ["MISSION_ACK"] and r.messages[0].type == M.MAV_MISSION_NO_SPACE
    assert len(store) == 4 and not proto.busy
    small = MissionStore(MissionLimits(max_items=3))
    p2 = MissionProtocol(small, lambda: HOME)
    assert p2.handle(gcs(M.MAVLink_mission_count_message(1, 1, 4, 0)), 0).messages[0].type == \
        M.MAV_MISSION_NO_SPACE
    assert upload(p2, gcs, mission4()[:3]).messages[0].type == M.MAV_MISSION_ACCEPTED


def test_retry_then_timeout_keeps_mission(setup):
    store, proto, gcs = setup
    upload(proto, gcs, mission4()[:1])
    proto.handle(gcs(M.MAVLink_mission_count_message(1, 1, 3, 0)), 0.0)
    proto.handle(gcs(wp(0)), 0.05)
    assert proto.poll(0.1).messages == []
    r = proto.poll(0.05 + RETRY_S)
    assert types(r) == ["MISSION_REQUEST_INT"] and r.messages[0].seq == 1
    resent = sum(len(proto.poll(0.05 + RETRY_S * k).messages) for k in range(2, 19))
    assert 10 <= resent <= 17  # one per retry interval, never a burst
    r = proto.poll(0.05 + TIMEOUT_S + 0.01)
    assert r.counter == "mission_upload_timeout" and "mission unchanged" in r.statustexts[0][1]
    assert not proto.busy and len(store) == 1
    assert proto.handle(gcs(wp(1)), 6.0).counter == "mission_item_unexpected"


def test_out_of_sequence_and_strangers_are_ignored(setup):
    store, proto, gcs = setup
    proto.handle(gcs(M.MAVLink_mission_count_message(1, 1, 2, 0)), 0.0)
    assert proto.handle(gcs(wp(1)), 0.1).counter == "mission_item_out_of_sequence"
    other = Gcs(sysid=254)
    assert proto.handle(other(wp(0)), 0.1).counter == "mission_item_unexpected"
    r = proto.handle(other(M.MAVLink_mission_count_message(1, 1, 1, 0)), 0.1)
    assert r.messages[0].type == M.MAV_MISSION_ERROR and r.counter == "mission_busy"
    # the partner repeating its COUNT before any item: request 0 again (our request was lost)
    r = proto.handle(gcs(M.MAVLink_mission_count_message(1, 1, 2, 0)), 0.2)
    assert types(r) == ["MISSION_REQUEST_INT"] and r.messages[0].seq == 0
    proto.handle(gcs(wp(0)), 0.3)
    r = proto.handle(gcs(M.MAVLink_mission_count_message(1, 1, 2, 0)), 0.3)
    assert r.messages[0].type == M.MAV_MISSION_ERROR  # mid-transfer: busy, as PX4
    assert proto.handle(gcs(wp(1)), 0.4).messages[0].type == M.MAV_MISSION_ACCEPTED
    # the final item again (our ACK was lost): the ACK again, nothing re-stored
    v = store.version
    r = proto.handle(gcs(wp(1)), 0.5)
    assert r.counter == "mission_ack_resent" and r.messages[0].type == 0 and store.version == v


def test_cancel_clear_count_zero_and_set_current(setup):
    store, proto, gcs = setup
    upload(proto, gcs, mission4())
    proto.handle(gcs(M.MAVLink_mission_count_message(1, 1, 2, 0)), 1.0)
    r = proto.handle(gcs(M.MAVLink_mission_ack_message(1, 1, M.MAV_MISSION_OPERATION_CANCELLED,
                                                       0)), 1.1)
    assert r.counter == "mission_upload_cancelled" and len(store) == 4 and not proto.busy
    store.take_broadcasts()
    assert types(proto.handle(gcs(M.MAVLink_mission_set_current_message(1, 1, 2)), 2)) == []
    bc = store.take_broadcasts()
    assert store.current == 2 and bc[0].get_type() == "MISSION_CURRENT" and bc[0].seq == 2
    r = proto.handle(gcs(M.MAVLink_mission_set_current_message(1, 1, 9)), 2)
    assert r.counter == "mission_set_current_invalid" and store.current == 2
    r = proto.handle(gcs(M.MAVLink_mission_clear_all_message(1, 1, 0)), 3)
    assert r.messages[0].type == M.MAV_MISSION_ACCEPTED and len(store) == 0
    assert store.mission_current().total == 65535
    assert store.mission_current().mission_state == M.MISSION_STATE_NO_MISSION
    upload(proto, gcs, mission4())
    r = proto.handle(gcs(M.MAVLink_mission_count_message(1, 1, 0, 0)), 4)
    assert r.messages[0].type == M.MAV_MISSION_ACCEPTED and len(store) == 0


@pytest.mark.parametrize("mtype", [M.MAV_MISSION_TYPE_FENCE, M.MAV_MISSION_TYPE_RALLY])
def test_fence_and_rally_are_empty(setup, mtype):
    store, proto, gcs = setup
    upload(proto, gcs, mission4())
    r = proto.handle(gcs(M.MAVLink_mission_request_list_message(1, 1, mtype)), 1)
    assert types(r) == ["MISSION_COUNT"] and r.messages[0].count == 0
    assert r.messages[0].mission_type == mtype and not proto.busy
    r = proto.handle(gcs(M.MAVLink_mission_request_int_message(1, 1, 0, mtype)), 1)
    assert r.messages[0].type == M.MAV_MISSION_INVALID_SEQUENCE
    r = proto.handle(gcs(M.MAVLink_mission_count_message(1, 1, 3, mtype)), 1)
    assert r.messages[0].type == M.MAV_MISSION_UNSUPPORTED and r.messages[0].mission_type == mtype
    for m in (M.MAVLink_mission_count_message(1, 1, 0, mtype),
              M.MAVLink_mission_clear_all_message(1, 1, mtype)):
        assert proto.handle(gcs(m), 1).messages[0].type == M.MAV_MISSION_ACCEPTED
    assert len(store) == 4  # the mission is untouched


def test_download_out_of_range_and_busy(setup):
    store, proto, gcs = setup
    upload(proto, gcs, mission4())
    r = proto.handle(gcs(M.MAVLink_mission_request_int_message(1, 1, 4, 0)), 1)
    assert r.messages[0].type == M.MAV_MISSION_INVALID_SEQUENCE
    proto.handle(gcs(M.MAVLink_mission_count_message(1, 1, 2, 0)), 2)
    r = proto.handle(gcs(M.MAVLink_mission_request_list_message(1, 1, 0)), 2)
    assert r.messages == [] and r.counter == "mission_busy"
    r = proto.handle(gcs(M.MAVLink_mission_clear_all_message(1, 1, 0)), 2)
    assert r.messages[0].type == M.MAV_MISSION_ERROR and len(store) == 4


def test_progress_and_reached_broadcasts_bounded():
    store = MissionStore()
    upload(MissionProtocol(store, lambda: HOME), Gcs(), mission4())
    store.take_broadcasts()
    store.set_progress(M.MISSION_STATE_ACTIVE, True)
    store.item_reached(0)
    store.set_current(1)
    got = store.take_broadcasts()
    assert [m.get_type() for m in got] == ["MISSION_CURRENT", "MISSION_ITEM_REACHED",
                                           "MISSION_CURRENT"]
    assert got[0].mission_state == M.MISSION_STATE_ACTIVE and got[0].mission_mode == 1
    assert got[2].seq == 1
    for i in range(1000):
        store.item_reached(i % 4)
    assert len(store.take_broadcasts()) == 64 and store.broadcasts_dropped == 1000 - 64


def test_limits_validated():
    with pytest.raises(ValueError):
        MissionLimits(max_items=0)
    with pytest.raises(ValueError):
        MissionLimits(max_speed_mps=math.nan)


# ---------------------------------------------------------------------- property: hostile input
from hypothesis import example, given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

_floats = st.one_of(st.floats(allow_nan=True, allow_infinity=True, width=32),
                    st.sampled_from([0.0, -1.0, -2.0, 1.0, 5.0, 360.0]))
_ints = st.integers(-2**31, 2**31 - 1)
_lat = st.one_of(_ints, st.just(_lat_lon(HOME, 3, 4)[0]))
_lon = st.one_of(_ints, st.just(_lat_lon(HOME, 3, 4)[1]))
_seq = st.integers(0, 12)
_type = st.sampled_from([0, 0, 0, 1, 2, 255, 7])
_cmd = st.sampled_from([16, 19, 20, 21, 22, 178, 17, 183, 0, 65535])
_frame = st.sampled_from([0, 2, 3, 5, 6, 1, 10, 255])


def _messages():
    count = st.builds(M.MAVLink_mission_count_message, st.just(1), st.just(1),
                      st.integers(0, 12) | st.integers(0, 65535), _type)
    item = st.builds(M.MAVLink_mission_item_int_message, st.just(1), st.just(1), _seq, _frame,
                     _cmd, st.integers(0, 1), st.integers(0, 1), _floats, _floats, _floats,
                     _floats, _lat, _lon, _floats, _type)
    legacy = st.builds(M.MAVLink_mission_item_message, st.just(1), st.just(1), _seq, _frame,
                       _cmd, st.integers(0, 1), st.integers(0, 1), _floats, _floats, _floats,
                       _floats, _floats, _floats, _floats, _type)
    req = st.builds(M.MAVLink_mission_request_int_message, st.just(1), st.just(1), _seq, _type)
    req_legacy = st.builds(M.MAVLink_mission_request_message, st.just(1), st.just(1), _seq,
                           _type)
    lst = st.builds(M.MAVLink_mission_request_list_message, st.just(1), st.just(1), _type)
    ack = st.builds(M.MAVLink_mission_ack_message, st.just(1), st.just(1),
                    st.sampled_from([0, 1, 15, 13]), _type)
    clear = st.builds(M.MAVLink_mission_clear_all_message, st.just(1), st.just(1), _type)
    cur = st.builds(M.MAVLink_mission_set_current_message, st.just(1), st.just(1), _seq)
    # whole uploads (COUNT then items 0..n-1), some with a hostile item in place of one
    upload = st.builds(lambda n, bad, k: [M.MAVLink_mission_count_message(1, 1, n, 0)]
                       + [bad if bad is not None and i == k else it
                          for i, it in enumerate(mission4()[:n])],
                       st.integers(1, 4), st.none() | item, st.integers(0, 3))
    single = st.one_of(count, item, item, legacy, req, req_legacy, lst, ack, clear, cur)
    return st.one_of(single.map(lambda m: [m]), upload)


@settings(max_examples=150, deadline=None)
@given(st.lists(st.tuples(_messages(), st.booleans(), st.floats(0.0, 6.0)), max_size=60))
@example([([M.MAVLink_mission_count_message(1, 1, 4, 0)] + mission4(), False, 1.0),
          ([M.MAVLink_mission_count_message(1, 1, 2, 0), wp(0), wp(1, alt=-5)], False, 1.0),
          ([M.MAVLink_mission_count_message(1, 1, 3, 0), wp(0)], True, 9.0)])
def test_hostile_message_sequences_never_raise_nor_half_store(events):
    """Any sequence of MISSION_* messages from two peers, at any times: no exception, replies
    well-formed, and the stored mission is always one complete upload (or empty)."""
    store = MissionStore(MissionLimits(max_items=8))
    proto = MissionProtocol(store, lambda: HOME)
    peers = (Gcs(), Gcs(sysid=254))
    now = 0.0
    packer = M.MAVLink(None, 1, 1)
    flat = [(m, second, dt / len(msgs)) for msgs, second, dt in events for m in msgs]
    for msg, second, dt in flat:
        now += dt
        try:
            framed = peers[second](msg)
        except Exception:  # pymavlink cannot pack it (e.g. an int field out of range): skip
            continue
        before = store.version
        for r in (proto.handle(framed, now), proto.poll(now)):
            for m in r.messages:
                m.pack(packer)  # every reply packs
        if store.version != before:
            assert len(store.items) == len(store.raw) <= 8
            assert [it.seq for it in store.items] == list(range(len(store.items)))
            for it, raw in zip(store.items, store.raw):  # each stored item re-validates
                assert parse_item(it.seq, raw, HOME, store.limits) == it
        assert 0 <= store.current <= max(len(store.items) - 1, 0)
        for m in store.take_broadcasts():
            m.pack(packer)



def test_service_poll_is_none_when_idle_and_carries_retries_and_broadcasts():
    from vehicle.counters import Counters
    from vehicle.mission_handlers import MissionService
    svc, counters, gcs = MissionService(["gcs", "offboard"], HOME), Counters(), Gcs()
    assert svc.poll(counters, 0.0) is None
    r = svc.handle(counters, "gcs", gcs(M.MAVLink_mission_count_message(1, 1, 2, 0)), 0.0)
    assert [m.get_type() for m in r.replies] == ["MISSION_REQUEST_INT"]
    per_link, bc = svc.poll(counters, RETRY_S + 0.01)
    assert [m.seq for m in per_link["gcs"].replies] == [0] and per_link["offboard"].replies == []
    assert bc == [] and counters.counts["mission_request_resent"] == 1
    svc.handle(counters, "gcs", gcs(wp(0)), 0.3)
    r = svc.handle(counters, "gcs", gcs(wp(1)), 0.4)
    assert r.replies[0].type == M.MAV_MISSION_ACCEPTED and r.statustexts
    per_link, bc = svc.poll(counters, 0.5)
    assert [m.get_type() for m in bc] == ["MISSION_CURRENT"]  # for every link
    assert svc.poll(counters, 0.6) is None
    assert svc.stats() == {"items": 2, "version": 1, "current": 0, "broadcasts_dropped": 0}


def test_executor_flies_relative_altitudes_above_a_moved_home():
    """After DO_SET_HOME moved home 2 m up (down -2), a relative 5 m waypoint is 7 m above the
    origin; an AMSL one stays where it was."""
    from vehicle.mission_exec import MissionExecutor
    from vehicle.modes import Sample
    from vehicle.params_table import ParamTable, default_specs
    from quadsto_sitl.params import Airframe
    store = MissionStore()
    upload(MissionProtocol(store, lambda: HOME), Gcs(),
           [wp(0, 4, 0, 5.0), wp(1, 4, 4, HOME.alt_m + 3.0, frame=M.MAV_FRAME_GLOBAL_INT)])
    params = ParamTable(default_specs(Airframe(), 1, 4, 1000))
    home_down = [-2.0]
    ex = MissionExecutor(store, params, HOME, lambda: home_down[0])
    goal, _, _ = ex.start(Sample(0.0, True, False, (0.0, 0.0, -3.0)), None)
    assert goal.position_ned[2] == pytest.approx(-7.0) and ex.target[2] == pytest.approx(-7.0)
    store.set_current(1)
    goal, _, _ = ex.start(Sample(1.0, True, False, (0.0, 0.0, -3.0)), None)
    assert goal.position_ned[2] == pytest.approx(-3.0)  # AMSL: 3 m above the origin
    assert MissionExecutor(store, params, HOME).home_down_fn() == 0.0

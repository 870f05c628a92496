"""The MAVLink mission protocol as PX4 runs it, without sockets: messages in, replies out.

Contract for the code that flies missions (AUTO.MISSION, MISSION_START) and for the runner:

``MissionStore`` (one per vehicle) holds the mission:

- ``items`` -> tuple[MissionItem, ...] (vehicle.mission_items): validated, complete. It is
  replaced only when an upload succeeds or on a clear, never half-written: a rejected, cancelled
  or timed-out upload leaves the previous mission. ``version`` grows by one at each replacement
  (an executor that sees it change restarts from ``current``, which a new mission resets to 0).
- ``item.ned(origin, home_down_m=0.0)`` -> (north, east, down) m in the local frame around the
  flat-earth origin (NaN: not given, e.g. a takeoff "here"); relative altitudes are above the
  home point, which DO_SET_HOME may have moved to ``home_down_m``.
- ``current`` (seq to fly next); ``set_current(seq) -> bool`` (False: out of range);
  ``item_reached(seq)`` queues MISSION_ITEM_REACHED; ``set_progress(state, in_mission_mode)``
  sets MISSION_CURRENT's mission_state (MISSION_STATE_NOT_STARTED, ACTIVE, PAUSED, COMPLETE)
  and mission_mode. The executor calls these; it never builds messages.
- ``take_broadcasts()`` -> messages for every link (MISSION_ITEM_REACHED, MISSION_CURRENT after
  a change), drained by the runner each loop (bounded: the oldest are dropped and counted).
- ``mission_current()`` -> the MISSION_CURRENT message (the runner streams it at 1 Hz).

``MissionProtocol(store, home_fn)`` (one per link: each link has its own transfer, as each
PX4 MAVLink instance does) answers MISSION_COUNT, MISSION_ITEM(_INT), MISSION_REQUEST_LIST,
MISSION_REQUEST(_INT), MISSION_ACK, MISSION_CLEAR_ALL, MISSION_SET_CURRENT:
``handle(msg, now_s) -> Reply`` (messages for the sender, STATUSTEXT events, a counter name)
and ``poll(now_s) -> Reply`` (the retry of a lost request, or the end of a dead transfer).

Upload (type 0): MISSION_COUNT -> MISSION_REQUEST_INT 0..n-1 (legacy MISSION_REQUEST if the
peer spoke the legacy protocol) -> MISSION_ACK. Each item is validated as it arrives; the first
invalid one ends the transfer with its MAV_MISSION_* result. A count above
``limits.max_items`` gets MAV_MISSION_NO_SPACE before anything is stored; count 0 clears. The
request is re-sent after ``RETRY_S`` of silence, the transfer abandoned after ``TIMEOUT_S``.
A second MISSION_COUNT while receiving re-sends request 0 if nothing arrived yet, else gets
MAV_MISSION_ERROR ("busy"), as PX4. Download: MISSION_REQUEST_LIST -> MISSION_COUNT ->
MISSION_ITEM_INT for each request (MISSION_ITEM for a legacy MISSION_REQUEST) -> the peer's
MISSION_ACK. Fence (1) and rally (2) are empty lists: downloads get count 0, an upload of
count 0 or a clear is ACCEPTED, any other upload MAV_MISSION_UNSUPPORTED.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field

from .mission_items import (POSITIONAL, MissionItem, MissionLimits, RawItem, parse_item,
                            raw_from_message)
from .telemetry import Home, mavlink

TYPE_MISSION = mavlink.MAV_MISSION_TYPE_MISSION
TYPE_FENCE = mavlink.MAV_MISSION_TYPE_FENCE
TYPE_RALLY = mavlink.MAV_MISSION_TYPE_RALLY
TYPE_ALL = mavlink.MAV_MISSION_TYPE_ALL
RETRY_S = 0.25     # PX4's default mission retry timeout
TIMEOUT_S = 5.0    # PX4's default mission protocol timeout
MAX_BROADCASTS = 64
UINT16_MAX = 65535


@dataclass
class Reply:
    """What one message (or a poll) asks the link to do."""

    messages: list = field(default_factory=list)      # for the peer that talked to us
    statustexts: list = field(default_factory=list)   # (severity, text) for every link
    counter: str | None = None                        # an event the runner counts


class MissionStore:
    """The vehicle's mission (see the module docstring)."""

    def __init__(self, limits: MissionLimits | None = None) -> None:
        self.limits = limits or MissionLimits()
        self.items: tuple[MissionItem, ...] = ()
        self.raw: tuple[RawItem, ...] = ()
        self.version = 0
        self.current = 0
        self.state = mavlink.MISSION_STATE_NO_MISSION
        self.in_mission_mode = False
        self.broadcasts_dropped = 0
        self._out: deque = deque()

    def __len__(self) -> int:
        return len(self.items)

    def replace(self, items: list[MissionItem], raw: list[RawItem]) -> None:
        """Install a complete, validated mission (or an empty one: clear)."""
        self.items = tuple(items)
        self.raw = tuple(raw)
        self.version += 1
        self.current = 0
        self.state = (mavlink.MISSION_STATE_NOT_STARTED if items
                      else mavlink.MISSION_STATE_NO_MISSION)
        self._queue(self.mission_current())

    def set_current(self, seq: int) -> bool:
        if not 0 <= seq < len(self.items):
            return False
        self.current = seq
        self._queue(self.mission_current())
        return True

    def item_reached(self, seq: int) -> None:
        self._queue(mavlink.MAVLink_mission_item_reached_message(seq))

    def set_progress(self, state: int, in_mission_mode: bool) -> None:
        changed = (state, in_mission_mode) != (self.state, self.in_mission_mode)
        self.state = state if self.items else mavlink.MISSION_STATE_NO_MISSION
        self.in_mission_mode = in_mission_mode
        if changed:
            self._queue(self.mission_current())

    def mission_current(self):
        total = len(self.items) if self.items else UINT16_MAX
        mode = 1 if self.in_mission_mode else 2
        return mavlink.MAVLink_mission_current_message(self.current, total, self.state, mode)

    @property
    def pending(self) -> bool:
        """Broadcasts wait to be taken."""
        return bool(self._out)

    def take_broadcasts(self) -> list:
        out = list(self._out)
        self._out.clear()
        return out

    def _queue(self, msg) -> None:
        if len(self._out) >= MAX_BROADCASTS:
            self._out.popleft()
            self.broadcasts_dropped += 1
        self._out.append(msg)


@dataclass
class _Transfer:
    kind: str            # "upload" | "download"
    sysid: int
    compid: int
    mission_type: int
    count: int
    last_recv_s: float
    last_sent_s: float
    next_seq: int = 0
    items: list = field(default_factory=list)
    raw: list = field(default_factory=list)


class MissionProtocol:
    """One link's side of the mission protocol (see the module docstring)."""

    def __init__(self, store: MissionStore, home_fn: Callable[[], Home]) -> None:
        self.store = store
        self.home_fn = home_fn
        self.int_mode = True  # False once the peer used legacy MISSION_REQUEST/MISSION_ITEM
        self.transfer: _Transfer | None = None
        self._last_upload: tuple | None = None  # (sysid, compid, type, last seq) of the last one
        self._handlers = {
            "MISSION_COUNT": self._count, "MISSION_ITEM_INT": self._item,
            "MISSION_ITEM": self._item, "MISSION_REQUEST_LIST": self._request_list,
            "MISSION_REQUEST_INT": self._request, "MISSION_REQUEST": self._request,
            "MISSION_ACK": self._peer_ack, "MISSION_CLEAR_ALL": self._clear,
            "MISSION_SET_CURRENT": self._set_current,
        }

    MESSAGES = ("MISSION_COUNT", "MISSION_ITEM_INT", "MISSION_ITEM", "MISSION_REQUEST_LIST",
                "MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_ACK", "MISSION_CLEAR_ALL",
                "MISSION_SET_CURRENT")

    @property
    def busy(self) -> bool:
        return self.transfer is not None

    def handle(self, msg, now_s: float) -> Reply:
        return self._handlers[msg.get_type()](msg, now_s)

    # ------------------------------------------------------------------ helpers
    @staticmethod
    def _ack_msg(sysid: int, compid: int, result: int, mission_type: int):
        return mavlink.MAVLink_mission_ack_message(sysid, compid, result, mission_type)

    @staticmethod
    def _peer(msg) -> tuple[int, int]:
        return msg.get_srcSystem(), msg.get_srcComponent()

    def _is_partner(self, msg) -> bool:
        t = self.transfer
        return t is not None and self._peer(msg) == (t.sysid, t.compid)

    def _request_msg(self, t: _Transfer):
        cls = (mavlink.MAVLink_mission_request_int_message if self.int_mode
               else mavlink.MAVLink_mission_request_message)
        return cls(t.sysid, t.compid, t.next_seq, t.mission_type)

    def _item_msg(self, sysid: int, compid: int, seq: int, legacy: bool):
        r = self.store.raw[seq]
        current = int(seq == self.store.current)
        if legacy:
            x, y = (r.x / 1e7, r.y / 1e7) if r.command in POSITIONAL else (float(r.x), float(r.y))
            return mavlink.MAVLink_mission_item_message(
                sysid, compid, seq, r.frame, r.command, current, r.autocontinue, r.param1,
                r.param2, r.param3, r.param4, x, y, r.z, TYPE_MISSION)
        return mavlink.MAVLink_mission_item_int_message(
            sysid, compid, seq, r.frame, r.command, current, r.autocontinue, r.param1, r.param2,
            r.param3, r.param4, r.x, r.y, r.z, TYPE_MISSION)

    # ------------------------------------------------------------------ upload
    def _count(self, msg, now_s: float) -> Reply:
        sysid, compid = self._peer(msg)
        mtype, count = msg.mission_type, msg.count
        t = self.transfer
        if t is not None:
            if t.kind == "upload" and self._is_partner(msg) and t.next_seq == 0:
                t.last_recv_s = t.last_sent_s = now_s  # our first request was lost: again
                return Reply([self._request_msg(t)], counter="mission_request_resent")
            return Reply([self._ack_msg(sysid, compid, mavlink.MAV_MISSION_ERROR, mtype)],
                         [("CRITICAL", "Mission upload refused: busy")], "mission_busy")
        if mtype in (TYPE_FENCE, TYPE_RALLY):
            if count == 0:
                return Reply([self._ack_msg(sysid, compid, mavlink.MAV_MISSION_ACCEPTED, mtype)])
            what = "fence" if mtype == TYPE_FENCE else "rally points"
            return Reply([self._ack_msg(sysid, compid, mavlink.MAV_MISSION_UNSUPPORTED, mtype)],
                         [("WARNING", f"Mission upload refused: no {what} support")],
                         "mission_type_unsupported")
        if mtype != TYPE_MISSION:
            return Reply([self._ack_msg(sysid, compid, mavlink.MAV_MISSION_UNSUPPORTED, mtype)],
                         counter="mission_type_unsupported")
        limit = self.store.limits.max_items
        if count > limit:
            return Reply([self._ack_msg(sysid, compid, mavlink.MAV_MISSION_NO_SPACE, mtype)],
                         [("CRITICAL", f"Mission upload refused: {count} items, at most "
                           f"{limit}")], "mission_no_space")
        if count == 0:
            self.store.replace([], [])
            return Reply([self._ack_msg(sysid, compid, mavlink.MAV_MISSION_ACCEPTED, mtype)],
                         counter="mission_cleared")
        self._last_upload = None
        self.transfer = t = _Transfer("upload", sysid, compid, mtype, count, now_s, now_s)
        return Reply([self._request_msg(t)])

    def _item(self, msg, now_s: float) -> Reply:
        t = self.transfer
        if t is None and self._last_upload == (*self._peer(msg), msg.mission_type, msg.seq):
            sysid, compid = self._peer(msg)  # the peer missed our final ACK: send it again
            return Reply([self._ack_msg(sysid, compid, mavlink.MAV_MISSION_ACCEPTED,
                                        msg.mission_type)], counter="mission_ack_resent")
        if t is None or t.kind != "upload" or not self._is_partner(msg) \
                or msg.mission_type != t.mission_type:
            return Reply(counter="mission_item_unexpected")
        if msg.get_type() == "MISSION_ITEM":
            self.int_mode = False
        t.last_recv_s = now_s
        if msg.seq != t.next_seq:  # a duplicate or early item: the retry asks again
            return Reply(counter="mission_item_out_of_sequence")
        raw = raw_from_message(msg)
        parsed = parse_item(msg.seq, raw, self.home_fn(), self.store.limits)
        if not isinstance(parsed, MissionItem):
            result, reason = parsed
            self.transfer = None  # the staged items are dropped; the stored mission stays
            return Reply([self._ack_msg(t.sysid, t.compid, result, t.mission_type)],
                         [("CRITICAL", f"Mission rejected: {reason}")], "mission_rejected")
        t.items.append(parsed)
        t.raw.append(raw)
        t.next_seq += 1
        if t.next_seq < t.count:
            t.last_sent_s = now_s
            return Reply([self._request_msg(t)])
        self.transfer = None
        self.store.replace(t.items, t.raw)
        self._last_upload = (t.sysid, t.compid, t.mission_type, t.count - 1)
        return Reply([self._ack_msg(t.sysid, t.compid, mavlink.MAV_MISSION_ACCEPTED, t.mission_type)],
                     [("INFO", f"Mission accepted: {t.count} items")], "mission_accepted")

    # ------------------------------------------------------------------ download
    def _request_list(self, msg, now_s: float) -> Reply:
        sysid, compid = self._peer(msg)
        mtype = msg.mission_type
        t = self.transfer
        if t is not None and not (t.kind == "download" and self._is_partner(msg)):
            return Reply(statustexts=[("INFO", "Mission download request ignored, already "
                                       "active")], counter="mission_busy")
        self.transfer = None
        count = len(self.store) if mtype == TYPE_MISSION else 0
        if count:
            self.transfer = _Transfer("download", sysid, compid, mtype, count, now_s, now_s)
        return Reply([mavlink.MAVLink_mission_count_message(sysid, compid, count, mtype)])

    def _request(self, msg, now_s: float) -> Reply:
        sysid, compid = self._peer(msg)
        legacy = msg.get_type() == "MISSION_REQUEST"
        if legacy:
            self.int_mode = False
        t = self.transfer
        if t is not None and t.kind == "upload":
            return Reply(counter="mission_request_unexpected")
        if t is not None and self._is_partner(msg):
            t.last_recv_s = now_s
        n = len(self.store) if msg.mission_type == TYPE_MISSION else 0
        if not 0 <= msg.seq < n:
            return Reply([self._ack_msg(sysid, compid, mavlink.MAV_MISSION_INVALID_SEQUENCE,
                                    msg.mission_type)], counter="mission_request_out_of_range")
        return Reply([self._item_msg(sysid, compid, msg.seq, legacy)])

    def _peer_ack(self, msg, now_s: float) -> Reply:
        """The peer's MISSION_ACK ends our download; OPERATION_CANCELLED ends an upload too."""
        t = self.transfer
        if t is None or not self._is_partner(msg):
            return Reply(counter="mission_ack_unexpected")
        if t.kind == "download":
            self.transfer = None
            ok = msg.type == mavlink.MAV_MISSION_ACCEPTED
            return Reply(counter="mission_download_done" if ok else "mission_download_failed")
        if msg.type == mavlink.MAV_MISSION_OPERATION_CANCELLED:
            self.transfer = None
            return Reply(statustexts=[("INFO", "Mission upload cancelled: mission unchanged")],
                         counter="mission_upload_cancelled")
        return Reply(counter="mission_ack_unexpected")

    # ------------------------------------------------------------------ the rest
    def _clear(self, msg, now_s: float) -> Reply:
        sysid, compid = self._peer(msg)
        mtype = msg.mission_type
        if self.transfer is not None and self.transfer.kind == "upload":
            return Reply([self._ack_msg(sysid, compid, mavlink.MAV_MISSION_ERROR, mtype)],
                         [("CRITICAL", "Mission clear refused: busy")], "mission_busy")
        if mtype in (TYPE_MISSION, TYPE_ALL):
            self.store.replace([], [])
        elif mtype not in (TYPE_FENCE, TYPE_RALLY):
            return Reply([self._ack_msg(sysid, compid, mavlink.MAV_MISSION_UNSUPPORTED, mtype)])
        return Reply([self._ack_msg(sysid, compid, mavlink.MAV_MISSION_ACCEPTED, mtype)],
                     counter="mission_cleared")

    def _set_current(self, msg, now_s: float) -> Reply:
        if self.store.set_current(msg.seq):
            return Reply()  # the store broadcasts MISSION_CURRENT
        return Reply(statustexts=[("CRITICAL", f"Mission: set current {msg.seq} not in list "
                                   f"({len(self.store)} items)")],
                     counter="mission_set_current_invalid")

    def poll(self, now_s: float) -> Reply:
        t = self.transfer
        if t is None:
            return Reply()
        if now_s - t.last_recv_s > TIMEOUT_S:
            self.transfer = None
            if t.kind == "upload":
                return Reply(statustexts=[("WARNING", f"Mission upload timed out at item "
                                           f"{t.next_seq} of {t.count}: mission unchanged")],
                             counter="mission_upload_timeout")
            return Reply(counter="mission_download_timeout")
        if t.kind == "upload" and now_s - t.last_sent_s >= RETRY_S:
            t.last_sent_s = now_s
            return Reply([self._request_msg(t)], counter="mission_request_resent")
        return Reply()

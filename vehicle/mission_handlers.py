"""The MISSION_* message handlers: the runner's side of vehicle.mission (one protocol per link).

``MissionService`` owns the vehicle's MissionStore and one MissionProtocol per link; ``TABLE``
routes every MISSION_* message type to it. The runner calls ``poll(now_s)`` each loop for the
retries and timeouts of a transfer and for the store's broadcasts (MISSION_ITEM_REACHED and
MISSION_CURRENT changes), which go out on every link.
"""

from __future__ import annotations

from typing import Any

from .field_ranges import rounded
from .handlers import Handler, Result, Vehicle
from .link import Link
from .mission import MissionProtocol, MissionStore, Reply
from .mission_items import MissionLimits
from .telemetry import Home, command_ack, mavlink

# Counters that mean "a client's request was refused": logged (rate-limited), not just counted.
_NOTED = frozenset({"mission_rejected", "mission_no_space", "mission_busy",
                    "mission_type_unsupported", "mission_upload_timeout",
                    "mission_set_current_invalid", "mission_request_out_of_range"})


class MissionService:
    """The store plus each link's protocol state."""

    def __init__(self, link_names, home: Home, limits: MissionLimits | None = None) -> None:
        self.store = MissionStore(limits)
        self.home = home
        self.protocols = {n: MissionProtocol(self.store, lambda: self.home) for n in link_names}

    def handle(self, counters, link_name: str, msg, now_s: float) -> Result:
        return _result(counters, self.protocols[link_name].handle(msg, now_s))

    def poll(self, counters, now_s: float) -> tuple[dict[str, Result], list] | None:
        """Per link, what its transfer needs now; and the broadcasts for every link. None when
        there is nothing to do (no transfer, no broadcast): the loop calls this every pass."""
        if not self.store.pending:
            for p in self.protocols.values():  # a loop, not any(generator): every pass
                if p.busy:
                    break
            else:
                return None
        out = {n: _result(counters, p.poll(now_s)) for n, p in self.protocols.items()}
        return out, self.store.take_broadcasts()

    def stats(self) -> dict[str, Any]:
        s = self.store
        return {"items": len(s), "version": s.version, "current": s.current,
                "broadcasts_dropped": s.broadcasts_dropped}


def _result(counters, reply: Reply) -> Result:
    if reply.counter is not None:
        if reply.counter in _NOTED:
            why = "; ".join(t for _, t in reply.statustexts) or reply.counter
            counters.note(reply.counter, why)
        else:
            counters.count(reply.counter)
    return Result(list(reply.messages), list(reply.statustexts))


def _mission(v: Vehicle, link: Link, msg) -> Result:
    return v.mission.handle(v.counters, link.name, msg, v.now())


def _set_mission_current(v: Vehicle, link: Link, msg, p: tuple) -> Result:
    """MAV_CMD_DO_SET_MISSION_CURRENT: param1 the item (-1: keep), param2 = 1 resets the
    mission's progress to NOT_STARTED. ACCEPTED, or DENIED for an item not in the mission."""
    store = v.mission.store  # (param1 -1 .. MAX_MISSION_ITEMS-1, param2 0/1: field_ranges)
    seq, reset = rounded(p[0]), rounded(p[1]) == 1
    ok = seq == -1 or 0 <= seq < len(store)
    if ok and seq != -1:
        store.set_current(seq)
    if ok and reset:
        store.set_progress(mavlink.MISSION_STATE_NOT_STARTED, store.in_mission_mode)
    if not ok:
        v.counters.note("mission_set_current_invalid", f"DO_SET_MISSION_CURRENT {seq}")
    return Result([command_ack(msg.command, mavlink.MAV_RESULT_ACCEPTED if ok
                               else mavlink.MAV_RESULT_DENIED, msg)])


TABLE: dict[str, Handler] = {name: _mission for name in MissionProtocol.MESSAGES}
"""MISSION_* message type -> handler (the runner's Dispatcher merges it)."""
COMMANDS = {mavlink.MAV_CMD_DO_SET_MISSION_CURRENT: _set_mission_current}
"""Mission command id -> CommandHandler (merged into the runner's command table)."""

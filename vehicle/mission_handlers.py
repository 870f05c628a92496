"""The MISSION_* message handlers: the runner's side of vehicle.mission (one protocol per link).

``MissionService`` owns the vehicle's MissionStore and one MissionProtocol per link; ``TABLE``
routes every MISSION_* message type to it. The runner calls ``poll(now_s)`` each loop for the
retries and timeouts of a transfer and for the store's broadcasts (MISSION_ITEM_REACHED and
MISSION_CURRENT changes), which go out on every link.
"""

from __future__ import annotations

from typing import Any

from .handlers import Handler, Result, Vehicle
from .link import Link
from .mission import MissionProtocol, MissionStore, Reply
from .mission_items import MissionLimits
from .telemetry import Home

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

    def poll(self, counters, now_s: float) -> tuple[dict[str, Result], list]:
        """Per link, what its transfer needs now; and the broadcasts for every link."""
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


TABLE: dict[str, Handler] = {name: _mission for name in MissionProtocol.MESSAGES}
"""MISSION_* message type -> handler (the runner's Dispatcher merges it)."""

"""Who may answer for a vehicle on Zenoh: its session id, as its own liveliness tokens say.

The vehicle holds two tokens (vehicle/zenoh_channel.py): ``quadsto/<v>/alive`` and
``quadsto/<v>/alive/<zid>``, where ``<zid>`` is its session's ZenohId (hex). A tool resolves
that id first and then accepts a reply on ``quadsto/<v>/disturbance`` only from it: the query
asks every queryable (QueryTarget.ALL) and keeps every reply (ConsolidationMode.NONE), because
the defaults (BEST_MATCHING, AUTO consolidation) hand back one reply chosen by Zenoh, which an
impostor's queryable can win; each reply's ``replier_id`` is then checked against the id.

What this proves depends on the network:

* With the shipped access control (examples/zenoh/vehicle-secure.json5) no remote session may
  declare a token or a queryable, or reply, under ``quadsto/**``: only the vehicle's own session
  does, so the id is the vehicle's and an impostor's declarations never reach a tool.
* Open (the default loopback session, no auth): anyone who can reach the endpoint can declare
  tokens and queryables. Two sessions that claim ``<v>`` are refused as ambiguous and replies
  from any other session are ignored (counted, named), but a lone impostor, or one that builds
  its own Zenoh to lie about its replier id, is not caught: only authentication closes that.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import zenoh

from vehicle.zenoh_channel import ChannelError, id_token_key, keys

__all__ = ["IdentityError", "IdentifiedReplies", "vehicle_ids", "vehicle_id",
           "identified_replies", "alive_tokens", "wait_alive"]

OPEN_NETWORK_HINT = ("on a network without authentication anyone can declare it; start the "
                     "vehicle with examples/zenoh/vehicle-secure.json5")


class IdentityError(ChannelError):
    """The vehicle's identity cannot be established (none, or several sessions claim it)."""


@dataclass(frozen=True)
class IdentifiedReplies:
    """The payloads of the vehicle's own replies and the ids of the sessions ignored."""
    vehicle_id: str
    payloads: tuple[bytes, ...]
    foreign_ids: tuple[str, ...]


def _zid_of(replier) -> str | None:
    """The hex ZenohId of a reply's replier (an EntityGlobalId), or None when Zenoh gave none."""
    zid = getattr(replier, "zid", None)
    return None if zid is None else str(zid)


def vehicle_ids(session, vehicle_name: str, timeout_s: float) -> list[str]:
    """The session ids that hold quadsto/<v>/alive/<zid> (one for a genuine, alone vehicle)."""
    ids: list[str] = []
    for reply in session.liveliness().get(id_token_key(vehicle_name, "*"), timeout=timeout_s):
        if reply.ok is not None:
            zid = str(reply.ok.key_expr).rsplit("/", 1)[-1]
            if zid not in ids:
                ids.append(zid)
    return ids


def vehicle_id(session, vehicle_name: str, timeout_s: float) -> str:
    """The one session id of vehicle `vehicle_name`; IdentityError if none or several."""
    ids = vehicle_ids(session, vehicle_name, timeout_s)
    if len(ids) == 1:
        return ids[0]
    if not ids:
        raise IdentityError(f"vehicle {vehicle_name!r} does not advertise its Zenoh session id "
                            f"({id_token_key(vehicle_name, '<id>')}): not a quadsto vehicle, or "
                            f"not this version; its replies cannot be told from an impostor's")
    raise IdentityError(f"{len(ids)} Zenoh sessions claim to be vehicle {vehicle_name!r} "
                        f"({', '.join(ids)}): refusing to trust any; {OPEN_NETWORK_HINT}")


def identified_replies(session, key: str, vehicle_id: str, timeout_s: float) \
        -> IdentifiedReplies:
    """Every reply on `key`, kept only from session `vehicle_id` (the others' ids returned)."""
    own: list[bytes] = []
    foreign: list[str] = []
    for reply in session.get(key, target=zenoh.QueryTarget.ALL,
                             consolidation=zenoh.ConsolidationMode.NONE, timeout=timeout_s):
        if reply.ok is None:
            continue
        zid = _zid_of(reply.replier_id)
        if zid == vehicle_id:
            own.append(reply.ok.payload.to_bytes())
        else:
            foreign.append(zid or "unknown")
    return IdentifiedReplies(vehicle_id, tuple(own), tuple(foreign))


def alive_tokens(session, timeout_s: float) -> dict[str, list[str]]:
    """{vehicle name: [session ids its id tokens name]} for every quadsto/<v>/alive visible.

    One liveliness query (quadsto/*/alive/** matches both tokens). A name whose id list is
    empty advertises no id; one with several ids is claimed by several sessions.
    """
    alive: dict[str, list[str]] = {}
    ids: dict[str, list[str]] = {}
    for reply in session.liveliness().get("quadsto/*/alive/**", timeout=timeout_s):
        if reply.ok is None:
            continue
        parts = str(reply.ok.key_expr).split("/")
        if len(parts) == 3:
            alive.setdefault(parts[1], [])
        elif len(parts) == 4:
            lst = ids.setdefault(parts[1], [])
            if parts[3] not in lst:
                lst.append(parts[3])
    return {name: ids.get(name, []) for name in alive}


def wait_alive(session, vehicle_name: str, timeout_s: float) -> bool:
    """True once the vehicle's liveliness token is visible from `session` (bounded in time)."""
    key = keys(vehicle_name)["alive"]
    deadline = time.monotonic() + timeout_s
    while True:
        left = deadline - time.monotonic()
        if left <= 0:
            return False
        for reply in session.liveliness().get(key, timeout=min(left, 1.0)):
            if reply.ok is not None:
                return True
        time.sleep(min(0.05, max(0.0, deadline - time.monotonic())))

"""DisturbClient: a ground-side Zenoh session on one vehicle's disturbance keys.

Every put carries a correlation id as its Zenoh attachment; the vehicle echoes it as the "id"
of its events, so a caller waits for the answer to *its* document. Puts use congestion control
BLOCK so no document is lost on the way. show() accepts only the vehicle's own reply (the
session its id token names: vehicle/zenoh_identity.py). `quadsto-gcs disturb` (disturb.py) is
the command around it.
"""

from __future__ import annotations

import json
import queue
import threading
import time
import uuid
from pathlib import Path

import zenoh

from vehicle.zenoh_channel import ChannelError, endpoints_of, keys, make_config, zenoh_error_text
from vehicle.zenoh_identity import identified_replies, vehicle_id, wait_alive

__all__ = ["DisturbClient", "DEFAULT_CONNECT"]

DEFAULT_CONNECT = "tcp/127.0.0.1:7447"


class DisturbClient:
    """A ground-side session on one vehicle's disturbance keys.

    Parameters
    ----------
    vehicle_name : str
    connect : str or None
        Endpoint to connect to (the vehicle or a router); None with `config_path` = as the file
        says.
    config_path : path, optional
        A standard Zenoh JSON5 config replacing the default (client mode, scouting off).
    mode : str
        Zenoh mode when no config file is given ("client" or "peer").
    max_events : int
        Events buffered for the caller (>= 1). A tool that never reads them keeps at most this
        many, the newest: each older one pushed out is counted in `events_dropped`. Every
        event that arrived is counted in `events_received`, payloads that are not a JSON
        object in `events_bad`.
    """

    def __init__(self, vehicle_name: str, *, connect: str | None = DEFAULT_CONNECT,
                 config_path: str | Path | None = None, mode: str = "client",
                 max_events: int = 10000) -> None:
        self.vehicle_name = vehicle_name
        self.keys = keys(vehicle_name)
        self._config = make_config(mode=mode, connect=[connect] if connect else None,
                                   config_path=config_path)
        if int(max_events) < 1:
            raise ValueError(f"max_events must be >= 1, got {max_events!r}")
        self._events: queue.Queue = queue.Queue(maxsize=int(max_events))
        self._count_lock = threading.Lock()  # Zenoh may call back from several threads
        self.events_received = 0
        self.events_bad = 0
        self.events_dropped = 0
        self._session = None
        self._sub = None
        self.foreign_repliers: tuple[str, ...] = ()  # sessions whose replies show() ignored

    def open(self) -> DisturbClient:
        try:
            self._session = zenoh.open(self._config)
        except Exception as exc:
            where = ", ".join(endpoints_of(self._config)) or "the configured endpoints"
            raise ChannelError(
                f"cannot connect to {where} ({zenoh_error_text(exc)}): nothing listens there, "
                f"or it refused this session (user/password or TLS certificate in "
                f"--zenoh-config)") from None
        self._sub = self._session.declare_subscriber(self.keys["events"], self._on_event)
        return self

    def close(self) -> None:
        session, self._session = self._session, None
        if session is None:
            return
        try:
            self._sub.undeclare()
        except Exception:
            pass
        session.close()

    def __enter__(self) -> DisturbClient:
        return self.open()

    def __exit__(self, *exc) -> None:
        self.close()

    def _on_event(self, sample) -> None:
        with self._count_lock:
            self.events_received += 1
            try:
                ev = json.loads(sample.payload.to_bytes())
            except (ValueError, UnicodeDecodeError):
                ev = None
            if not isinstance(ev, dict):
                self.events_bad += 1
                return
            # Bounded: the oldest event gives way (counted). The lock makes the drop-then-put
            # atomic against other callbacks; next_event() only takes, so this ends.
            while True:
                try:
                    self._events.put_nowait(ev)
                    return
                except queue.Full:
                    try:
                        self._events.get_nowait()
                        self.events_dropped += 1
                    except queue.Empty:
                        pass

    @property
    def events_pending(self) -> int:
        """Events buffered and not yet read (at most max_events)."""
        return self._events.qsize()

    def wait_alive(self, timeout_s: float) -> bool:
        return wait_alive(self._session, self.vehicle_name, timeout_s)

    def next_event(self, timeout_s: float) -> dict | None:
        try:
            return self._events.get(timeout=max(0.0, timeout_s))
        except queue.Empty:
            return None

    def put(self, payload: bytes, *, corr_id: str | None = None, clear: bool = False) -> str:
        """Send a document (or a clear) without waiting; return its correlation id."""
        corr = corr_id or uuid.uuid4().hex[:12]
        self._session.put(self.keys["clear" if clear else "disturbance"], payload,
                          attachment=corr.encode(),
                          congestion_control=zenoh.CongestionControl.BLOCK)
        return corr

    def wait_for(self, corr: str, timeout_s: float, *, applied: bool = False) -> dict | None:
        """The vehicle's answer to `corr`: its rejected event, else accepted (or applied).

        With applied=True and no "applied" in time, the "accepted" event if one came, else None.
        """
        deadline = time.monotonic() + timeout_s
        want = ("applied", "superseded") if applied else ("accepted", "applied", "superseded")
        accepted = None
        while True:
            ev = self.next_event(deadline - time.monotonic())
            if ev is None:
                return accepted
            if ev.get("id") != corr and corr not in (ev.get("ids") or ()):
                continue
            if ev.get("event") == "rejected" or ev.get("event") in want:
                return ev
            if ev.get("event") == "accepted":
                accepted = ev

    def send(self, payload: bytes, *, timeout_s: float = 5.0, clear: bool = False,
             applied: bool = False, corr_id: str | None = None) -> dict | None:
        """put() then wait_for(); None when nothing answered within timeout_s."""
        corr = self.put(payload, corr_id=corr_id, clear=clear)
        return self.wait_for(corr, timeout_s, applied=applied)

    def show(self, timeout_s: float = 5.0) -> dict | None:
        """The vehicle's own reply: active set, simulated time, pending count, counters.

        Only a reply from the session the vehicle's id token names counts (zenoh_identity);
        replies from other sessions are ignored, their ids left in `foreign_repliers`. None
        when the vehicle did not answer; IdentityError when its identity is unclear.
        """
        vid = vehicle_id(self._session, self.vehicle_name, timeout_s)
        got = identified_replies(self._session, self.keys["disturbance"], vid, timeout_s)
        self.foreign_repliers = got.foreign_ids
        return json.loads(got.payloads[0]) if got.payloads else None

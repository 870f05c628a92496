"""The vehicle's Zenoh disturbance channel (INTERFACES.md, "Zenoh disturbance channel").

Any Zenoh client can replace the vehicle's active disturbance set, clear it, read it, and watch
what happens to its documents. Key expressions for vehicle name ``<v>``:

    quadsto/<v>/disturbance        subscriber: a JSON document replaces the active set
    quadsto/<v>/disturbance        queryable: replies with the active set and the simulated time
    quadsto/<v>/disturbance/clear  subscriber: any payload clears the active set
    quadsto/<v>/events             vehicle puts JSON events (below)
    quadsto/<v>/alive              liveliness token while the channel is open
    quadsto/<v>/alive/<zid>        the same, naming this session's ZenohId: tools accept query
                                   replies only from it (vehicle/zenoh_identity.py)

Threads: Zenoh callbacks validate documents on Zenoh's threads and append accepted ones to a
bounded pending list (excess documents are dropped, counted and rejected with a reason). The
vehicle thread calls ``poll(sim_time_s)`` once per control step; only there does the active set
change, by swapping one reference to an immutable DisturbanceSet, so a step never sees half a
document. Nothing wakes the loop for a document, and nothing needs to: it acts from the next
step, and the loop already wakes for that step (real time: its select ends at the step's
deadline; lockstep: the setpoint datagram), where poll() finds it (an empty poll is one
lock-free test). A flood costs one validation per put on Zenoh's threads and at most `max_pending`
documents of memory.

(About 500 lines: the session, the four key expressions and the thread hand-over are one
bounded-queue design; split, the locking would span modules.)

Events (UTF-8 JSON on quadsto/<v>/events)::

    {"event": "accepted" | "rejected" | "applied" | "superseded",
     "action": "set" | "clear", "id": <correlation id or null>, "vehicle": "<v>",
     "sim_time_s": <float>, "seq": <int>, "mono_s": <vehicle's monotonic clock, s>,
     "reason": <str, rejected only>, "recv_mono_s": <float, accepted and rejected only>,
     "entries": <int>, "start_s": [<resolved start per entry>] (applied only)}

The correlation id is the put's attachment (UTF-8 text, as `quadsto-gcs disturb` sends) or else
the document's "id". "accepted" and "rejected" carry the simulated time of the last poll;
"applied" the time of the step at which the set starts acting; "superseded" marks a document
that was applied and replaced in the same step by a later one. "recv_mono_s" is the time the
vehicle's Zenoh callback for the put began and "mono_s" the time the event was queued, both
``time.monotonic()`` (CLOCK_MONOTONIC: one clock for every process on a Linux host, so a tool on
the same host can subtract its own put time: benchmarks/bench_zenoh.py). Rate-limited rejections that
queue up together are sent as one "rejected" event with "ids" (every correlation id it answers)
and "count"; "id" is then the first of them.

poll() returns (severity, text) pairs for STATUSTEXT, severity a MAV_SEVERITY suffix
("INFO", "NOTICE", "WARNING", "ERROR"); texts may exceed 50 characters (chunk or truncate).

Why one module, still: session set-up, the queryable, the event publisher and the document queue
share one lock and one session's lifetime; issue 21's re-layout moves the session set-up beside
vehicle/zenoh_identity.py, and splitting before that would move the same code twice.
"""

from __future__ import annotations

import json
import os
import re
import sys
import threading
import time
from collections import deque
from pathlib import Path

import numpy as np
import zenoh

from quadsto_sitl.jsonout import dumps
from quadsto_sitl.disturbances import (EMPTY, DisturbanceBounds, DisturbanceError,
                                       DisturbanceSet, parse_document)

__all__ = ["DisturbanceChannel", "ChannelError", "default_endpoint", "default_vehicle_name",
           "keys", "id_token_key"]

BASE_PORT = 7447
MAX_ID_CHARS = 128


class ChannelError(RuntimeError):
    """The Zenoh session cannot be configured or opened; the message says why."""


_RUST_SOURCE = re.compile(r"\s*\bat\s+\S+\.rs:\d+\.?")


def zenoh_error_text(exc: BaseException) -> str:
    """Zenoh's message without the Rust source location it appends (".../orchestrator.rs:447")."""
    return _RUST_SOURCE.sub("", str(exc)).strip().rstrip(".!") or type(exc).__name__


def route_zenoh_log_to_stderr() -> None:
    """With RUST_LOG set, start Zenoh's own log (refused logins, ACL denials) on stderr.

    Zenoh's logger writes to file descriptor 1, where a process's JSON lines go; so Python's
    stdout moves to a duplicate of fd 1 and fd 1 then points at stderr. Call it first thing in
    a command's main (before anything keeps a reference to sys.stdout). No-op without RUST_LOG.
    """
    if not os.environ.get("RUST_LOG"):
        return
    sys.stdout.flush()
    out_fd = os.dup(1)
    os.dup2(2, 1)
    sys.stdout = open(out_fd, "w", buffering=1)
    try:
        zenoh.try_init_log_from_env()
    except Exception:
        pass  # already initialised in this process


def endpoints_of(cfg: zenoh.Config, what: str = "connect") -> list[str]:
    """The config's connect (or listen) endpoints, for messages ([] if it has none)."""
    try:
        v = json.loads(cfg.get_json(f"{what}/endpoints"))
    except Exception:
        return []
    if isinstance(v, dict):  # per-mode form {"peer": [...], "client": [...]}: this mode's
        try:
            mode = json.loads(cfg.get_json("mode")) or "peer"
        except Exception:
            mode = "peer"
        v = v.get(mode) or []
    return [str(e) for e in v] if isinstance(v, list) else []


def default_endpoint(instance: int = 0) -> str:
    """The vehicle's default listen endpoint, tcp/127.0.0.1:(7447 + instance)."""
    return f"tcp/127.0.0.1:{BASE_PORT + int(instance)}"


def default_vehicle_name(sysid: int) -> str:
    return f"quad{int(sysid)}"


def keys(vehicle_name: str) -> dict[str, str]:
    """The key expressions of vehicle `vehicle_name`."""
    base = f"quadsto/{vehicle_name}"
    return {"disturbance": f"{base}/disturbance", "clear": f"{base}/disturbance/clear",
            "events": f"{base}/events", "alive": f"{base}/alive"}


def id_token_key(vehicle_name: str, zid: str) -> str:
    """The token that says which Zenoh session is vehicle `vehicle_name` (zenoh_identity)."""
    return f"{keys(vehicle_name)['alive']}/{zid}"


def make_config(*, mode: str = "peer", listen: list[str] | None = None,
                connect: list[str] | None = None,
                config_path: str | Path | None = None) -> zenoh.Config:
    """A Zenoh config: the file at `config_path` if given, else `mode` with scouting off.

    Explicit `listen` / `connect` endpoints are set on top of either.
    """
    if config_path is not None:
        try:
            cfg = zenoh.Config.from_file(str(config_path))
        except Exception as exc:  # zenoh raises ZError with the parser's message
            raise ChannelError(f"zenoh config {config_path}: {zenoh_error_text(exc)}") from None
    else:
        cfg = zenoh.Config()
        cfg.insert_json5("mode", dumps(mode))
        cfg.insert_json5("scouting/multicast/enabled", "false")
    try:
        if listen is not None:
            cfg.insert_json5("listen/endpoints", dumps(list(listen)))
        if connect is not None:
            cfg.insert_json5("connect/endpoints", dumps(list(connect)))
    except Exception as exc:
        raise ChannelError(f"zenoh endpoints {listen or connect}: {zenoh_error_text(exc)}") \
            from None
    return cfg


def _text_id(raw) -> str | None:
    if raw is None:
        return None
    try:
        s = raw.to_bytes().decode("utf-8")
    except (UnicodeDecodeError, AttributeError):
        return None
    return s[:MAX_ID_CHARS] if s.isprintable() and s else None


class DisturbanceChannel:
    """The vehicle end of the channel.

    Parameters
    ----------
    vehicle_name : str
        ``<v>`` in the key expressions (default convention quad<sysid>).
    endpoint : str, optional
        Listen endpoint; default tcp/127.0.0.1:7447 unless `config_path` is given.
    config_path : path, optional
        A standard Zenoh JSON5 config that replaces the default (mode, endpoints, TLS, ACL...).
    connect : list of str, optional
        Endpoints to connect to (e.g. a router), on top of the rest.
    bounds : DisturbanceBounds
        Limits every document must respect.
    max_pending : int
        Accepted documents waiting for the next poll; more are dropped and rejected.
    max_notices : int
        STATUSTEXT notices kept between two polls; the rest are summed up in one line.
    max_outbox : int
        Events waiting for the publisher thread; more are dropped (counted in stats).
    max_docs_per_s, burst_docs : float, int
        Token bucket applied before parsing: puts beyond it are rejected unparsed.
    gil_switch_interval_s : float or None
        Lowers the process's GIL switch interval to this at start() (None: leave it), so
        Zenoh's threads cannot hold the step loop for 5 ms at a time.
    """

    def __init__(self, vehicle_name: str, *, endpoint: str | None = None,
                 config_path: str | Path | None = None, connect: list[str] | None = None,
                 bounds: DisturbanceBounds = DisturbanceBounds(), max_pending: int = 16,
                 max_notices: int = 8, max_outbox: int = 4096, max_docs_per_s: float = 200.0,
                 burst_docs: int = 50, gil_switch_interval_s: float | None = 0.0005) -> None:
        if not vehicle_name or any(c in vehicle_name for c in "/*$?#") or not \
                vehicle_name.isprintable():
            raise ChannelError(f"vehicle name {vehicle_name!r} is not a valid key chunk")
        self.vehicle_name = vehicle_name
        self.keys = keys(vehicle_name)
        listen = [endpoint] if endpoint is not None else (
            None if config_path is not None else [default_endpoint(0)])
        self._config = make_config(listen=listen, connect=connect, config_path=config_path)
        self.bounds = bounds
        self.max_pending = int(max_pending)
        self._lock = threading.Lock()
        self._pending: deque = deque()
        self._outbox: deque = deque()  # events in the order they happened, for the publisher
        self._outbox_cv = threading.Condition(self._lock)
        self.max_outbox = int(max_outbox)
        self.max_docs_per_s = float(max_docs_per_s)
        self.burst_docs = int(burst_docs)
        self._tokens = float(burst_docs)
        self._tokens_t = time.monotonic()
        self.gil_switch_interval_s = gil_switch_interval_s
        self._rate_reason = (f"rate limit: more than {self.max_docs_per_s:g} documents per second "
                             f"(burst {self.burst_docs}); send fewer, slower")
        self._publisher: threading.Thread | None = None
        self._closing = False
        self._notices: deque = deque()
        self._max_notices = int(max_notices)
        self._notices_dropped = 0
        self._active: DisturbanceSet = EMPTY
        self._snapshot: tuple[DisturbanceSet, float] = (EMPTY, 0.0)
        self._sim_time_s = 0.0
        self._seq = 0
        self.stats = {"received": 0, "accepted": 0, "rejected": 0, "dropped": 0, "applied": 0,
                      "cleared": 0, "queries": 0, "events_dropped": 0, "rate_limited": 0}
        self._session = None
        self._entities: list = []

    # ---------------------------------------------------------------- lifecycle

    def start(self) -> None:
        """Open the session and declare subscribers, queryable, publishers and the token."""
        if self._session is not None:
            return
        try:
            self._session = zenoh.open(self._config)
        except Exception as exc:
            where = ", ".join(endpoints_of(self._config, "listen")) or "its endpoints"
            raise ChannelError(f"cannot open the Zenoh session listening on {where}: "
                               f"{zenoh_error_text(exc)}") from None
        s = self._session
        if self.gil_switch_interval_s is not None and \
                sys.getswitchinterval() > self.gil_switch_interval_s:
            # Zenoh callbacks share the GIL with the step loop: hand it back sooner, so a flood
            # of puts delays a step by a fraction of a millisecond, not by 5 ms per switch.
            sys.setswitchinterval(self.gil_switch_interval_s)
        self._pub = s.declare_publisher(
            self.keys["events"], congestion_control=zenoh.CongestionControl.BLOCK)
        self._closing = False
        self._publisher = threading.Thread(target=self._publish_loop, daemon=True,
                                           name=f"zenoh-events-{self.vehicle_name}")
        self._publisher.start()
        self._entities = [
            self._pub,
            s.declare_subscriber(self.keys["disturbance"], self._on_put),
            s.declare_subscriber(self.keys["clear"], self._on_clear),
            s.declare_queryable(self.keys["disturbance"], self._on_query),
        ]
        # Last: a tool that sees a token knows the subscribers are declared. The id token comes
        # first, so a tool that sees quadsto/<v>/alive also finds who the vehicle is.
        self._entities.append(s.liveliness().declare_token(
            id_token_key(self.vehicle_name, self.zenoh_id)))
        self._entities.append(s.liveliness().declare_token(self.keys["alive"]))

    @property
    def zenoh_id(self) -> str | None:
        """This session's ZenohId (hex), the identity tools accept replies from; None closed."""
        s = self._session
        return None if s is None else str(s.info.zid())

    def close(self) -> None:
        """Undeclare everything and close the session; safe to call twice."""
        session, self._session = self._session, None
        if session is None:
            return
        with self._lock:
            self._closing = True
            self._outbox_cv.notify_all()
        if self._publisher is not None:
            self._publisher.join(timeout=5.0)
            self._publisher = None
        for ent in reversed(self._entities):
            try:
                ent.undeclare()
            except Exception:
                pass
        self._entities = []
        try:
            session.close()
        except Exception:
            pass

    def __enter__(self) -> DisturbanceChannel:
        self.start()
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # ---------------------------------------------------------------- vehicle thread

    @property
    def table(self) -> np.ndarray:
        """The active set's table, for disturbance_table.evaluate."""
        return self._active.table

    @property
    def active(self) -> DisturbanceSet:
        return self._active

    def poll(self, sim_time_s: float) -> list[tuple[str, str]]:
        """Apply pending documents at this step; return (severity, text) for STATUSTEXT."""
        t = float(sim_time_s)
        self._sim_time_s = t
        if not self._pending and not self._notices and not self._notices_dropped:
            if self._snapshot[1] != t:
                self._snapshot = (self._active, t)
            return []
        with self._lock:
            pending = list(self._pending)
            self._pending.clear()
            notices = list(self._notices)
            self._notices.clear()
            dropped_notices, self._notices_dropped = self._notices_dropped, 0
        out = notices
        if dropped_notices:
            out.append(("WARNING", f"Disturbance: {dropped_notices} more documents rejected"))
        applied = []
        for i, (action, dset, corr) in enumerate(pending):
            new = dset.resolved(t)
            last = i == len(pending) - 1
            applied.append(("applied" if last else "superseded", action, corr,
                            {"entries": len(new), "start_s": [e.start_s for e in new.entries]}))
            if last:
                if action == "clear" or len(new) == 0:
                    out.append(("INFO", f"Disturbance cleared at t={t:.3f}s"
                                + (f" ({corr})" if corr else "")))
                else:
                    first = min(e.start_s for e in new.entries)
                    out.append(("INFO", f"Disturbance applied: {len(new)} entries at t={t:.3f}s"
                                + (f", from t={first:.3f}s" if first > t else "")
                                + (f" ({corr})" if corr else "")))
        if pending:
            self._active = new  # the one reference swap the step loop sees
        self._snapshot = (self._active, t)
        if applied:
            with self._lock:
                for event, action, corr, extra in applied:
                    self.stats["applied" if action == "set" else "cleared"] += 1
                    self._event(event, action, corr, **extra)
        return out

    # ---------------------------------------------------------------- Zenoh threads

    def _event(self, event: str, action: str, corr: str | None, **extra) -> None:
        """Queue an event for the publisher thread; caller holds self._lock."""
        self._seq += 1
        msg = {"event": event, "action": action, "id": corr, "vehicle": self.vehicle_name,
               "sim_time_s": self._sim_time_s, "seq": self._seq, "mono_s": time.monotonic(),
               **extra}
        if len(self._outbox) >= self.max_outbox:
            self.stats["events_dropped"] += 1
            return
        self._outbox.append(msg)
        self._outbox_cv.notify()

    def _publish_loop(self) -> None:
        """Publish queued events in order, off the vehicle thread and off Zenoh's threads.

        Consecutive rate-limit rejections are merged into one event listing their ids, so a
        flood costs one publication per batch instead of one per put.
        """
        while True:
            with self._lock:
                while not self._outbox and not self._closing:
                    self._outbox_cv.wait(timeout=1.0)
                if not self._outbox and self._closing:
                    return
                batch = list(self._outbox)
                self._outbox.clear()
            for msg in merge_events(batch):
                try:
                    self._pub.put(dumps(msg).encode())
                except Exception:
                    pass  # session closing; the vehicle must not stop for an event

    def _notice(self, severity: str, text: str) -> None:
        # caller holds self._lock
        if len(self._notices) < self._max_notices:
            self._notices.append((severity, text))
        else:
            self._notices_dropped += 1

    def _enqueue(self, action: str, dset: DisturbanceSet, corr: str | None,
                 recv_mono_s: float) -> None:
        # One critical section: "accepted" is queued before poll() can apply (and announce) it,
        # so events keep their order and an accepted document is in the queue for the next step.
        with self._lock:
            if len(self._pending) >= self.max_pending:
                self.stats["dropped"] += 1
                self.stats["rejected"] += 1
                self._notice("WARNING", "Disturbance rejected: vehicle busy (too many pending)")
                self._event("rejected", action, corr,
                            reason=f"dropped: {self.max_pending} documents already wait for the "
                                   f"next step; send fewer, slower", recv_mono_s=recv_mono_s)
                return
            self._pending.append((action, dset, corr))
            self.stats["accepted"] += 1
            self._event("accepted", action, corr, entries=len(dset), recv_mono_s=recv_mono_s)

    def _admit(self, action: str, corr: str | None, now: float) -> bool:
        """Count the put and apply the rate limit (token bucket) before any parsing.

        `now` is the callback's start (monotonic s)."""
        with self._lock:
            self.stats["received"] += 1
            self._tokens = min(self.burst_docs,
                               self._tokens + (now - self._tokens_t) * self.max_docs_per_s)
            self._tokens_t = now
            if self._tokens >= 1.0:
                self._tokens -= 1.0
                return True
            self.stats["rejected"] += 1
            self.stats["rate_limited"] += 1
            self._notice("WARNING", "Disturbance rejected: too many documents per second")
            self._event("rejected", action, corr, reason=self._rate_reason, _merge=True,
                        recv_mono_s=now)
            return False

    def _on_put(self, sample) -> None:
        t_recv = time.monotonic()
        corr = _text_id(sample.attachment)
        if not self._admit("set" if sample.kind == zenoh.SampleKind.PUT else "clear", corr,
                           t_recv):
            return
        if sample.kind != zenoh.SampleKind.PUT:  # a delete on the key: treat as clear
            self._enqueue("clear", EMPTY, corr, t_recv)
            return
        try:
            dset = parse_document(sample.payload.to_bytes(), self.bounds)
        except DisturbanceError as exc:
            reason = str(exc)
            with self._lock:
                self.stats["rejected"] += 1
                self._notice("WARNING", f"Disturbance rejected: {reason}")
                self._event("rejected", "set", corr, reason=reason, recv_mono_s=t_recv)
            return
        except Exception as exc:  # never let a payload kill the callback thread
            with self._lock:
                self.stats["rejected"] += 1
                self._event("rejected", "set", corr,
                            reason=f"internal error validating the document: {exc!r}",
                            recv_mono_s=t_recv)
            return
        self._enqueue("set", dset, corr if corr is not None else dset.doc_id, t_recv)

    def _on_clear(self, sample) -> None:
        t_recv = time.monotonic()
        corr = _text_id(sample.attachment)
        if not self._admit("clear", corr, t_recv):
            return
        self._enqueue("clear", EMPTY, corr, t_recv)

    def _on_query(self, query) -> None:
        with self._lock:
            self.stats["queries"] += 1
            pending = len(self._pending)
        active, t = self._snapshot
        reply = {"vehicle": self.vehicle_name, "sim_time_s": t, "pending": pending,
                 "active": active.to_document(), "stats": dict(self.stats)}
        try:
            query.reply(self.keys["disturbance"], dumps(reply).encode())
        except Exception:
            pass


def merge_events(batch: list[dict], max_ids: int = 1000) -> list[dict]:
    """Merge consecutive events marked "_merge" (same action) into one with "ids" and "count"."""
    out: list[dict] = []
    for msg in batch:
        if msg.pop("_merge", False):
            prev = out[-1] if out else None
            if prev is not None and "ids" in prev and prev["action"] == msg["action"] \
                    and len(prev["ids"]) < max_ids:
                prev["ids"].append(msg["id"])
                prev["count"] += 1
                continue
            msg["ids"], msg["count"] = [msg["id"]], 1
        out.append(msg)
    return out


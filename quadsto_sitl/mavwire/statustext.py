"""STATUSTEXT reassembly: MAVLink 2 splits a text over 50 bytes into chunks with one `id`.

Chunks of one id are joined by `chunk_seq` up to the first one shorter than 50 bytes. A chunk
of a text already completed is a copy (the vehicle sends every text on both links, and one tlog
records both) and is dropped; a text whose chunks never complete is still `pending`.
"""

from __future__ import annotations

__all__ = ["StatusTextAssembler", "CHUNK_BYTES", "text_of"]

CHUNK_BYTES = 50  # STATUSTEXT.text: a shorter chunk ends its text


def text_of(msg) -> str:
    """The message's text as str (pymavlink gives str, or bytes for undecodable text)."""
    t = msg.text
    return t if isinstance(t, str) else t.decode("utf-8", "replace")


class StatusTextAssembler:
    """Feed STATUSTEXT messages in arrival order; `feed` returns each text once it is whole."""

    def __init__(self) -> None:
        self._chunks: dict[int, tuple[dict[int, str], set[int]]] = {}

    def feed(self, msg) -> str | None:
        """The complete text this message ends (itself if unchunked), or None."""
        text = text_of(msg)
        if not msg.id:
            return text
        parts, done = self._chunks.setdefault(msg.id, ({}, set()))
        if msg.chunk_seq in done:
            return None  # the other link's copy of a text already complete
        if done:
            done.clear()  # the id came round again: a new text
        parts[msg.chunk_seq] = text
        if len(text.encode()) >= CHUNK_BYTES:
            return None
        whole = "".join(parts[k] for k in sorted(parts))
        done.update(parts)
        parts.clear()
        return whole

    def pending(self) -> list[str]:
        """Texts begun but not completed, joined as far as they came."""
        return ["".join(p[k] for k in sorted(p)) for p, _ in self._chunks.values() if p]

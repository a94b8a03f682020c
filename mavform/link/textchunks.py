"""Long STATUSTEXT reassembled from its MAVLink 2 chunks (the receiving side of ``sitl/statustext.py``); pure.

A text longer than the 50-character field comes as chunks that share a non-zero ``id`` with ``chunk_seq`` 0, 1, …;
the last is shorter than 50 characters (a null ends it; pymavlink strips it), an empty one when the text's length
is a multiple of 50. ``id`` 0 is a text of one message. QGroundControl and pymavlink's ``mavutil`` join them; the
supervisor printed each chunk on its own line ("… the ideal airframe fl" / "ies accelerations …") before.
"""

from __future__ import annotations

FIELD_CHARS = 50
MAX_CHUNKS = 20            # a text that long is given as it is (sitl/statustext.py cuts there too)
MAX_PENDING = 32           # texts begun and not ended, over all senders: the oldest is given up beyond


class TextChunks:
    """Chunks in, whole texts out: :meth:`add` returns the text when it is complete, None for a chunk of a text
    that has not ended. A sender that never ends its texts cannot grow the memory (:data:`MAX_PENDING`)."""

    def __init__(self):
        self._pending: dict[tuple[int, int], list[tuple[int, str]]] = {}

    def add(self, sysid: int, text_id: int, chunk_seq: int, text: str) -> str | None:
        if not text_id:
            return text
        key = (sysid, text_id)
        parts = self._pending.setdefault(key, [])
        parts.append((chunk_seq, text))
        if len(text) < FIELD_CHARS or len(parts) >= MAX_CHUNKS:
            del self._pending[key]
            return "".join(t for _, t in sorted(parts))
        if len(self._pending) > MAX_PENDING:
            self._pending.pop(next(iter(self._pending)))
        return None

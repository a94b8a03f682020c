"""STATUSTEXT longer than its 50-character field, sent in MAVLink 2 chunks; pure.

MAVLink 2 STATUSTEXT has two extension fields for this (common.xml): ``id`` — "unique (opaque) identifier for
this statustext message; may be used to reassemble a logical long-statustext message from a sequence of chunks.
A value of zero indicates this is the only chunk in the sequence" — and ``chunk_seq`` — "this chunk's sequence
number; indexing is from zero. Any null character in the text field is taken to mean this was the last chunk".
So a text of up to 50 characters is one message with id 0 (as before); a longer one is cut into 50-character
chunks that share a non-zero id, and, when its length is a multiple of 50 (no chunk carries a null), an empty
final chunk ends it. pymavlink's ``mavutil`` (and so MAVProxy) reassembles them.
"""

from __future__ import annotations

from mavform.link.codec import mavlink

FIELD_CHARS = 50
MAX_CHUNKS = 20           # 1000 characters: beyond that the text is cut (a vehicle's texts are one line)


class ChunkIds:
    """The ``id`` of a vehicle's chunked texts: 1 .. 65535, then 1 again (0 means "not chunked")."""

    def __init__(self):
        self._last = 0

    def next(self) -> int:
        self._last = self._last % 0xFFFF + 1
        return self._last


def statustext_chunks(severity: int, text: str, ids: ChunkIds) -> list:
    """The STATUSTEXT messages that carry ``text`` (ASCII; others replaced by ``?``): one with id 0 for up to
    50 characters, else 50-character chunks with one id of ``ids`` and chunk_seq 0, 1, …"""
    data = text.encode("ascii", "replace")[:FIELD_CHARS * MAX_CHUNKS]
    if len(data) <= FIELD_CHARS:
        return [mavlink.MAVLink_statustext_message(int(severity), data)]
    text_id = ids.next()
    chunks = [data[i:i + FIELD_CHARS] for i in range(0, len(data), FIELD_CHARS)]
    if len(chunks[-1]) == FIELD_CHARS and len(chunks) < MAX_CHUNKS:
        chunks.append(b"")                  # the terminating null
    return [mavlink.MAVLink_statustext_message(int(severity), c, text_id, seq) for seq, c in enumerate(chunks)]

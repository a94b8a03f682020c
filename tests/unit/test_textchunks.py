"""Long STATUSTEXT reassembled from the chunks the SITL sends (mavform/link/textchunks.py, sitl/statustext.py)."""

from __future__ import annotations

import pytest

from mavform.link.textchunks import MAX_PENDING, TextChunks
from sitl.statustext import ChunkIds, statustext_chunks


@pytest.mark.parametrize("length", [0, 1, 49, 50, 51, 99, 100, 101, 250, 999])
def test_what_the_sitl_chunks_comes_out_whole_once(length):
    text = "".join(chr(ord("a") + i % 26) for i in range(length))
    joiner, ids = TextChunks(), ChunkIds()
    out = [joiner.add(3, m.id, m.chunk_seq, m.text.decode() if isinstance(m.text, bytes) else m.text)
           for m in statustext_chunks(6, text, ids)]
    assert [t for t in out if t is not None] == [text] and out[-1] == text


def test_chunks_of_two_senders_and_two_texts_do_not_mix():
    j = TextChunks()
    assert j.add(2, 7, 0, "a" * 50) is None
    assert j.add(3, 7, 0, "b" * 50) is None                  # the same id from another vehicle
    assert j.add(2, 8, 0, "c" * 50) is None
    assert j.add(3, 7, 1, "B") == "b" * 50 + "B"
    assert j.add(2, 8, 1, "") == "c" * 50
    assert j.add(2, 7, 1, "A") == "a" * 50 + "A"
    assert j.add(2, 0, 0, "short") == "short"


def test_a_sender_that_never_ends_its_texts_cannot_grow_the_memory():
    j = TextChunks()
    for i in range(1, 1000):
        assert j.add(9, i, 0, "x" * 50) is None
    assert len(j._pending) <= MAX_PENDING + 1

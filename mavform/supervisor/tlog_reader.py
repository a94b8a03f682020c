"""Reading tlog records: bytes in, ``(timestamp_us, message)`` out, resynchronising after damage.

A tlog record is an 8-byte big-endian timestamp (µs, wall clock) followed by one raw MAVLink 1 or 2 packet
(:mod:`mavform.supervisor.tlog`). Nothing in the file marks where a record starts: a reader that loses its
place (random bytes written over or into the file, garbage in front of it, a torn last record) must find the
next record start by what it holds.

Theory of operation. At a position ``i`` the reader parses a record: the magic byte at ``i + 8``, the length
from its header, the whole packet inside the file, and pymavlink's decode (its X.25 CRC with the message's
crc_extra). A MAVLink 2 msgid of 2^16 or more is no record (no dialect has one; pymavlink's ``all`` ends at
60053). A record that parses is *accepted* when

* its timestamp is within [:data:`BACK_US` before, :data:`AHEAD_US` after] the previous accepted one (the
  fast path: every record of a clean log with a steady clock), or
* the record after it parses and is within that window of it (a clock step, a long silence, the first record
  of the file), or the two are in order less than :data:`SPARSE_US` after the previous one (a sparse log), or
* it is the first or the last record and its CRC was checked (a message the dialect knows).

A record that is not accepted is damage: the reader scans forward (only where a magic byte is) for the next
position whose record is accepted by the same rule, and counts the bytes passed over as one damaged region
(:class:`TlogDamage`). While scanning, a packet the dialect does not know (no crc_extra: pymavlink returns
``UNKNOWN_<id>`` unchecked) needs the record after it as well. Random bytes almost never pass: a known packet
needs its 16-bit CRC, an unknown one eight bytes that read as a timestamp near the previous one and a second
such record right after it.

A byte corrupted inside a record fails its CRC, or the timestamp check when one of the stamp's five high bytes
changed (a step of 16.7 s or more): that record is dropped and the next one found. Two corruptions cannot be
seen, and pymavlink reads them the same way: a step under that in the stamp (the record is kept with it), and a
msgid turned into one the dialect does not know (it comes back as ``UNKNOWN_<id>``). The price of the timestamp
check: a record stamped far from both its neighbours, which is what a corrupted stamp looks like, is dropped as
damage. Rejected: skipping a record that fails its CRC by its declared length, as the first reader did (a
corrupted length byte then lands anywhere), and stopping at the first byte that is no magic, which lost the rest
of the file without a word.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass
from pathlib import Path

from mavform.link.codec import mavlink

_TS = struct.Struct(">Q")
_V1 = mavlink.PROTOCOL_MARKER_V1
_V2 = mavlink.PROTOCOL_MARKER_V2
_MAGIC_V1, _MAGIC_V2 = bytes((_V1,)), bytes((_V2,))
_SIGNED = mavlink.MAVLINK_IFLAG_SIGNED

#: a timestamp may step back this much from the previous record's (a clock slewed back, records merged) ...
BACK_US = 1_000_000
#: ... and on this much (a quiet link) and still be taken as the next record without looking further
AHEAD_US = 5_000_000
#: records further apart than AHEAD_US are taken in order (previous ≤ this ≤ next) up to this far apart
SPARSE_US = 3_600_000_000
#: the longest record: stamp, MAVLink 2 header, 255 payload bytes, CRC, signature
MAX_RECORD_BYTES = 8 + 10 + 255 + 2 + 13
_NO_PREV = -(1 << 70)                # the previous timestamp before the first record: nothing is near it


@dataclass
class TlogDamage:
    """What a read skipped: bytes and regions passed over to resynchronise; ``torn_tail_bytes`` of them the end
    of the file where no record started again, shorter than a record (a torn last record). Filled in as the
    records are read."""

    skipped_bytes: int = 0
    regions: int = 0
    torn_tail_bytes: int = 0

    def add(self, n_bytes: int, *, at_end: bool) -> None:
        self.skipped_bytes += n_bytes
        self.regions += 1
        if at_end and n_bytes < MAX_RECORD_BYTES:
            self.torn_tail_bytes = n_bytes

    def describe(self) -> str:
        """One line: ``1000 bytes skipped in 1 damaged region(s) (records after them kept)``."""
        if self.regions == 1 and self.torn_tail_bytes:
            return f"the last record is torn: {self.torn_tail_bytes} bytes dropped"
        text = f"{self.skipped_bytes} bytes skipped in {self.regions} damaged region(s) (records after them kept"
        if self.torn_tail_bytes:
            text += f"; the last {self.torn_tail_bytes} bytes a torn record"
        return text + ")"

    def as_dict(self) -> dict:
        return {"skipped_bytes": self.skipped_bytes, "regions": self.regions,
                "torn_tail_bytes": self.torn_tail_bytes}


def iter_tlog(path, damage: TlogDamage | None = None):
    """Yield (timestamp_us, message) for every record of a tlog file, resynchronising after damage (module
    docstring); what was skipped is added to ``damage`` as the records are read."""
    return iter_records(Path(path).read_bytes(), damage)


def iter_records(data: bytes, damage: TlogDamage | None = None):
    """:func:`iter_tlog` over the bytes of a tlog."""
    if damage is None:
        damage = TlogDamage()
    decode = _decoder()
    unpack = _TS.unpack_from
    back, ahead = -BACK_US, AHEAD_US
    i, n = 0, len(data)
    prev = _NO_PREV
    while i + 8 < n:
        # the fast path, inline (one record = one decode; a packet cut by the end fails its length check):
        # what _record and _accepted do, in that order
        j = i + 8
        magic = data[j]
        if magic == _V2 and j + 10 <= n and not data[j + 9]:     # msgid < 2^16: _record
            end = j + 12 + data[j + 1] + (13 if data[j + 2] & _SIGNED else 0)
        elif magic == _V1 and j + 6 <= n:
            end = j + 8 + data[j + 1]
        else:
            end = 0
        if end:
            try:
                msg = decode(bytearray(data[j:end]))
            except Exception:  # noqa: BLE001 - a corrupt packet: damage, resynchronised below
                pass
            else:
                (ts,) = unpack(data, i)
                if back <= ts - prev <= ahead or _accepted(data, ts, end, msg, _known(prev), decode):
                    yield ts, msg
                    prev = ts
                    i = end
                    continue
        k = _resync(data, i + 1, _known(prev), decode)
        damage.add(k - i, at_end=k == n)
        i = k
    if i < n:
        damage.add(n - i, at_end=True)


def _known(prev: int) -> int | None:
    return None if prev == _NO_PREV else prev


def _decoder():
    mav = mavlink.MAVLink(None)
    mav.robust_parsing = True
    return mav.decode


def _record(data: bytes, i: int, decode):
    """The record at ``i`` as (timestamp, end, message), or None: no whole packet there, one whose MAVLink 2
    msgid no dialect has (the 24-bit field's high byte set), or one that does not decode (CRC, length)."""
    n = len(data)
    j = i + 8
    if j + 1 >= n:
        return None
    magic = data[j]
    if magic == _V2 and j + 10 <= n and not data[j + 9]:     # no dialect has a msgid ≥ 2^16 (all's: 60053)
        end = j + 12 + data[j + 1] + (13 if data[j + 2] & _SIGNED else 0)
    elif magic == _V1 and j + 6 <= n:
        end = j + 8 + data[j + 1]
    else:
        return None
    if end > n:
        return None
    try:
        msg = decode(bytearray(data[j:end]))
    except Exception:  # noqa: BLE001 - not a record
        return None
    return _TS.unpack_from(data, i)[0], end, msg


def _accepted(data: bytes, ts: int, end: int, msg, prev: int | None, decode, *, scanning: bool = False) -> bool:
    """Whether a record that parsed, stamped ``ts``, is one (the rule of the module docstring); ``prev``: the
    previous accepted record's timestamp (None: none yet). ``scanning``: looking for the next record after
    damage, where a message the dialect does not know (no CRC checked) needs the record after it too."""
    checked = not isinstance(msg, mavlink.MAVLink_unknown)
    if prev is not None and prev - BACK_US <= ts <= prev + AHEAD_US and (checked or not scanning):
        return True
    after = _record(data, end, decode)
    if after is None:
        return checked and (prev is None or end == len(data))
    ts_after = after[0]
    if ts - BACK_US <= ts_after <= ts + AHEAD_US:
        return True                  # the next record goes on from this one: a clock step, the file's first
    if prev is None:
        return checked
    return prev - BACK_US <= ts <= ts_after + BACK_US and ts_after <= prev + SPARSE_US    # a sparse log


def _resync(data: bytes, start: int, prev: int | None, decode) -> int:
    """The first position from ``start`` where an accepted record starts (len(data): none)."""
    n = len(data)
    q1 = data.find(_MAGIC_V1, start + 8)
    q2 = data.find(_MAGIC_V2, start + 8)
    while q1 >= 0 or q2 >= 0:
        v1 = q2 < 0 or 0 <= q1 < q2
        q = q1 if v1 else q2
        rec = _record(data, q - 8, decode)
        if rec is not None and _accepted(data, rec[0], rec[1], rec[2], prev, decode, scanning=True):
            return q - 8
        if v1:
            q1 = data.find(_MAGIC_V1, q + 1)
        else:
            q2 = data.find(_MAGIC_V2, q + 1)
    return n

"""MAVLink 2 message signing, as PX4 and ArduPilot do it; pure (no sockets, no clock, no files).

The signature (MAVLink 2 "Message Signing", https://mavlink.io/en/guide/message_signing.html) is 13 bytes after
the CRC of a packet whose incompat flags carry ``MAVLINK_IFLAG_SIGNED`` (0x01)::

    link_id (1) | timestamp (6, little endian, 10 µs units since 2015-01-01 00:00 UTC) | signature (6)
    signature = SHA-256(secret_key (32) + header + payload + CRC + link_id + timestamp)[:6]

The flag is part of the header, so it is inside the CRC: a packet is *framed* signed (the packers of
:mod:`mavform.link.wire` given a :class:`SigningState`) and then :func:`sign` appends the 13 bytes;
:func:`resign` turns an unsigned packet (pymavlink's) into a signed one (flag set, CRC recomputed).

Acceptance (:func:`verify`), per the standard and pymavlink's ``check_signature``:

* unsigned (no flag, or not 13 bytes after the CRC) → :attr:`Reason.UNSIGNED`;
* the six bytes do not match → :attr:`Reason.BAD_SIGNATURE`;
* the timestamp is not newer than the last one accepted on this *stream* (link_id, sysid, compid) →
  :attr:`Reason.REPLAY`;
* a stream never seen whose timestamp is more than :data:`STALE_AFTER` (one minute) behind the receiver's current
  timestamp → :attr:`Reason.STALE`.

Unlike pymavlink 2.4.50, a stream's timestamp moves only on a *good* signature: pymavlink stores it before
comparing the hash, so one forged packet with a timestamp in the far future makes every genuine packet of that
stream a "replay" (a denial of service with no key).

Time. Nothing here reads a clock. The edge converts its wall clock (:func:`timestamp_of_unix_s`) and passes it
in (``now_ts``); the sender's timestamp is monotonic, ``max(last + 1, now_ts)``, so every packet of one signer
has its own timestamp whatever the clock does, and the edge persists :attr:`SigningState.timestamp` so that it
survives a restart (:mod:`mavform.keyfile`).

Which unsigned messages a receiver still takes is a :class:`Policy` (:func:`exempt_msgids`): RADIO_STATUS and
RADIO (a radio modem's own packets, which it cannot sign; ArduPilot exempts them) always; on a GCS link with
:attr:`GcsPolicy.WATCH` (the default) also what a GCS sends to *watch*: HEARTBEAT and the read-only requests
(PARAM_REQUEST_LIST, PARAM_REQUEST_READ, MISSION_REQUEST_LIST, REQUEST_DATA_STREAM is not served). Commands
(COMMAND_LONG / COMMAND_INT, SET_MODE), setpoints, PARAM_SET and everything else need a signature.
"""

from __future__ import annotations

import enum
import hashlib
import struct
from dataclasses import dataclass, field

from fastcrc.crc16 import mcrf4xx
from pymavlink.dialects.v20 import common as mavlink

from mavform.errors import MavformError

__all__ = [
    "KEY_LEN", "SIGNATURE_LEN", "IFLAG_SIGNED", "EPOCH_UNIX_S", "TICKS_PER_S", "STALE_AFTER", "Reason",
    "GcsPolicy", "SigningState", "Verifier", "timestamp_of_unix_s", "sign", "resign", "verify", "exempt_msgids",
    "signature_fields", "SigningError", "check_key",
]

KEY_LEN = 32
SIGNATURE_LEN = 13
IFLAG_SIGNED = 0x01
HEADER_V2 = 10
MAGIC_V2 = 0xFD
EPOCH_UNIX_S = 1420070400            # 2015-01-01 00:00:00 UTC
TICKS_PER_S = 100_000                # timestamp unit: 10 µs
STALE_AFTER = 60 * TICKS_PER_S       # a new stream may lag the receiver's clock by at most one minute
TIMESTAMP_MAX = (1 << 48) - 1
_TS = struct.Struct("<BQ")           # link_id, timestamp (the first 7 bytes are used)


class SigningError(MavformError, ValueError):
    """A bad key or signing option (the message says what was expected and what came)."""


class Reason(enum.Enum):
    """Why a packet was refused by :func:`verify` (each has its own counter)."""

    UNSIGNED = "unsigned"
    BAD_SIGNATURE = "bad_signature"
    REPLAY = "replay"
    STALE = "stale"


class GcsPolicy(enum.Enum):
    """What a vehicle takes unsigned on its GCS link when it has a key (the supervisor link is always strict)."""

    STRICT = "strict"      # only RADIO_STATUS / RADIO unsigned
    WATCH = "watch"        # a GCS without the key may watch: HEARTBEAT and read-only requests (default)
    OPEN = "open"          # anything unsigned (as without a key; a lab setting)


#: RADIO, a SiK radio's own report (ardupilotmega.xml, not in common.xml)
MSG_ID_RADIO = 166
#: unsigned everywhere: a radio modem's own packets (ArduPilot's ``accept_unsigned_callback``)
ALWAYS_EXEMPT = frozenset({mavlink.MAVLINK_MSG_ID_RADIO_STATUS, MSG_ID_RADIO})
#: unsigned on a GCS link with GcsPolicy.WATCH: what a GCS sends to watch; nothing here changes the vehicle
WATCH_EXEMPT = ALWAYS_EXEMPT | frozenset({
    mavlink.MAVLINK_MSG_ID_HEARTBEAT, mavlink.MAVLINK_MSG_ID_PARAM_REQUEST_LIST,
    mavlink.MAVLINK_MSG_ID_PARAM_REQUEST_READ, mavlink.MAVLINK_MSG_ID_MISSION_REQUEST_LIST,
})


def exempt_msgids(policy: GcsPolicy, gcs_link: bool) -> frozenset[int] | None:
    """The msgids taken unsigned on a link (None: every msgid, i.e. :attr:`GcsPolicy.OPEN` on a GCS link)."""
    if not gcs_link or policy is GcsPolicy.STRICT:
        return ALWAYS_EXEMPT
    if policy is GcsPolicy.WATCH:
        return WATCH_EXEMPT
    return None


def timestamp_of_unix_s(unix_s: float) -> int:
    """A signing timestamp (10 µs units since 2015-01-01 00:00 UTC) of a Unix time in seconds (the edge's wall
    clock, ``time.time()``)."""
    return max(0, int(round((unix_s - EPOCH_UNIX_S) * TICKS_PER_S)))


def check_key(key) -> bytes:
    key = bytes(key)
    if len(key) != KEY_LEN:
        raise SigningError(f"signing key: expected {KEY_LEN} bytes, got {len(key)}")
    return key


@dataclass
class SigningState:
    """What a signer is: its secret key, its link id and the last timestamp it used (10 µs units since 2015).

    ``timestamp`` only grows: :meth:`next_timestamp` returns ``max(timestamp + 1, now_ts)``. The edge persists
    it (and restores ``max(saved + margin, wall clock)``), so a restart never reuses a timestamp.
    """

    key: bytes
    link_id: int = 0
    timestamp: int = 0

    def __post_init__(self):
        self.key = check_key(self.key)
        if not 0 <= int(self.link_id) <= 255:
            raise SigningError(f"signing link id: expected 0..255, got {self.link_id}")

    def advance(self, now_ts: int) -> None:
        """The edge's wall clock (signing units): the next timestamp is at least this."""
        if now_ts > self.timestamp:
            self.timestamp = int(now_ts)

    def next_timestamp(self, now_ts: int | None = None) -> int:
        ts = self.timestamp + 1
        if now_ts is not None and now_ts > ts:
            ts = int(now_ts)
        self.timestamp = ts
        return ts


def sign(frame: bytes, state: SigningState, now_ts: int | None = None) -> bytes:
    """``frame`` (one MAVLink 2 packet framed with the signed flag, CRC included, no signature) with its 13 signature
    bytes appended; uses and advances ``state``'s timestamp (``max(last + 1, now_ts)``)."""
    tail = _TS.pack(state.link_id, state.next_timestamp(now_ts))[:7]
    h = hashlib.sha256(state.key)
    h.update(frame)
    h.update(tail)
    return frame + tail + h.digest()[:6]


def resign(packet: bytes, crc_extra: int, state: SigningState, now_ts: int | None = None) -> bytes:
    """An *unsigned* MAVLink 2 ``packet`` (e.g. pymavlink's ``msg.pack``) signed: the incompat flag set, the CRC
    recomputed (the flag is inside it), the signature appended. ``crc_extra`` is the message's."""
    body = bytearray(packet[:-2])
    body[2] |= IFLAG_SIGNED
    crc = mcrf4xx(bytes((crc_extra,)), mcrf4xx(bytes(body[1:])))
    body += bytes((crc & 0xFF, crc >> 8))
    return sign(bytes(body), state, now_ts)


def signature_fields(packet: bytes) -> tuple[int, int] | None:
    """(link_id, timestamp) of a signed MAVLink 2 packet, None if it is not signed."""
    if (len(packet) < HEADER_V2 + 2 + SIGNATURE_LEN or packet[0] != MAGIC_V2 or not packet[2] & IFLAG_SIGNED
            or len(packet) != HEADER_V2 + packet[1] + 2 + SIGNATURE_LEN):
        return None
    return packet[-13], int.from_bytes(packet[-12:-6], "little")


def verify(packet: bytes, key: bytes, streams: dict, now_ts: int) -> Reason | None:
    """None if ``packet`` (one whole MAVLink 2 packet, CRC already checked) carries a good, fresh signature; else
    the :class:`Reason`. ``streams`` maps (link_id, sysid, compid) to the last timestamp accepted and is updated
    on acceptance only; ``now_ts`` is the receiver's current timestamp (for the one-minute rule of new streams)."""
    fields = signature_fields(packet)
    if fields is None:
        return Reason.UNSIGNED
    link_id, ts = fields
    h = hashlib.sha256(key)
    h.update(memoryview(packet)[:-6])
    if h.digest()[:6] != packet[-6:]:
        return Reason.BAD_SIGNATURE
    stream = (link_id, packet[5], packet[6])
    last = streams.get(stream)
    if last is not None:
        if ts <= last:
            return Reason.REPLAY
    elif ts + STALE_AFTER < now_ts:
        return Reason.STALE
    streams[stream] = ts
    return None


@dataclass
class Verifier:
    """A receiver's signing: the key, the streams seen, what was refused (per :class:`Reason`), and the receiver's
    own current timestamp (``state``: its signer, advanced by the edge's clock and by every packet accepted, as
    pymavlink does)."""

    state: SigningState
    streams: dict = field(default_factory=dict)
    refused: dict = field(default_factory=lambda: {r: 0 for r in Reason})
    accepted: int = 0
    exempted: int = 0               # unsigned packets taken because their msgid is exempt

    def check(self, packet: bytes, msgid: int, exempt: frozenset[int] | None) -> Reason | None:
        """None if ``packet`` may be used: well signed, or unsigned and ``msgid`` exempt (``exempt`` None: every
        unsigned packet). A bad, replayed or stale signature is refused even for an exempt msgid. Counted."""
        unsigned = packet[0] != MAGIC_V2 or not packet[2] & IFLAG_SIGNED       # MAVLink 1 cannot be signed
        if unsigned and (exempt is None or msgid in exempt):
            self.exempted += 1
            return None
        why = verify(packet, self.state.key, self.streams, self.state.timestamp)
        if why is None:
            self.accepted += 1
            self.state.advance(self.streams[(packet[-13], packet[5], packet[6])])
        else:
            self.refused[why] += 1
        return why

    def refused_total(self) -> int:
        return sum(self.refused.values())


"""MAVLink 2 codec wrapper: bytes in, message objects out, and back; pure (no sockets, no clock).

Both ends of the wire use it: the SITL vehicles (``sitl/vehicle.py``) and the formation supervisor. It wraps
``pymavlink.dialects.v20.common.MAVLink`` used as a codec only (``file=None``), in the manner of Skybrush's
``ext/mavlink/channel.py``:

* :class:`MavCodec` — one per (local system, component) and per peer stream. :meth:`MavCodec.encode` packs a
  message with this codec's sysid/compid and sequence number; :meth:`MavCodec.decode` parses a datagram into
  messages and never raises: malformed or CRC-failing bytes are dropped and counted in
  :attr:`MavCodec.bad_packets`.
* PX4's ``custom_mode`` encoding and the mode names live in :mod:`mavform.link.modes`.
* The acceleration setpoint of DESIGN §4 (SET_POSITION_TARGET_LOCAL_NED, frame ``MAV_FRAME_LOCAL_NED`` = 1,
  ``type_mask`` = :data:`ACCEL_ONLY_TYPE_MASK` = 3135, ``afx, afy, afz`` in NED m/s²):
  :func:`accel_setpoint` builds one, :func:`parse_accel_setpoint` validates one and returns an
  :class:`AccelSetpoint` or a :class:`SetpointRefused` (never a half-applied value).
* The hand-written fast paths (CRC, framing, the telemetry packer, the setpoint decoder) are in
  :mod:`mavform.link.wire`, with the measurement that keeps them; :meth:`MavCodec.encode_values` and
  :meth:`MavCodec.decode_setpoint` are this codec's doors to them (same sequence and counters).

Example (a supervisor)::

    codec = MavCodec(system_id=255, component_id=190)
    for msg in codec.decode(datagram):
        if msg.get_type() == "LOCAL_POSITION_NED":
            reply = codec.encode(accel_setpoint(msg.get_srcSystem(), msg.time_boot_ms, (0.0, 0.0, 0.0)))
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass
from typing import Iterable

from pymavlink.dialects.v20 import common as mavlink

from mavform.link import signing, wire
from mavform.link.wire import ACCEL_ONLY_TYPE_MASK, FRAME_LOCAL_NED

__all__ = [
    "mavlink", "MavCodec", "ACCEL_ONLY_TYPE_MASK", "FRAME_LOCAL_NED", "AccelSetpoint", "SetpointRefused",
    "RefusalReason", "accel_setpoint", "parse_accel_setpoint", "position_target", "statustext",
]


# ----------------------------------------------------------------------------------------------------------
# the codec

class MavCodec:
    """A pymavlink MAVLink 2 codec with no file behind it.

    Parameters
    ----------
    system_id, component_id:
        Our own identity, stamped into every encoded message header.
    signer:
        A :class:`~mavform.link.signing.SigningState` (shared by the codecs of one identity): every packet
        encoded is signed with its own timestamp. None: unsigned, as before. Decoding never checks signatures
        (pymavlink without a key parses signed packets); the caller verifies the raw packets
        (:class:`~mavform.link.signing.Verifier`, ``msg.get_msgbuf()``).

    Attributes
    ----------
    bad_packets:
        Number of datagrams (or parts of datagrams) that failed to parse (bad CRC, garbage, truncated).
    received, sent:
        Number of good messages decoded / messages encoded.

    One instance keeps one parser state; datagrams of separate peers may share it, because UDP datagrams carry
    whole packets (a packet split over two datagrams would be dropped, which is what UDP peers expect).
    """

    def __init__(self, system_id: int, component_id: int = 1, signer: signing.SigningState | None = None):
        if not (1 <= int(system_id) <= 255 and 0 <= int(component_id) <= 255):
            raise ValueError(f"MavCodec: expected 1 <= system_id <= 255 and 0 <= component_id <= 255, "
                             f"got {system_id}, {component_id}")
        self.system_id = int(system_id)
        self.component_id = int(component_id)
        self._mav = mavlink.MAVLink(None, srcSystem=self.system_id, srcComponent=self.component_id)
        self._mav.robust_parsing = True
        self.signer = signer
        self._tx = self._mav          # the sequence number lives here
        if signer is not None:          # a second parser-less MAVLink that signs (the decoder must not check)
            self._tx = mavlink.MAVLink(None, srcSystem=self.system_id, srcComponent=self.component_id)
            sg = self._tx.signing
            sg.secret_key, sg.link_id, sg.sign_outgoing = signer.key, signer.link_id, True
        self.bad_packets = 0
        self.received = 0
        self.sent = 0

    def encode(self, msg: mavlink.MAVLink_message) -> bytes:
        """Pack ``msg`` (a pymavlink message object, reusable) into MAVLink 2 bytes; advances the sequence."""
        tx = self._tx
        if self.signer is not None:
            tx.signing.timestamp = self.signer.next_timestamp()
        data = msg.pack(tx)
        tx.seq = (tx.seq + 1) & 0xFF
        self.sent += 1
        return data

    def encode_many(self, msgs: Iterable[mavlink.MAVLink_message]) -> bytes:
        """Pack several messages back to back into one datagram payload."""
        return b"".join(self.encode(m) for m in msgs)

    def decode(self, data: bytes) -> list[mavlink.MAVLink_message]:
        """Every good message in ``data``; bad bytes are counted in :attr:`bad_packets`, never raised."""
        try:
            msgs = self._mav.parse_buffer(data)
        except Exception:  # noqa: BLE001 - pymavlink raises assorted errors on hostile input; count, never raise
            self.bad_packets += 1
            self._reset_parser()
            return []
        if not msgs:
            if self._mav.buf_len():
                # an incomplete packet: a datagram carries whole packets, so this one is broken
                self.bad_packets += 1
                self._reset_parser()
            return []
        good = []
        for msg in msgs:
            if msg.get_type() == "BAD_DATA":
                self.bad_packets += 1
            else:
                good.append(msg)
        self.received += len(good)
        if self._mav.buf_len():
            self.bad_packets += 1
            self._reset_parser()
        return good

    def encode_values(self, template: wire.PacketTemplate, values) -> bytes:
        """Fast :meth:`encode` (:class:`mavform.link.wire.PacketTemplate`): pack a ``template``'s message from its
        field ``values`` (wire order), with this codec's sysid/compid and sequence number (and signature). The bytes
        are the ones :meth:`encode` would give for the same message."""
        mav = self._tx
        data = template.pack(mav.seq, self.system_id, self.component_id, values, self.signer)
        mav.seq = (mav.seq + 1) & 0xFF
        self.sent += 1
        return data

    def encode_payload(self, msg_id: int, payload: bytes) -> bytes:
        """One packet of a message the dialect lacks (:data:`mavform.link.wire.ID_PROTOCOL_VERSION`) from its
        packed payload, with this codec's identity, sequence number (and signature)."""
        mav = self._tx
        data = wire.frame_v2(mav.seq, self.system_id, self.component_id, msg_id, payload, self.signer)
        mav.seq = (mav.seq + 1) & 0xFF
        self.sent += 1
        return data

    def decode_setpoint(self, data: bytes, signed: bool = False) -> wire.SetpointFields | None:
        """Fast path of :meth:`decode` for the hot message (:func:`mavform.link.wire.decode_setpoint`): the fields
        of ``data`` if it is exactly one unsigned (``signed``: signed, the signature not checked) full-length
        SET_POSITION_TARGET_LOCAL_NED with a good CRC
        (counted as received); else None (nothing counted: use :meth:`decode`)."""
        fields = wire.decode_setpoint(data, signed)
        if fields is not None:
            self.received += 1
        return fields

    def _reset_parser(self) -> None:
        self._mav.buf = bytearray()
        self._mav.buf_index = 0
        self._mav.expected_length = mavlink.HEADER_LEN_V1 + 2


# ----------------------------------------------------------------------------------------------------------
# the acceleration setpoint

class RefusalReason(enum.Enum):
    """Why a SET_POSITION_TARGET_LOCAL_NED was refused (each has its own counter on the vehicle)."""

    TYPE_MASK = "type_mask"
    FRAME = "frame"
    NON_FINITE = "non_finite"


@dataclass(frozen=True)
class AccelSetpoint:
    """A valid acceleration setpoint: NED m/s², and the ``time_boot_ms`` it answers (lockstep)."""

    target_system: int
    time_boot_ms: int
    accel_ned: tuple[float, float, float]


@dataclass(frozen=True)
class SetpointRefused:
    target_system: int
    reason: RefusalReason
    detail: str


def accel_setpoint(target_system: int, time_boot_ms: int, accel_ned, target_component: int = 1
                   ) -> mavlink.MAVLink_set_position_target_local_ned_message:
    """SET_POSITION_TARGET_LOCAL_NED carrying an acceleration (NED, m/s²) that answers sample ``time_boot_ms``."""
    ax, ay, az = (float(a) for a in accel_ned)
    return mavlink.MAVLink_set_position_target_local_ned_message(
        int(time_boot_ms) & 0xFFFFFFFF, int(target_system), int(target_component), FRAME_LOCAL_NED,
        ACCEL_ONLY_TYPE_MASK, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, ax, ay, az, 0.0, 0.0)


def parse_accel_setpoint(msg) -> AccelSetpoint | SetpointRefused:
    """Validate a SET_POSITION_TARGET_LOCAL_NED: frame 1, type_mask 3135, finite afx/afy/afz; else refused."""
    if msg.coordinate_frame != FRAME_LOCAL_NED:
        return SetpointRefused(msg.target_system, RefusalReason.FRAME,
                               f"frame {msg.coordinate_frame} (only MAV_FRAME_LOCAL_NED=1)")
    if msg.type_mask != ACCEL_ONLY_TYPE_MASK:
        return SetpointRefused(msg.target_system, RefusalReason.TYPE_MASK,
                               f"type_mask {msg.type_mask} (only {ACCEL_ONLY_TYPE_MASK}, accel only)")
    accel = (msg.afx, msg.afy, msg.afz)
    if not all(math.isfinite(a) for a in accel):
        return SetpointRefused(msg.target_system, RefusalReason.NON_FINITE, "non-finite acceleration")
    return AccelSetpoint(msg.target_system, int(msg.time_boot_ms), accel)


def position_target(time_boot_ms: int, accel_ned) -> mavlink.MAVLink_position_target_local_ned_message:
    """POSITION_TARGET_LOCAL_NED echoing an acceleration setpoint in force (NED, m/s²)."""
    ax, ay, az = (float(a) for a in accel_ned)
    return mavlink.MAVLink_position_target_local_ned_message(
        int(time_boot_ms), FRAME_LOCAL_NED, ACCEL_ONLY_TYPE_MASK, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, ax, ay, az,
        0.0, 0.0)


def statustext(severity: int, text: str) -> mavlink.MAVLink_statustext_message:
    """STATUSTEXT (text cut to the 50 characters of the field)."""
    return mavlink.MAVLink_statustext_message(int(severity), text.encode("ascii", "replace")[:50])

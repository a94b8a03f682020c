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

Example (a supervisor)::

    codec = MavCodec(system_id=255, component_id=190)
    for msg in codec.decode(datagram):
        if msg.get_type() == "LOCAL_POSITION_NED":
            reply = codec.encode(accel_setpoint(msg.get_srcSystem(), msg.time_boot_ms, (0.0, 0.0, 0.0)))
"""

from __future__ import annotations

import binascii
import enum
import math
import struct
from dataclasses import dataclass
from typing import Iterable, NamedTuple

from pymavlink.dialects.v20 import common as mavlink

__all__ = [
    "mavlink", "MavCodec", "Px4MainMode", "Px4AutoSubMode", "px4_custom_mode", "px4_split_custom_mode",
    "ACCEL_ONLY_TYPE_MASK", "FRAME_LOCAL_NED", "AccelSetpoint", "SetpointRefused", "RefusalReason",
    "accel_setpoint", "parse_accel_setpoint", "position_target", "statustext",
    "PacketTemplate", "SetpointFields", "crc16_mcrf4xx", "mavlink2_crc", "frame_v2",
]

# MAVLink's X.25 CRC (CRC-16/MCRF4XX: poly 0x1021 reflected, init 0xFFFF), in C either way: fastcrc's mcrf4xx
# when installed (it comes with pymavlink), else the bit-reflection of the non-reflected CRC-CCITT that the
# stdlib's ``binascii.crc_hqx`` computes, run over bit-reflected bytes (pymavlink's own ``x25crc`` is a Python loop).
try:
    from fastcrc.crc16 import mcrf4xx as _mcrf4xx
except ImportError:  # pragma: no cover - fastcrc is optional
    _mcrf4xx = None
_REV8 = bytes(int(f"{i:08b}"[::-1], 2) for i in range(256))
#: msgid -> its crc_extra byte, bit-reflected (ready for crc_hqx)
_EXTRA = {mid: bytes((cls.crc_extra,)) for mid, cls in mavlink.mavlink_map.items()}
_EXTRA_REV = {mid: bytes((_REV8[cls.crc_extra],)) for mid, cls in mavlink.mavlink_map.items()}
_HEADER = struct.Struct("<BBBBBBBHB")     # magic, len, incompat, compat, seq, sysid, compid, msgid (24 bits)


def _reflect16(c: int) -> int:
    return (_REV8[c & 0xFF] << 8) | _REV8[c >> 8]


def crc16_mcrf4xx(data: bytes, crc: int = 0xFFFF) -> int:
    """MAVLink's CRC-16/MCRF4XX (X.25) of ``data``, continuing from ``crc``."""
    if _mcrf4xx is not None:
        return _mcrf4xx(bytes(data), crc)
    return _reflect16(binascii.crc_hqx(bytes(data).translate(_REV8), _reflect16(crc)))


def mavlink2_crc(body, msg_id: int) -> int | None:
    """The checksum of a MAVLink 2 packet: X.25 over ``body`` (the packet from the length byte to the end of
    the payload), then the message's crc_extra byte. None for a msgid the dialect does not know."""
    if _mcrf4xx is not None:
        extra = _EXTRA.get(msg_id)
        return None if extra is None else _mcrf4xx(extra, _mcrf4xx(body))
    extra = _EXTRA_REV.get(msg_id)
    if extra is None:
        return None
    return _reflect16(binascii.crc_hqx(extra, binascii.crc_hqx(bytes(body).translate(_REV8), 0xFFFF)))


def frame_v2(seq: int, system_id: int, component_id: int, msg_id: int, payload: bytes) -> bytes:
    """One unsigned MAVLink 2 packet around ``payload`` (trailing zero bytes stripped as the standard requires,
    at least one kept); byte-identical to pymavlink's ``msg.pack``."""
    if payload and not payload[-1]:
        payload = payload.rstrip(b"\0") or b"\0"
    header = _HEADER.pack(0xFD, len(payload), 0, 0, seq & 0xFF, system_id, component_id, msg_id & 0xFFFF,
                          msg_id >> 16)
    crc = mavlink2_crc(header[1:] + payload, msg_id)
    return header + payload + bytes((crc & 0xFF, crc >> 8))

#: ``type_mask`` of an acceleration-only setpoint: position (1|2|4), velocity (8|16|32), yaw (1024) and yaw rate
#: (2048) ignored; acceleration used, and bit 512 clear (acceleration, not force).
ACCEL_ONLY_TYPE_MASK = (
    mavlink.POSITION_TARGET_TYPEMASK_X_IGNORE | mavlink.POSITION_TARGET_TYPEMASK_Y_IGNORE
    | mavlink.POSITION_TARGET_TYPEMASK_Z_IGNORE | mavlink.POSITION_TARGET_TYPEMASK_VX_IGNORE
    | mavlink.POSITION_TARGET_TYPEMASK_VY_IGNORE | mavlink.POSITION_TARGET_TYPEMASK_VZ_IGNORE
    | mavlink.POSITION_TARGET_TYPEMASK_YAW_IGNORE | mavlink.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE
)
assert ACCEL_ONLY_TYPE_MASK == 3135
FRAME_LOCAL_NED = mavlink.MAV_FRAME_LOCAL_NED  # = 1


# ----------------------------------------------------------------------------------------------------------
# the codec

class MavCodec:
    """A pymavlink MAVLink 2 codec with no file behind it.

    Parameters
    ----------
    system_id, component_id:
        Our own identity, stamped into every encoded message header.

    Attributes
    ----------
    bad_packets:
        Number of datagrams (or parts of datagrams) that failed to parse (bad CRC, garbage, truncated).
    received, sent:
        Number of good messages decoded / messages encoded.

    One instance keeps one parser state; datagrams of separate peers may share it, because UDP datagrams carry
    whole packets (a packet split over two datagrams would be dropped, which is what UDP peers expect).
    """

    def __init__(self, system_id: int, component_id: int = 1):
        if not (1 <= int(system_id) <= 255 and 0 <= int(component_id) <= 255):
            raise ValueError(f"MavCodec: expected 1 <= system_id <= 255 and 0 <= component_id <= 255, "
                             f"got {system_id}, {component_id}")
        self.system_id = int(system_id)
        self.component_id = int(component_id)
        self._mav = mavlink.MAVLink(None, srcSystem=self.system_id, srcComponent=self.component_id)
        self._mav.robust_parsing = True
        self.bad_packets = 0
        self.received = 0
        self.sent = 0

    def encode(self, msg: mavlink.MAVLink_message) -> bytes:
        """Pack ``msg`` (a pymavlink message object, reusable) into MAVLink 2 bytes; advances the sequence."""
        data = msg.pack(self._mav)
        self._mav.seq = (self._mav.seq + 1) & 0xFF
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

    def encode_values(self, template: "PacketTemplate", values) -> bytes:
        """Fast :meth:`encode`: pack a ``template``'s message from its field ``values`` (wire order), with this
        codec's sysid/compid and sequence number. The bytes are the ones :meth:`encode` would give for the
        same message (unsigned MAVLink 2)."""
        mav = self._mav
        data = template.pack(mav.seq, self.system_id, self.component_id, values)
        mav.seq = (mav.seq + 1) & 0xFF
        self.sent += 1
        return data

    def decode_setpoint(self, data: bytes) -> "SetpointFields | None":
        """Fast path of :meth:`decode` for the hot message: if ``data`` is exactly one unsigned, full-length
        SET_POSITION_TARGET_LOCAL_NED with a good CRC, its fields (counted as received); else None (nothing
        counted: use :meth:`decode`). Full length: MAVLink 2 strips trailing zero bytes, and a setpoint in frame
        1 ends with the non-zero frame byte, so every frame-1 setpoint has the full 53-byte payload."""
        if (len(data) != _SP_PACKET_LEN or data[0] != 0xFD or data[1] != _SP_PAYLOAD_LEN or data[2] != 0
                or data[7:10] != _SP_MSGID_BYTES):
            return None
        if mavlink2_crc(data[1:_SP_PACKET_LEN - 2], _SP_CLS.id) != (data[-2] | data[-1] << 8):
            return None
        self.received += 1
        f = _SP_STRUCT.unpack_from(data, 10)
        return SetpointFields(data[5], data[6], f[0], f[13], f[14], f[15], f[12], f[7], f[8], f[9])

    def _reset_parser(self) -> None:
        self._mav.buf = bytearray()
        self._mav.buf_index = 0
        self._mav.expected_length = mavlink.HEADER_LEN_V1 + 2


# ----------------------------------------------------------------------------------------------------------
# fast packing / unpacking of fixed messages (the telemetry and setpoint hot paths)

class PacketTemplate:
    """A MAVLink 2 packer for one message type: field values (wire order, ``msg_cls.ordered_fieldnames``) to
    bytes, without a message object. Byte-identical to pymavlink's ``msg.pack`` (unsigned, trailing zero bytes
    of the payload stripped as MAVLink 2 does, at least one byte kept)."""

    __slots__ = ("msg_cls", "msg_id", "crc_extra", "fieldnames", "_struct")

    def __init__(self, msg_cls):
        self.msg_cls = msg_cls
        self.msg_id = int(msg_cls.id)
        self.crc_extra = int(msg_cls.crc_extra)
        self.fieldnames = tuple(msg_cls.ordered_fieldnames)
        if getattr(msg_cls, "array_lengths", None) and any(msg_cls.array_lengths):
            raise ValueError(f"PacketTemplate: {msg_cls.__name__} has array fields (not supported)")
        self._struct = msg_cls.unpacker

    def pack(self, seq: int, system_id: int, component_id: int, values) -> bytes:
        return frame_v2(seq, system_id, component_id, self.msg_id, self._struct.pack(*values))

    def values_of(self, msg) -> tuple:
        """The field values of a message object in wire order."""
        return tuple(getattr(msg, name) for name in self.fieldnames)

    def message(self, values):
        """A pymavlink message object with these field values (wire order)."""
        msg = self.msg_cls.__new__(self.msg_cls)
        msg.__init__(*(values[self.fieldnames.index(n)] for n in self.msg_cls.fieldnames))
        return msg


class SetpointFields(NamedTuple):
    """The fields of a SET_POSITION_TARGET_LOCAL_NED decoded by :meth:`MavCodec.decode_setpoint` (the names
    :func:`parse_accel_setpoint` reads)."""

    src_system: int
    src_component: int
    time_boot_ms: int
    target_system: int
    target_component: int
    coordinate_frame: int
    type_mask: int
    afx: float
    afy: float
    afz: float


_SP_CLS = mavlink.MAVLink_set_position_target_local_ned_message
_SP_STRUCT = _SP_CLS.unpacker
_SP_PAYLOAD_LEN = _SP_STRUCT.size                 # 53
_SP_PACKET_LEN = 10 + _SP_PAYLOAD_LEN + 2
_SP_MSGID_BYTES = int(_SP_CLS.id).to_bytes(3, "little")
assert _SP_CLS.ordered_fieldnames[12:16] == ["type_mask", "target_system", "target_component",
                                             "coordinate_frame"]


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

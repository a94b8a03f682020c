"""Every hand-written MAVLink 2 fast path of the project, in one place; pure (no sockets, no clock).

Four hot paths, at 1 leader + 100 followers and 50 Hz (one 20 ms tick), pack or parse bytes here with ``struct``
and fastcrc instead of building pymavlink message objects:

============================  =======================================  =================================
path                          here                                     used by
============================  =======================================  =================================
supervisor telemetry decode   :func:`split` + :func:`unpack`           ``mavform.supervisor.machine``
supervisor setpoint encode    :meth:`Framer.setpoint`                  ``Outbox.framer`` (supervisor)
SITL telemetry encode         :class:`PacketTemplate`                  ``sitl.telemetry`` (via
                                                                       ``MavCodec.encode_values``)
SITL setpoint decode          :func:`decode_setpoint`                  ``sitl.vehicle`` (via
                                                                       ``MavCodec.decode_setpoint``)
============================  =======================================  =================================

Why, measured (``python3 benchmarks/bench_codec.py``: pymavlink 2.4.50, Python 3.11, 2 shared CPUs, best of 31;
µs per 100-follower tick, hand vs pymavlink, over two runs):

* telemetry decode, 101 datagrams: 236-238 vs 1332-1449 (5.7-6.1x, 1.1-1.2 ms saved a tick);
* setpoint encode, 100 setpoints: 108-110 vs 353-377 (3.3-3.4x, 0.24-0.27 ms);
* telemetry encode, 101 datagrams: 200-211 vs 835-901 (4.2-4.3x, 0.64-0.69 ms);
* setpoint decode + validation, 100 setpoints: 212-228 vs 816-879 (3.9x, 0.60-0.65 ms).

Together ~2.7 ms of the 20 ms tick, more than the loopback sockets cost (~0.13 ms per 101 blocking datagrams).
The CRC is *not* the reason: pymavlink 2.4.50 computes its X.25 with ``fastcrc`` (Rust, a hard dependency) and
:func:`mavlink2_crc` calls the same function (0.17 µs vs 0.68 µs through pymavlink's ``x25crc`` object, a small
part of a packet). The saving is pymavlink's per-message Python: a header object, ``bytearray`` appends,
attribute-by-attribute packing, ``parse_buffer``'s state machine. Rejected, and packed by pymavlink with
:meth:`Framer.pack_msg` on reused message objects: DEBUG_FLOAT_ARRAY (12 a tick) and NAMED_VALUE_FLOAT (~25 a
tick), 2.7-4.3x faster by hand but 0.03-0.10 ms a tick, not worth a second packer. Every path here is checked
byte for byte against pymavlink in ``tests/unit/test_wire.py``.

Everything else (HEARTBEAT, COMMAND_ACK, STATUSTEXT, MAVLink 1 ...) is handed back as raw packets for pymavlink
to decode (:class:`mavform.link.codec.MavCodec`). Signed packets go through the same paths: the packers sign when
given a :class:`~mavform.link.signing.SigningState`, the decoders return the whole packet for
:class:`~mavform.link.signing.Verifier` (SHA-256, measured in ``docs/security.md``).
"""

from __future__ import annotations

import struct
from typing import NamedTuple

from fastcrc.crc16 import mcrf4xx
from pymavlink.dialects.v20 import common as mavlink

from mavform.link import signing
from mavform.link.signing import IFLAG_SIGNED, SIGNATURE_LEN

__all__ = [
    "ACCEL_ONLY_TYPE_MASK", "FRAME_LOCAL_NED", "ACCEL_IGNORED", "mavlink2_crc", "frame_v2", "PacketTemplate",
    "split", "unpack", "LOCAL_POSITION", "POSITION_TARGET", "SETPOINT", "SetpointFields", "decode_setpoint",
    "SETPOINT_PACKET_LEN", "SIGNED_SETPOINT_PACKET_LEN", "Framer",
]

MAGIC_V2 = 0xFD
HEADER_V2 = 10                      # magic, len, incompat, compat, seq, sysid, compid, msgid (3)
_HEADER = struct.Struct("<BBBBBBBHB")     # magic, len, incompat, compat, seq, sysid, compid, msgid (24 bits)

#: ``type_mask`` of an acceleration-only setpoint (DESIGN §4): position (1|2|4), velocity (8|16|32), yaw (1024)
#: and yaw rate (2048) ignored; acceleration used, and bit 512 clear (acceleration, not force).
ACCEL_ONLY_TYPE_MASK = (
    mavlink.POSITION_TARGET_TYPEMASK_X_IGNORE | mavlink.POSITION_TARGET_TYPEMASK_Y_IGNORE
    | mavlink.POSITION_TARGET_TYPEMASK_Z_IGNORE | mavlink.POSITION_TARGET_TYPEMASK_VX_IGNORE
    | mavlink.POSITION_TARGET_TYPEMASK_VY_IGNORE | mavlink.POSITION_TARGET_TYPEMASK_VZ_IGNORE
    | mavlink.POSITION_TARGET_TYPEMASK_YAW_IGNORE | mavlink.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE
)
assert ACCEL_ONLY_TYPE_MASK == 3135
FRAME_LOCAL_NED = mavlink.MAV_FRAME_LOCAL_NED  # = 1
#: POSITION_TARGET_LOCAL_NED type_mask bits that say the acceleration is ignored (then there is no echo)
ACCEL_IGNORED = (mavlink.POSITION_TARGET_TYPEMASK_AX_IGNORE | mavlink.POSITION_TARGET_TYPEMASK_AY_IGNORE
                 | mavlink.POSITION_TARGET_TYPEMASK_AZ_IGNORE)

ID_LOCAL_POSITION_NED = mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED                    # 32
ID_POSITION_TARGET_LOCAL_NED = mavlink.MAVLINK_MSG_ID_POSITION_TARGET_LOCAL_NED      # 85
ID_SET_POSITION_TARGET_LOCAL_NED = mavlink.MAVLINK_MSG_ID_SET_POSITION_TARGET_LOCAL_NED  # 84

# payload layouts (wire order, as pymavlink's unpackers)
LOCAL_POSITION = struct.Struct("<I6f")                         # time_boot_ms, x, y, z, vx, vy, vz
POSITION_TARGET = struct.Struct("<I11fHB")                     # ..., afx, afy, afz, yaw, yaw_rate, type_mask, frame
SETPOINT = struct.Struct("<I11fHBBB")                          # ..., type_mask, target_sys, target_comp, frame
assert mavlink.MAVLink_local_position_ned_message.unpacker.format.lstrip("<") == "Iffffff"
assert mavlink.MAVLink_position_target_local_ned_message.unpacker.format.lstrip("<") == "IfffffffffffHB"
assert mavlink.MAVLink_set_position_target_local_ned_message.unpacker.format.lstrip("<") == "IfffffffffffHBBB"


# ----------------------------------------------------------------------------------------------------------
# CRC and framing

#: msgid -> its crc_extra byte
_EXTRA = {mid: bytes((cls.crc_extra,)) for mid, cls in mavlink.mavlink_map.items()}
#: PROTOCOL_VERSION (300: version, min, max uint16; two uint8[8] hashes): pymavlink 2.4.50's dialect lacks it,
#: QGroundControl asks for it (MAV_CMD_REQUEST_PROTOCOL_VERSION) and PX4 answers it; framed by :func:`frame_v2`
ID_PROTOCOL_VERSION = 300
_EXTRA.setdefault(ID_PROTOCOL_VERSION, bytes((217,)))


def mavlink2_crc(body, msg_id: int) -> int | None:
    """The checksum of a MAVLink 2 packet: X.25 (CRC-16/MCRF4XX, fastcrc's, as pymavlink's ``x25crc``) over
    ``body`` (the packet from the length byte to the end of the payload), then the message's crc_extra byte.
    None for a msgid the dialect does not know."""
    extra = _EXTRA.get(msg_id)
    return None if extra is None else mcrf4xx(extra, mcrf4xx(body))


def frame_v2(seq: int, system_id: int, component_id: int, msg_id: int, payload: bytes,
             signer: signing.SigningState | None = None, now_ts: int | None = None) -> bytes:
    """One MAVLink 2 packet around ``payload`` (trailing zero bytes stripped as the standard requires, at least
    one kept); byte-identical to pymavlink's ``msg.pack``. With a ``signer``: framed with the signed flag and
    signed (:func:`mavform.link.signing.sign`, timestamp ``max(last + 1, now_ts)``), as pymavlink with
    ``setup_signing``."""
    if payload and not payload[-1]:
        payload = payload.rstrip(b"\0") or b"\0"
    flags = 0 if signer is None else IFLAG_SIGNED
    header = _HEADER.pack(MAGIC_V2, len(payload), flags, 0, seq & 0xFF, system_id, component_id, msg_id & 0xFFFF,
                          msg_id >> 16)
    crc = mavlink2_crc(header[1:] + payload, msg_id)
    data = header + payload + bytes((crc & 0xFF, crc >> 8))
    return data if signer is None else signing.sign(data, signer, now_ts)


class PacketTemplate:
    """A MAVLink 2 packer for one message type: field values (wire order, ``msg_cls.ordered_fieldnames``) to
    bytes, without a message object. Byte-identical to pymavlink's ``msg.pack`` (unsigned, trailing zero bytes
    of the payload stripped as MAVLink 2 does, at least one byte kept)."""

    __slots__ = ("msg_cls", "msg_id", "crc_extra", "fieldnames", "_struct", "_extra", "_id_lo", "_id_hi")

    def __init__(self, msg_cls):
        self.msg_cls = msg_cls
        self.msg_id = int(msg_cls.id)
        self.crc_extra = int(msg_cls.crc_extra)
        self.fieldnames = tuple(msg_cls.ordered_fieldnames)
        if getattr(msg_cls, "array_lengths", None) and any(msg_cls.array_lengths):
            raise ValueError(f"PacketTemplate: {msg_cls.__name__} has array fields (not supported)")
        self._struct = msg_cls.unpacker
        self._extra = bytes((self.crc_extra,))
        self._id_lo, self._id_hi = self.msg_id & 0xFFFF, self.msg_id >> 16

    def pack(self, seq: int, system_id: int, component_id: int, values,
             signer: signing.SigningState | None = None, now_ts: int | None = None) -> bytes:
        """The packet (signed when given a ``signer``: :func:`frame_v2`). Unsigned, :func:`frame_v2` inlined (the
        fleet frames ~3.5 packets per vehicle per step: two calls fewer each)."""
        payload = self._struct.pack(*values)
        if signer is not None:
            return frame_v2(seq, system_id, component_id, self.msg_id, payload, signer, now_ts)
        if not payload[-1]:
            payload = payload.rstrip(b"\0") or b"\0"
        header = _HEADER.pack(MAGIC_V2, len(payload), 0, 0, seq & 0xFF, system_id, component_id, self._id_lo,
                              self._id_hi)
        crc = mcrf4xx(self._extra, mcrf4xx(header[1:] + payload))
        return header + payload + bytes((crc & 0xFF, crc >> 8))

    def values_of(self, msg) -> tuple:
        """The field values of a message object in wire order."""
        return tuple(getattr(msg, name) for name in self.fieldnames)

    def message(self, values):
        """A pymavlink message object with these field values (wire order)."""
        msg = self.msg_cls.__new__(self.msg_cls)
        msg.__init__(*(values[self.fieldnames.index(n)] for n in self.msg_cls.fieldnames))
        return msg


# ----------------------------------------------------------------------------------------------------------
# the supervisor's telemetry decode

def split(data: bytes) -> tuple[list[tuple[int, int, bytes, bytes]], int]:
    """The good MAVLink 2 packets of one datagram and the number of bad ones.

    Returns ``([(msgid, sysid, payload, packet), ...], bad)``; ``payload`` is as on the wire (MAVLink 2 drops
    trailing zero bytes: see :func:`unpack`). A packet with a bad CRC or an unknown msgid counts as bad and is
    skipped; a signed packet is returned whole, signature included and *not checked here*: the caller checks it
    with :meth:`mavform.link.signing.Verifier.check` on ``packet`` (the CRC is checked first, so a corrupted
    packet is never hashed); a datagram that is not
    MAVLink 2 from some point on (MAVLink 1, garbage, truncated) is returned as one pseudo-packet with msgid -1
    holding the rest, for pymavlink to sort out.
    """
    out = []
    bad = 0
    n = len(data)
    i = 0
    while i < n:
        if data[i] != MAGIC_V2 or i + HEADER_V2 + 2 > n:
            out.append((-1, 0, b"", data[i:]))
            break
        plen = data[i + 1]
        end_crc = i + HEADER_V2 + plen
        end = end_crc + 2 + (SIGNATURE_LEN if data[i + 2] & IFLAG_SIGNED else 0)
        if end > n:
            out.append((-1, 0, b"", data[i:]))
            break
        msgid = data[i + 7] | (data[i + 8] << 8) | (data[i + 9] << 16)
        if mavlink2_crc(data[i + 1:end_crc], msgid) != (data[end_crc] | (data[end_crc + 1] << 8)):
            bad += 1                        # a bad checksum, or a msgid the dialect does not know
            i = end
            continue
        out.append((msgid, data[i + 5], data[i + HEADER_V2:end_crc], data[i:end]))
        i = end
    return out, bad


def unpack(st: struct.Struct, payload: bytes) -> tuple:
    """``st.unpack`` of a MAVLink 2 payload, restoring the trailing zeros the sender truncated."""
    if len(payload) < st.size:
        payload = payload + bytes(st.size - len(payload))
    elif len(payload) > st.size:
        payload = payload[:st.size]
    return st.unpack(payload)


# ----------------------------------------------------------------------------------------------------------
# the SITL's setpoint decode

class SetpointFields(NamedTuple):
    """The fields of a SET_POSITION_TARGET_LOCAL_NED decoded by :func:`decode_setpoint` (the names
    :func:`mavform.link.codec.parse_accel_setpoint` reads)."""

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


#: bytes of an unsigned SET_POSITION_TARGET_LOCAL_NED with its full 53-byte payload, and of a signed one
SETPOINT_PACKET_LEN = HEADER_V2 + SETPOINT.size + 2                                  # 65
SIGNED_SETPOINT_PACKET_LEN = SETPOINT_PACKET_LEN + SIGNATURE_LEN                     # 78
_SP_MSGID_BYTES = ID_SET_POSITION_TARGET_LOCAL_NED.to_bytes(3, "little")
assert mavlink.MAVLink_set_position_target_local_ned_message.ordered_fieldnames[12:16] == [
    "type_mask", "target_system", "target_component", "coordinate_frame"]


def decode_setpoint(data: bytes, signed: bool = False) -> SetpointFields | None:
    """If ``data`` is exactly one unsigned (``signed``: one signed) full-length SET_POSITION_TARGET_LOCAL_NED with a
    good CRC, its fields; else None (use pymavlink). A signature is *not* checked here (the caller's
    :class:`mavform.link.signing.Verifier` does, on ``data``). Full length: MAVLink 2 strips trailing zero bytes,
    and a setpoint in frame 1 ends with the non-zero frame byte, so every frame-1 setpoint has the full 53-byte
    payload."""
    if signed:
        if len(data) != SIGNED_SETPOINT_PACKET_LEN or data[2] != IFLAG_SIGNED:
            return None
    elif len(data) != SETPOINT_PACKET_LEN or data[2] != 0:
        return None
    if data[0] != MAGIC_V2 or data[1] != SETPOINT.size or data[7:10] != _SP_MSGID_BYTES:
        return None
    end = SETPOINT_PACKET_LEN - 2
    crc = mavlink2_crc(data[1:end], ID_SET_POSITION_TARGET_LOCAL_NED)
    if crc != (data[end] | data[end + 1] << 8):
        return None
    f = SETPOINT.unpack_from(data, HEADER_V2)
    return SetpointFields(data[5], data[6], f[0], f[13], f[14], f[15], f[12], f[7], f[8], f[9])


# ----------------------------------------------------------------------------------------------------------
# the supervisor's setpoint encode

class Framer:
    """Frames the supervisor's packets with our sysid/compid and one sequence counter.

    Setpoints are packed by hand (:meth:`setpoint`); every other message (commands, STATUSTEXT, HEARTBEAT, the
    GCS's DEBUG_FLOAT_ARRAY / NAMED_VALUE_FLOAT) is a pymavlink message object packed by pymavlink with the same
    counter (:meth:`pack_msg`), so the sequence seen on the wire is continuous.

    With a ``signer`` (:class:`mavform.link.signing.SigningState`) every packet is signed, each with its own
    timestamp from that one state (pymavlink's signing is given the next timestamp before each ``pack``); the
    edge keeps that state's clock with :meth:`~mavform.link.signing.SigningState.advance`.
    """

    def __init__(self, system_id: int, component_id: int, signer: signing.SigningState | None = None):
        self.system_id, self.component_id = int(system_id), int(component_id)
        self._mav = mavlink.MAVLink(None, srcSystem=self.system_id, srcComponent=self.component_id)
        self.seq = 0
        self.sent = 0
        self.signer = signer
        if signer is not None:
            sg = self._mav.signing
            sg.secret_key, sg.link_id, sg.sign_outgoing = signer.key, signer.link_id, True

    def pack_msg(self, msg) -> bytes:
        """``msg`` (a pymavlink message object, reusable) packed with our ids and the next sequence number."""
        self._mav.seq = self.seq
        if self.signer is not None:
            self._mav.signing.timestamp = self.signer.next_timestamp()
        data = msg.pack(self._mav)
        self.seq = (self.seq + 1) & 0xFF
        self.sent += 1
        return data

    def packet(self, msg_id: int, payload: bytes) -> bytes:
        """A packed ``payload`` (the message's struct, e.g. ``msg_cls.unpacker.pack``) framed with our ids and the
        next sequence number: the bytes of :meth:`pack_msg` for the same message, without a message object."""
        data = frame_v2(self.seq, self.system_id, self.component_id, msg_id, payload, self.signer)
        self.seq = (self.seq + 1) & 0xFF
        self.sent += 1
        return data

    def setpoint(self, target_system: int, time_boot_ms: int, afx: float, afy: float, afz: float) -> bytes:
        """SET_POSITION_TARGET_LOCAL_NED, MAV_FRAME_LOCAL_NED, type_mask 3135, acceleration NED m/s²."""
        payload = SETPOINT.pack(time_boot_ms & 0xFFFFFFFF, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, afx, afy, afz, 0.0, 0.0,
                                ACCEL_ONLY_TYPE_MASK, target_system, 1, FRAME_LOCAL_NED)
        data = frame_v2(self.seq, self.system_id, self.component_id, ID_SET_POSITION_TARGET_LOCAL_NED, payload,
                        self.signer)
        self.seq = (self.seq + 1) & 0xFF
        self.sent += 1
        return data
